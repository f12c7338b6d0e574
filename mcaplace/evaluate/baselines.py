"""Baselines on the same features and segments: nearest neighbour, and sequence matching after SeqSLAM.

Both work on frames and are aggregated to the finest segments, giving for every query segment a ranked
list of (reference segment, score) like the SVM methods, so that the same metrics apply.
"""

from __future__ import annotations

import numpy as np

from mcaplace.segmentation import segment_of_frames
from mcaplace.svm_array import squared_distances


def _rank_segments(votes: np.ndarray, tiebreak: np.ndarray) -> list[tuple[int, float]]:
    """Segments by votes (descending), then by `tiebreak` (ascending), then by index."""
    order = np.lexsort((np.arange(len(votes)), tiebreak, -votes))
    return [(int(r), float(votes[r])) for r in order]


def _by_vote(best_ref_frame: np.ndarray, best_cost: np.ndarray, query_bounds, ref_bounds, n_ref) -> list:
    """Aggregate per-frame matches to segments: each query frame votes for its best frame's segment."""
    ref_seg = segment_of_frames(ref_bounds, n_ref)
    S_ref = len(ref_bounds) - 1
    ranked = []
    for q in range(len(query_bounds) - 1):
        a, b = query_bounds[q], query_bounds[q + 1]
        segs = ref_seg[best_ref_frame[a:b]]
        votes = np.bincount(segs, minlength=S_ref).astype(float) / (b - a)
        cost = np.full(S_ref, np.inf)
        np.minimum.at(cost, segs, best_cost[a:b])
        ranked.append(_rank_segments(votes, cost))
    return ranked


def nearest_neighbour(ref_features: np.ndarray, query_features: np.ndarray, query_bounds: np.ndarray,
                      ref_bounds: np.ndarray, chunk: int = 2048) -> list[list[tuple[int, float]]]:
    """Each query frame's nearest reference frame (Euclidean on the scaled features), voted to segments.
    The score is the fraction of the query segment's frames that vote for the reference segment."""
    best = np.empty(len(query_features), np.int64)
    cost = np.empty(len(query_features))
    for s in range(0, len(query_features), chunk):
        d = squared_distances(query_features[s:s + chunk], ref_features)
        best[s:s + chunk] = d.argmin(axis=1)
        cost[s:s + chunk] = d[np.arange(len(d)), best[s:s + chunk]]
    return _by_vote(best, cost, query_bounds, ref_bounds, len(ref_features))


def difference_matrix(ref_features: np.ndarray, query_features: np.ndarray) -> np.ndarray:
    """(n_ref, n_query) Euclidean distances between frames."""
    return np.sqrt(squared_distances(ref_features, query_features))


def local_contrast(D: np.ndarray, window: int = 10) -> np.ndarray:
    """SeqSLAM's contrast enhancement: each entry normalised by the mean and std of the reference frames
    within +-window of it, for the same query frame."""
    n = D.shape[0]
    c = np.vstack([np.zeros((1, D.shape[1])), np.cumsum(D, axis=0)])
    c2 = np.vstack([np.zeros((1, D.shape[1])), np.cumsum(D**2, axis=0)])
    lo = np.clip(np.arange(n) - window, 0, n)
    hi = np.clip(np.arange(n) + window + 1, 0, n)
    cnt = (hi - lo)[:, None]
    mean = (c[hi] - c[lo]) / cnt
    var = np.maximum((c2[hi] - c2[lo]) / cnt - mean**2, 0)
    return (D - mean) / np.maximum(np.sqrt(var), 1e-9)


def sequence_costs(Dn: np.ndarray, length: int = 10, velocities=(0.8, 0.9, 1.0, 1.1, 1.25)) -> np.ndarray:
    """(n_ref, n_query) mean contrast-enhanced difference along the best straight line of `length` query
    frames ending at (reference frame, query frame), over the given velocities (reference frames per query
    frame). Near the start, lines are cut short and averaged over the frames they have."""
    n_ref, n_q = Dn.shape
    best = np.full((n_ref, n_q), np.inf)
    k = np.arange(length)
    for v in velocities:
        dr = np.round(v * k).astype(int)
        total = np.zeros((n_ref, n_q))
        for dq, r in zip(k, dr):  # dq query frames back, r reference frames back
            if dq < n_q and r < n_ref:
                total[r:, dq:] += Dn[: n_ref - r, : n_q - dq]
        # Cells (i, j) that line step k reaches: i >= dr[k] and j >= k; their count is a small product.
        rows = (np.arange(n_ref)[:, None] >= dr[None, :]).astype(float)
        cols = (np.arange(n_q)[:, None] >= k[None, :]).astype(float)
        best = np.minimum(best, total / np.maximum(rows @ cols.T, 1))
    return best


def seqslam(ref_features: np.ndarray, query_features: np.ndarray, query_bounds: np.ndarray,
            ref_bounds: np.ndarray, length: int = 10, window: int = 10) -> list[list[tuple[int, float]]]:
    """Sequence matching in the manner of SeqSLAM (Milford and Wyeth 2012), voted to segments."""
    Dn = local_contrast(difference_matrix(ref_features, query_features), window)
    costs = sequence_costs(Dn, length)
    best = costs.argmin(axis=0)
    return _by_vote(best, costs[best, np.arange(costs.shape[1])], query_bounds, ref_bounds, len(ref_features))
