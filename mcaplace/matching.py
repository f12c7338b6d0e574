"""Scoring a query traverse with a model at every scale and verifying across scales. numpy only."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcaplace.model import PlaceModel
from mcaplace.segmentation import segment_bounds, segment_of_frames
from mcaplace.svm_array import firing_scores, recognition_distribution
from mcaplace.verification import Hypothesis, verify


@dataclass
class MatchResult:
    query_bounds: list[np.ndarray]        # per scale, coarse to fine
    P: list[np.ndarray]                   # per scale (S_ref, S_query) place recognition distributions
    F: list[np.ndarray]                   # per scale firing scores
    hypotheses: list[Hypothesis]          # per finest query segment
    frame_segment: np.ndarray             # (n_query_frames,) finest query segment of each frame
    features: np.ndarray                  # (n_query_frames, k) the query's scaled features
    place_frame: np.ndarray               # (n_query_frames,) int64 reference frame recognised, -1 = none
    confidence: np.ndarray                # (n_query_frames,) float64 how sure (the threshold sweep's score)


def places_in_segments(answers: np.ndarray, query_bounds: np.ndarray, ref_bounds: np.ndarray) -> np.ndarray:
    """(n_query_frames,) the reference frame of each query frame when its segment's answer is a reference
    segment: the frame at the same relative offset inside the answer (-1 where the answer is -1)."""
    n = int(query_bounds[-1])
    seg = segment_of_frames(query_bounds, n)
    a = answers[seg]
    frac = (np.arange(n) - query_bounds[seg]) / np.diff(query_bounds)[seg]
    ok = a >= 0
    start, length = ref_bounds[np.where(ok, a, 0)], np.diff(ref_bounds)[np.where(ok, a, 0)]
    return np.where(ok, start + np.minimum((frac * length).astype(np.int64), length - 1), -1).astype(np.int64)


def _descriptor_chunks(descriptors, chunk: int):
    """Descriptor arrays chunk by chunk, from one array or from (times, descriptors) chunks."""
    if isinstance(descriptors, np.ndarray):
        for start in range(0, len(descriptors), chunk):
            yield descriptors[start:start + chunk]
    else:
        for item in descriptors:
            yield item[1] if isinstance(item, tuple) else item


def match_traverse(model: PlaceModel, descriptors, times: np.ndarray, distances: np.ndarray | None,
                   chunk: int = 4096, firing: str | None = None) -> MatchResult:
    """Segment the query as the reference was cut, score every SVM of every scale, verify across scales.

    `descriptors` is the query's (N, D) array or an iterable of its chunks in frame order (as
    `stages.features.descriptor_chunks` gives them): decision values are reduced per segment chunk by chunk,
    so memory does not grow with the query's length beyond its scaled features.
    """
    segment_by = model.params["segment_by"]
    n = len(times)
    query_bounds = [segment_bounds(S, n, segment_by, times, distances) for S in model.scales]
    segs = [segment_of_frames(qb, n) for qb in query_bounds]
    sums = [np.zeros((len(qb) - 1, a.n_segments)) for qb, a in zip(query_bounds, model.arrays)]
    features, done = [], 0
    for block in _descriptor_chunks(descriptors, chunk):
        if done + len(block) > n:
            raise ValueError(f"more descriptors than the {n} frame times")
        Q = model.features.transform(block)
        features.append(Q)
        for s, array in enumerate(model.arrays):
            np.add.at(sums[s], segs[s][done:done + len(Q)], array.decision(Q))
        done += len(Q)
    if done != n:
        raise ValueError(f"{done} descriptors for {n} frame times")
    method = firing or model.params.get("firing", "logistic")
    F = [firing_scores(total / np.diff(qb)[:, None], array, method)
         for total, qb, array in zip(sums, query_bounds, model.arrays)]
    P = [recognition_distribution(f) for f in F]
    hypotheses = verify(P, [a.bounds for a in model.arrays], query_bounds)
    Q = np.concatenate(features) if features else np.empty((0, model.features.n_features), np.float32)
    answers = np.array([-1 if h.answer is None else h.answer for h in hypotheses], np.int64)
    place = places_in_segments(answers, query_bounds[-1], model.arrays[-1].bounds)
    confidence = np.array([h.score for h in hypotheses])[segs[-1]]
    return MatchResult(query_bounds, P, F, hypotheses, segs[-1], Q, place, confidence)
