"""The default recogniser: the SVM arrays' evidence for every query frame, made comparable, fused across
scales and with the features' own distances, then the sequence search. numpy only.

For query frame t and reference frame r:
1. every SVM's decision value on t, standardised over the whole query (an SVM that fires for every query
   frame, as summer SVMs do on winter, says nothing; one that fires for few says much);
2. per scale, the evidence of r is that of the SVM of the segment holding r; the scales are summed on the
   finest grid (frames) with weights inversely proportional to their segment size (a fine segment says
   where, a coarse one only roughly where), each scale's column standardised first;
3. plus the contrast-enhanced feature distance (SeqSLAM's local contrast) with its column standardised,
   the SVM evidence at `svm_weight` of it;
4. the straight-line sequence search of `length` frames over the sum (mcaplace.recognition.sequence);
5. the place is the best reference frame, the confidence its margin to the best place farther than
   `margin_window` frames.

The query is processed in blocks of frames (with the context the lines need), so that memory is bounded by
a block times the reference, whatever the query's length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcaplace.determinism import one_blas_thread
from mcaplace.recognition.segmentation import segment_of_frames
from mcaplace.recognition.sequence import local_contrast, search, standardise_columns
from mcaplace.recognition.svm_array import SVMArray, squared_distances

BLOCK_CELLS = 1 << 21  # query frames x reference frames per block: a block's matrices stay in tens of MB
PER_SCALE = 5  # candidates per scale kept for the match messages
MIN_QUERY = 30  # query frames below which each SVM is standardised by its decisions on the reference


@dataclass
class Recognition:
    place: np.ndarray                  # (n,) int64 reference frame recognised
    confidence: np.ndarray             # (n,) margin of the place's sequence score over the next distinct place
    score: np.ndarray                  # (n,) the place's sequence score
    candidates: np.ndarray             # (n, k) int64 the best distinct places, best first
    candidate_scores: np.ndarray       # (n, k)
    scale_segments: list[np.ndarray] = field(default_factory=list)  # per scale (n, 5): best segments of frame t alone
    scale_scores: list[np.ndarray] = field(default_factory=list)    # per scale (n, 5): their standardised decisions


class _Decisions:
    """All SVMs of all scales on a block of query frames: one kernel against the reference frames (all SVMs
    share one gamma) times each scale's sparse dual weights; else each array's own decision()."""

    def __init__(self, arrays: list[SVMArray], reference: np.ndarray):
        self.arrays, self.reference = arrays, np.asarray(reference, np.float64)
        gammas = np.unique(np.concatenate([a.gamma for a in arrays]))
        self.gamma = float(gammas[0]) if len(gammas) == 1 else None
        self.weights = [a.weights(len(reference)) for a in arrays] if self.gamma is not None else None

    def __call__(self, Q: np.ndarray, d2: np.ndarray) -> list[np.ndarray]:
        if self.gamma is None:
            return [a.decision(Q) for a in self.arrays]
        K = np.exp(-self.gamma * d2)
        return [np.asarray(W.T.dot(K.T).T) + a.intercept[None, :] for W, a in zip(self.weights, self.arrays)]


@one_blas_thread
def recognise(arrays: list[SVMArray], reference: np.ndarray, Q: np.ndarray, params: dict,
              block: int | None = None) -> Recognition:
    """Places for every query frame (Q: the query's scaled features, reference: the reference's)."""
    seq = params["sequence"]
    L, velocities = int(seq["length"]), tuple(seq["velocities"])
    n, n_ref = len(Q), len(reference)
    block = block or int(np.clip(BLOCK_CELLS // max(n_ref, 1), 32, 512))
    decide = _Decisions(arrays, reference)
    X = np.asarray(reference, np.float64)
    Q = np.asarray(Q, np.float64)
    frame_seg = [segment_of_frames(a.bounds, n_ref) for a in arrays]
    weights = np.array([a.n_segments for a in arrays], np.float64) / arrays[-1].n_segments  # 1 / relative size

    # Pass 1: each SVM's mean and spread of decisions over the whole query; a query of a few frames (as
    # `mcaplace locate` gives) says too little of them, and the reference's own decisions stand in.
    sample = Q if n >= MIN_QUERY else X
    total = [np.zeros(a.n_segments) for a in arrays]
    square = [np.zeros(a.n_segments) for a in arrays]
    for start in range(0, len(sample), block):
        Qb = sample[start:start + block]
        for s, d in enumerate(decide(Qb, squared_distances(Qb, X))):
            total[s] += d.sum(axis=0)
            square[s] += (d * d).sum(axis=0)
    mean = [t / len(sample) for t in total]
    spread = [np.sqrt(np.maximum(q / len(sample) - m * m, 0.0)) for q, m in zip(square, mean)]
    spread = [np.where(s > 1e-12, s, 1.0) for s in spread]

    # Pass 2: the fused evidence of each block of frames (with the context the lines need), searched.
    k = int(seq.get("candidates", 10))
    scale_segments = [np.empty((n, PER_SCALE), np.int64) for _ in arrays]
    scale_scores = [np.empty((n, PER_SCALE)) for _ in arrays]

    def evidence(lo: int, hi: int) -> np.ndarray:
        Qb = Q[lo:hi]
        d2 = squared_distances(Qb, X)
        distance = standardise_columns(local_contrast(-np.sqrt(d2).T, int(seq["contrast_window"])))
        svm = np.zeros((n_ref, hi - lo), np.float64)
        for s, d in enumerate(decide(Qb, d2)):
            z = (d - mean[s]) / spread[s]                     # (frames, S_s): each SVM across the query
            svm += weights[s] * standardise_columns(z[:, frame_seg[s]].T)
            top = np.argsort(-z, axis=1, kind="stable")[:, :PER_SCALE]
            scale_segments[s][lo:hi], scale_scores[s][lo:hi] = top, np.take_along_axis(z, top, axis=1)
        return distance + np.float32(seq["svm_weight"]) * standardise_columns(svm)

    places, values, confidence = search(evidence, n, L, velocities, k, int(seq["margin_window"]), block, n_ref)
    return Recognition(places[:, 0].copy(), confidence, values[:, 0].copy(), places, values, scale_segments,
                       scale_scores)
