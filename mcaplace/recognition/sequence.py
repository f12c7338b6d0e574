"""Sequence matching: the one implementation of the straight-line sequence search (after SeqSLAM, Milford
and Wyeth 2012), used by the default recogniser on its fused evidence and by the SeqSLAM-style baseline on
feature distances alike. numpy and numba only.

Evidence matrices are (n_reference_frames, n_query_frames), higher = more alike. A query frame's sequence
score at reference frame r is the best, over the velocities, of the mean evidence along the straight line of
`length` query frames centred on it (the traverse is processed as a whole, so the frames after a query frame
are known too); lines that run off either traverse are averaged over the steps they have.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mcaplace.recognition.smo import JIT, fmax

VELOCITIES = (0.8, 0.9, 1.0, 1.1, 1.25)  # reference frames per query frame


def local_contrast(D: np.ndarray, window: int = 10) -> np.ndarray:
    """SeqSLAM's contrast enhancement along the reference axis: each entry minus the mean, over the std, of
    the reference frames within +-window of it, for the same query frame (a frame that resembles every
    place is worth little)."""
    n = D.shape[0]
    c = np.vstack([np.zeros((1, D.shape[1])), np.cumsum(D, axis=0, dtype=np.float64)])
    c2 = np.vstack([np.zeros((1, D.shape[1])), np.cumsum(np.square(D, dtype=np.float64), axis=0)])
    lo = np.clip(np.arange(n) - window, 0, n)
    hi = np.clip(np.arange(n) + window + 1, 0, n)
    cnt = (hi - lo)[:, None]
    mean = (c[hi] - c[lo]) / cnt
    var = np.maximum((c2[hi] - c2[lo]) / cnt - mean**2, 0)
    return ((D - mean) / np.maximum(np.sqrt(var), 1e-9)).astype(np.float32)


def standardise_columns(A: np.ndarray) -> np.ndarray:
    """Each query frame's column to zero mean and unit spread over the reference frames."""
    A = np.asarray(A, np.float64)
    return ((A - A.mean(axis=0)) / np.maximum(A.std(axis=0), 1e-12)).astype(np.float32)


def steps(length: int, velocities=VELOCITIES, centred: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(query offsets (L,), reference offsets (V, L)) of the lines: offsets from the line's query frame."""
    dq = np.arange(length) - (length // 2 if centred else length - 1)
    dr = np.round(np.asarray(velocities, np.float64)[:, None] * dq[None, :]).astype(np.int64)
    return dq.astype(np.int64), dr


@njit(**JIT)
def _line_means(ST, dq, dr, first, last):
    """ST is the evidence transposed, (n_query, n_ref), so that the inner loop runs along memory. Returns
    the best line mean of the query frames first..last-1, (last - first, n_ref)."""
    n_q, n_ref = ST.shape
    out = np.full((last - first, n_ref), -np.inf, dtype=np.float32)
    total = np.empty(n_ref, dtype=np.float32)
    count = np.empty(n_ref, dtype=np.float32)
    for j in range(first, last):
        row = out[j - first]
        for v in range(dr.shape[0]):
            total[:] = 0.0
            count[:] = 0.0
            for k in range(len(dq)):
                jq = j + dq[k]
                if jq < 0 or jq >= n_q:
                    continue
                r = dr[v, k]
                src = ST[jq]
                for i in range(max(0, -r), min(n_ref, n_ref - r)):
                    total[i] += src[i + r]
                    count[i] += 1.0
            for i in range(n_ref):
                if count[i] > 0:
                    row[i] = fmax(row[i], total[i] / count[i])
    return out


def sequence_scores(S: np.ndarray, length: int, velocities=VELOCITIES, columns: tuple[int, int] | None = None,
                    centred: bool = True) -> np.ndarray:
    """(n_ref, stop - start) sequence scores of the query columns `columns` (default all) of evidence S;
    S's other columns are the context the lines reach into."""
    start, stop = columns if columns is not None else (0, S.shape[1])
    if length <= 1:
        return np.asarray(S[:, start:stop], np.float32).copy()
    dq, dr = steps(length, velocities, centred)
    ST = np.ascontiguousarray(np.asarray(S, np.float32).T)
    return np.ascontiguousarray(_line_means(ST, dq, dr, start, stop).T)


def halo(length: int, velocities=VELOCITIES) -> int:
    """Query frames a line reaches on either side of its own (the context a block of columns needs)."""
    dq, _ = steps(length, velocities)
    return int(np.abs(dq).max()) if len(dq) else 0


@njit(**JIT)
def _best(ST, k, window):
    n, n_ref = ST.shape
    places = np.full((n, k), -1, np.int64)
    values = np.full((n, k), -np.inf)
    confidence = np.zeros(n)
    work = np.empty(n_ref)
    for j in range(n):
        work[:] = ST[j]
        lowest = np.inf
        for i in range(n_ref):
            lowest = min(lowest, work[i])
        for rank in range(k + 1):
            b, top = -1, -np.inf
            for i in range(n_ref):
                if work[i] > top:
                    b, top = i, work[i]
            if rank == 1:  # the best place farther than `window` from the answer
                confidence[j] = values[j, 0] - (top if b >= 0 else lowest)
            if b < 0 or rank == k:
                if rank < k:
                    continue
                break
            places[j, rank], values[j, rank] = b, top
            for i in range(max(0, b - window), min(n_ref, b + window + 1)):
                work[i] = -np.inf
    return places, values, confidence


def best_places(scores: np.ndarray, k: int = 10, window: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per query column of `scores` (n_ref, n): the k best distinct places (each more than `window`
    reference frames from the better ones), their scores, and the confidence of the first: its score
    minus the best score farther than `window` from it (a margin: high where one place stands out).
    Returns (places (n, k) int64, -1 padded; scores (n, k); confidence (n,))."""
    return _best(np.ascontiguousarray(np.asarray(scores, np.float64).T), int(k), int(window))


def search(evidence, n_query: int, length: int, velocities=VELOCITIES, k: int = 10, window: int = 10,
           block: int | None = None, n_reference: int | None = None):
    """The sequence search over a whole query, block by block: `evidence(lo, hi)` gives the evidence
    columns of query frames lo..hi-1 (n_ref, hi - lo); each block is searched with the context its lines
    reach into, so memory is a block times the reference however long the query. Returns best_places'
    (places (n, k), scores (n, k), confidence (n,))."""
    h = halo(length, velocities)
    block = block or (int(np.clip((1 << 21) // max(n_reference or 1, 1), 32, 512)) if n_reference else 512)
    places = np.full((n_query, k), -1, np.int64)
    values = np.full((n_query, k), -np.inf)
    confidence = np.zeros(n_query)
    for start in range(0, n_query, block):
        stop = min(n_query, start + block)
        lo, hi = max(0, start - h), min(n_query, stop + h)
        scores = sequence_scores(evidence(lo, hi), length, velocities, columns=(start - lo, stop - lo))
        places[start:stop], values[start:stop], confidence[start:stop] = best_places(scores, k, window)
    return places, values, confidence
