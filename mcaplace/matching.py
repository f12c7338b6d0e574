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


def match_traverse(model: PlaceModel, descriptors: np.ndarray, times: np.ndarray,
                   distances: np.ndarray | None, chunk: int = 4096, firing: str | None = None) -> MatchResult:
    """Segment the query as the reference was cut, score every SVM of every scale, verify across scales.

    Decision values are computed `chunk` query frames at a time and reduced per segment, so memory does
    not grow with the query's length beyond its features.
    """
    Q = model.features.transform(descriptors)
    segment_by = model.params["segment_by"]
    n = len(Q)
    query_bounds = [segment_bounds(S, n, segment_by, times, distances) for S in model.scales]
    F, P = [], []
    for array, qb in zip(model.arrays, query_bounds):
        sums = np.zeros((len(qb) - 1, array.n_segments))
        seg = segment_of_frames(qb, n)
        for start in range(0, n, chunk):
            d = array.decision(Q[start:start + chunk])
            np.add.at(sums, seg[start:start + chunk], d)
        f = firing_scores(sums / np.diff(qb)[:, None], array, firing or model.params.get("firing", "logistic"))
        F.append(f)
        P.append(recognition_distribution(f))
    hypotheses = verify(P, [a.bounds for a in model.arrays], query_bounds)
    return MatchResult(query_bounds, P, F, hypotheses, segment_of_frames(query_bounds[-1], n), Q)


