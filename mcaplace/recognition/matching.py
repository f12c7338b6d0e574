"""Matching a query traverse with a model: the place of every query frame. numpy only.

Two ways, by the model's decision rule (mcaplace.recognisers):
- `verify` (the paper): the query is cut into as many segments as the reference at every scale, every SVM
  scores every query segment (firing scores, place recognition distributions), and multi-scale
  verification gives each finest query segment an answer or "no coherent match"; a query frame's place is
  the frame of the answer segment at the same relative offset (`in_segment`);
- `filter` (the default) and `sequence`: every SVM scores every query frame, and the evidence of all
  scales and of the feature distances goes through the place filter, or the straight-line sequence search
  (mcaplace.recognition.recogniser); the query is cut by the reference's segment size, for the messages.
"""

from __future__ import annotations

import numpy as np

from mcaplace.determinism import blas_one_thread
from mcaplace.recognition.model import PlaceModel
from mcaplace.recognition.online import OnlineRecogniser
from mcaplace.recognition.motion import choose_motion
from mcaplace.recognition.recogniser import Traverses, filter_places, recognise
from mcaplace.recognition.tracker import Tracker, recognition
from mcaplace.recognition.results import MatchResult, sequenced
from mcaplace.recognition.segmentation import extent, segment_bounds, segment_of_frames
from mcaplace.recognition.svm_array import firing_scores, recognition_distribution, squared_distances
from mcaplace.recognition.verification import verify


def query_bounds(model: PlaceModel, n: int, times: np.ndarray, distances: np.ndarray | None) -> list[np.ndarray]:
    """The query's segments at every scale: as many as the reference's (`count`, the paper's cut, which
    assumes both traverses cover the route alike), or of the reference's segment size (`size`: a clip of a
    third of the route gets a third of the segments)."""
    by = model.training.segment_by
    if model.recogniser.query_cut == "count":
        return [segment_bounds(S, n, by, times, distances) for S in model.scales]
    ref_extent = extent(len(model.reference_times), by, model.reference_times, model.reference_distances)
    q_extent = extent(n, by, times, distances)
    counts = [max(1, min(n, int(round(q_extent * S / ref_extent)))) for S in model.scales]
    return [segment_bounds(c, n, by, times, distances, drop_empty=True) for c in counts]


def frames_in_segments(a: np.ndarray, seg: np.ndarray, query_bounds: np.ndarray, ref_bounds: np.ndarray) -> np.ndarray:
    """Per query frame (answer segment `a`, own segment `seg`): the answer's frame at the same relative offset."""
    n = len(a)
    frac = (np.arange(n) - query_bounds[seg]) / np.diff(query_bounds)[seg]
    ok = a >= 0
    start, length = ref_bounds[np.where(ok, a, 0)], np.diff(ref_bounds)[np.where(ok, a, 0)]
    return np.where(ok, start + np.minimum((frac * length).astype(np.int64), length - 1), -1).astype(np.int64)


