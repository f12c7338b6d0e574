"""Baselines on the same features: nearest neighbour, and sequence matching after SeqSLAM.

Both answer every query frame (the k best distinct reference frames and a confidence: the margin of the
best over the next distinct place), with the same sequence search as the default recogniser
(mcaplace.recognition.sequence); `by_vote` aggregates frame answers to the finest segments, giving for every
query segment a ranked list of (reference segment, score) like the SVM methods, so that the paper's
segment-level metrics apply too.
"""

from __future__ import annotations

import numpy as np

from mcaplace.recognition.segmentation import segment_of_frames
from mcaplace.recognition.sequence import VELOCITIES, local_contrast, search
from mcaplace.recognition.svm_array import squared_distances

WINDOW = 10  # frames: SeqSLAM's contrast window, and how far a distinct place must lie for the margin


def _distances(ref_features: np.ndarray, query_features: np.ndarray):
    X = np.asarray(ref_features, np.float64)

    def columns(lo: int, hi: int) -> np.ndarray:
        return np.sqrt(squared_distances(X, query_features[lo:hi]))
    return columns


def nearest_neighbour(ref_features: np.ndarray, query_features: np.ndarray, k: int = 10,
                      window: int = WINDOW) -> tuple[np.ndarray, np.ndarray]:
    """Each query frame's nearest reference frames (Euclidean on the scaled features): (places (n, k),
    confidence (n,))."""
    distances = _distances(ref_features, query_features)
    places, _, confidence = search(lambda lo, hi: -distances(lo, hi), len(query_features), 1, (1.0,), k, window,
                                   n_reference=len(ref_features))
    return places, confidence


def seqslam(ref_features: np.ndarray, query_features: np.ndarray, length: int = 20, window: int = WINDOW,
            velocities=VELOCITIES, k: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Sequence matching in the manner of SeqSLAM (Milford and Wyeth 2012): local contrast enhancement of
    the feature distances, then the straight-line sequence search: (places (n, k), confidence (n,))."""
    distances = _distances(ref_features, query_features)
    places, _, confidence = search(lambda lo, hi: local_contrast(-distances(lo, hi), window),
                                   len(query_features), length, velocities, k, window, n_reference=len(ref_features))
    return places, confidence


def by_vote(places: np.ndarray, confidence: np.ndarray, query_bounds: np.ndarray, ref_bounds: np.ndarray,
            n_ref: int) -> list[list[tuple[int, float]]]:
    """Frame answers to segments: each query frame votes for its answer's segment; a query segment's
    ranking is by the share of its frames voting (then by the best confidence among them, then index)."""
    ref_seg = segment_of_frames(ref_bounds, n_ref)
    S_ref = len(ref_bounds) - 1
    ranked = []
    for q in range(len(query_bounds) - 1):
        a, b = query_bounds[q], query_bounds[q + 1]
        answered = places[a:b] >= 0
        segs = ref_seg[places[a:b][answered]]
        votes = np.bincount(segs, minlength=S_ref).astype(float) / (b - a)
        best = np.full(S_ref, -np.inf)
        np.maximum.at(best, segs, confidence[a:b][answered])
        order = np.lexsort((np.arange(S_ref), -best, -votes))
        ranked.append([(int(r), float(votes[r])) for r in order if votes[r] > 0]
                      + [(int(r), 0.0) for r in order if votes[r] == 0])
    return ranked