def nearest_in_segments(a: np.ndarray, ref_bounds: np.ndarray, Q: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Per query frame: the reference frame inside its answer segment `a` nearest in feature space."""
    out = np.full(len(a), -1, np.int64)
    for i in np.nonzero(a >= 0)[0]:
        lo, hi = ref_bounds[a[i]], ref_bounds[a[i] + 1]
        out[i] = lo + int(squared_distances(Q[i:i + 1], X[lo:hi]).argmin())
    return out


def _descriptor_chunks(descriptors, chunk: int):
    """Descriptor arrays chunk by chunk, from one array or from (times, descriptors) chunks."""
    if isinstance(descriptors, np.ndarray):
        for start in range(0, len(descriptors), chunk):
            yield descriptors[start:start + chunk]
    else:
        for item in descriptors:
            yield item[1] if isinstance(item, tuple) else item


def match_traverse(model: PlaceModel, descriptors, times: np.ndarray, distances: np.ndarray | None,
                   chunk: int = 4096, firing: str | None = None, online: bool = False,
                   motion: str | None = None) -> MatchResult:
    """Match the query (its (N, D) descriptors, or an iterable of their chunks in frame order, as
    `io.traverse.descriptor_chunks` gives them) with the model, as its configuration says.

    Decision values are reduced chunk by chunk, so memory does not grow with the query's length beyond its
    scaled features (and, with `sequence` or `filter`, a block of frames times the reference). `online`
    and `motion` are the place filter's (the default recogniser's); `online` runs every frame through
    mcaplace.recognition.online, in order, and is refused (ValueError) for other decision rules."""
    n = len(times)
    recogniser = model.recogniser
    if online:
        return _online(model, descriptors, times, distances, chunk, motion)
    bounds = query_bounds(model, n, times, distances)
    segs = [segment_of_frames(qb, n) for qb in bounds]
    verifying = recogniser.decide == "verify"
    sums = [np.zeros((len(qb) - 1, a.n_segments)) for qb, a in zip(bounds, model.arrays)] if verifying else []
    features, done = [], 0
    for block in _descriptor_chunks(descriptors, chunk):
        if done + len(block) > n:
            raise ValueError(f"more descriptors than the {n} frame times")
        Q = model.features.transform(block)
        features.append(Q)
        for s, array in enumerate(model.arrays if verifying else []):
            np.add.at(sums[s], segs[s][done:done + len(Q)], array.decision(Q))
        done += len(Q)
    if done != n:
        raise ValueError(f"{done} descriptors for {n} frame times")
    Q = np.concatenate(features) if features else np.empty((0, model.features.n_features), np.float32)
    if verifying:
        return _verified(model, bounds, segs, sums, Q, firing or recogniser.svm.firing)
    if recogniser.decide == "hypotheses":
        kind = choose_motion(motion or recogniser.filter.motion,
                             distances is not None and model.reference_distances is not None)
        with blas_one_thread():
            rec = recognition(Tracker(model, kind).smoothed(Q, times, distances), kind)
    elif recogniser.decide == "filter":
        traverses = Traverses(times, distances, model.reference_times, model.reference_distances)
        rec = filter_places(model.arrays, model.reference_features, Q, recogniser, traverses, motion)
    else:
        rec = recognise(model.arrays, model.reference_features, Q, recogniser)
    return sequenced(model, bounds, segs, rec, Q)


def _online(model, descriptors, times, distances, chunk: int, motion: str | None) -> MatchResult:
    """Every frame through the online recogniser, in order: what `mcaplace live` answers for the same frames."""
    engine = OnlineRecogniser(model, motion, distances is not None)
    n = len(times)
    with blas_one_thread():  # held once for the run: each step's own limit would cost a millisecond
        for block in _descriptor_chunks(descriptors, chunk):
            if len(engine) + len(block) > n:
                raise ValueError(f"more descriptors than the {n} frame times")
            for row in np.asarray(block):
                i = len(engine)
                engine.step(row, int(times[i]), None if distances is None else float(distances[i]))
    if len(engine) != n:
        raise ValueError(f"{len(engine)} descriptors for {n} frame times")
    return engine.result()


def _verified(model, bounds, segs, sums, Q, firing: str) -> MatchResult:
    F = [firing_scores(total / np.diff(qb)[:, None], array, firing)
         for total, qb, array in zip(sums, bounds, model.arrays)]
    P = [recognition_distribution(f) for f in F]
    hypotheses = verify(P, [a.bounds for a in model.arrays], bounds)
    fine_q, fine_r = bounds[-1], model.arrays[-1].bounds
    frame_q = segs[-1]
    answers = np.array([-1 if h.answer is None else h.answer for h in hypotheses], np.int64)
    place = _in_segment(model, answers[frame_q], frame_q, fine_q, fine_r, Q)
    depth = max([len(h.supported) for h in hypotheses] + [1])
    ranked = np.full((len(hypotheses), min(depth, 10)), -1, np.int64)
    for q, h in enumerate(hypotheses):
        for j, (r, _) in enumerate(h.supported[:10]):
            ranked[q, j] = r
    cand = np.stack([_in_segment(model, ranked[frame_q, j], frame_q, fine_q, fine_r, Q)
                     for j in range(ranked.shape[1])], axis=1)
    per_scale = [[h.per_scale[s]["candidates"] for h in hypotheses] for s in range(len(model.arrays))]
    scale_candidates = [[per_scale[s][q] for q in frame_q] for s in range(len(model.arrays))]
    score = np.array([h.score for h in hypotheses])[frame_q]
    agreement = np.array([h.agreement for h in hypotheses], np.int64)[frame_q]
    return MatchResult(bounds, frame_q, Q, place, score.copy(), answers[frame_q], score, agreement, cand,
                       scale_candidates, P, F, hypotheses)


def _in_segment(model, a, frame_q, fine_q, fine_r, Q) -> np.ndarray:
    """Which frame of each answer segment is the place: `offset` (the same relative offset) or `nearest`."""
    if model.recogniser.in_segment == "nearest":
        return nearest_in_segments(a, fine_r, Q, model.reference_features)
    return frames_in_segments(a, frame_q, fine_q, fine_r)


