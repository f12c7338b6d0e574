"""The SVM arrays: one RBF SVM per reference segment and scale (docs/method.md steps 4 and 5). Arrays in and out.

Training picks (C, gamma) by k-fold cross-validation over the paper's grid, fast and with libsvm's
decisions: the squared distances of a training set are computed once and every gamma's kernel is made
from them (precomputed kernels); libsvm's solver (`mcaplace.recognition.smo`) sweeps each fold's Cs in ascending order,
each fit starting from the previous solution, and stops fitting once a solution has no bounded support
vector, since every larger C then gives the same (hard-margin) solution.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from mcaplace.recognition import smo
from mcaplace.determinism import one_blas_thread

GRIDS = {
    # Paper section 4.2: C in 2^-1 .. 2^10, gamma in 2^-15 .. 2^-1, powers of two.
    "paper": (2.0 ** np.arange(-1, 11), 2.0 ** np.arange(-15, 0)),
    # A coarser grid (every other power) for quick runs.
    "coarse": (2.0 ** np.arange(-1, 11, 2), 2.0 ** np.arange(-15, 0, 2)),
}


def squared_distances(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    A = np.asarray(A, np.float64)
    B = np.asarray(B, np.float64)
    d = (A**2).sum(1)[:, None] + (B**2).sum(1)[None, :] - 2.0 * A @ B.T
    return np.maximum(d, 0.0)


def negative_segments(segment: int, n_segments: int, n_negatives: int | None, rng: np.random.Generator,
                      exclude_neighbours: bool = True, excluded: tuple[int, int] | None = None) -> np.ndarray:
    """The N other segments whose frames are the negatives of `segment` (None: all others): any but the
    segment and (with `exclude_neighbours`) its immediate neighbours, or any outside the `excluded` range
    of segments (first, last; it holds the segment). The draw costs the negatives, not the segments: a
    route of a million segments draws each one's in microseconds."""
    if excluded is None:
        near = int(exclude_neighbours)
        excluded = (segment - near, segment + near)
    lo, hi = max(int(excluded[0]), 0), min(int(excluded[1]), n_segments - 1)
    if n_segments - (hi - lo + 1) <= 0:  # tiny scales: neighbours are all there is
        lo = hi = segment
    others = n_segments - (hi - lo + 1)

    def segments(positions: np.ndarray) -> np.ndarray:  # a position among the others -> its segment
        positions = np.asarray(positions, np.int64)
        return np.where(positions < lo, positions, positions + (hi - lo + 1))

    if n_negatives is None or n_negatives >= others:
        return segments(np.arange(others))
    return np.sort(segments(rng.choice(others, size=n_negatives, replace=False)))


def cv_folds(y: np.ndarray, folds: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stratified folds without shuffling (scikit-learn's cv=k for classifiers): contiguous blocks of
    each class, which also keeps neighbouring frames of a segment together."""
    k = min(folds, int(min(np.sum(y == 1), np.sum(y == -1))))
    if k < 2:
        raise ValueError("cross-validation needs at least 2 frames of each class")
    from sklearn.model_selection import StratifiedKFold  # here: matching needs no scikit-learn (1.4 s to import)

    return list(StratifiedKFold(n_splits=k).split(np.zeros(len(y)), y))


def grid_search(X: np.ndarray, y: np.ndarray, Cs: np.ndarray, gammas: np.ndarray, folds: int = 5,
                tol: float = 1e-3, threads: int = 1) -> tuple[float, float, float, np.ndarray]:
    """Best (C, gamma) by mean cross-validated accuracy; ties: smallest C, then smallest gamma.

    Returns C, gamma, its accuracy, and the (len(Cs), len(gammas)) accuracy grid. `threads` > 1 runs the
    gammas in parallel threads (the solver releases the GIL); the result does not depend on it.
    """
    D = squared_distances(X, X)
    splits = cv_folds(y, folds)
    labels = np.where(y == 1, 1.0, -1.0)
    Cs = np.asarray(Cs, np.float64)

    def column(gamma: float) -> np.ndarray:
        K = np.exp(-gamma * D)
        total = np.zeros(len(Cs))
        for train, test in splits:  # summed in fold order: the same bits with or without threads
            total += smo.c_sweep(K, labels, train, test, Cs, tol)
        return total

    # Small gammas take the longest; started first, they keep both threads busy to the end.
    if threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            columns = list(pool.map(column, gammas))
    else:
        columns = [column(g) for g in gammas]
    acc = np.stack(columns, axis=1)
    acc /= len(splits)
    best = acc.max()
    # Rows are C ascending, columns gamma ascending: the first maximum in C-major order is the tie-break.
    ci, gi = np.argwhere(acc >= best - 1e-12)[0]
    return float(Cs[ci]), float(gammas[gi]), float(best), acc


def platt_fit(decision: np.ndarray, positive: np.ndarray, max_iter: int = 100) -> tuple[float, float]:
    """Platt's sigmoid P(y = 1 | f) = 1 / (1 + exp(A f + B)) fitted to held-out decision values, by the
    Newton method with backtracking of Lin, Lin and Weng (2007), as libsvm does."""
    f = np.asarray(decision, np.float64)
    prior1 = float(positive.sum())
    prior0 = float(len(positive) - prior1)
    hi, lo = (prior1 + 1) / (prior1 + 2), 1 / (prior0 + 2)
    t = np.where(positive > 0, hi, lo)
    A, B = 0.0, np.log((prior0 + 1) / (prior1 + 1))

    def objective(A, B):
        fApB = f * A + B
        return float(np.sum(np.where(fApB >= 0, t * fApB + np.log1p(np.exp(-fApB)),
                                     (t - 1) * fApB + np.log1p(np.exp(fApB)))))

    fval = objective(A, B)
    for _ in range(max_iter):
        fApB = f * A + B
        p = np.where(fApB >= 0, np.exp(-fApB) / (1 + np.exp(-fApB)), 1 / (1 + np.exp(fApB)))
        q = 1 - p
        d2 = p * q
        h11, h22, h21 = 1e-12 + np.sum(f * f * d2), 1e-12 + np.sum(d2), np.sum(f * d2)
        d1 = t - p
        g1, g2 = np.sum(f * d1), np.sum(d1)
        if abs(g1) < 1e-5 and abs(g2) < 1e-5:
            break
        det = h11 * h22 - h21 * h21
        dA, dB = -(h22 * g1 - h21 * g2) / det, -(-h21 * g1 + h11 * g2) / det
        gd = g1 * dA + g2 * dB
        step = 1.0
        while step >= 1e-10:
            newA, newB = A + step * dA, B + step * dB
            newf = objective(newA, newB)
            if newf < fval + 1e-4 * step * gd:
                A, B, fval = newA, newB, newf
                break
            step /= 2
        else:
            break
    return float(A), float(B)


def heldout_decisions(K: np.ndarray, y: np.ndarray, C: float, folds: int, tol: float = 1e-3) -> np.ndarray:
    """Decision values of every training frame from the fold that held it out (for Platt's fit), on the
    training set's kernel K at the chosen gamma."""
    out = np.empty(len(y))
    for train, test in cv_folds(y, folds):
        support, dual, b = smo.fit(K[np.ix_(train, train)], y[train], C, tol)
        out[test] = K[np.ix_(test, train)][:, support] @ dual + b
    return out


def training_set(bounds: np.ndarray, segment: int, n_negatives: int | None, seed: int, scale_id: int,
                 exclude_neighbours: bool = True, exclusion: int = 0, share: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The reference frames of one segment's SVM and their labels: +1.0 for the segment's own frames,
    -1.0 for the frames of the N negative segments (drawn independently of the order or process). With
    `exclusion` > 0, no negative segment comes within that many frames of the segment (the same place,
    seen a moment earlier or later, is no counter-example); else only the immediate neighbours are kept
    out (`exclude_neighbours`, the paper's setting). With `share` > 1, the segments of each block of
    `share` consecutive ones draw their negatives together, away from the whole block: an SVM of the block
    is still its own, but their support vectors are mostly the same frames, so that scoring a stretch of the
    route costs a stretch's distances (mcaplace.recognition.evidence)."""
    n_segments = len(bounds) - 1
    share = min(share, max(1, n_segments // 8))  # a short route: a block must leave most segments outside it
    block = segment // share
    members = np.arange(block * share, min((block + 1) * share, n_segments))  # share 1: the segment alone
    rng = np.random.default_rng([seed, scale_id, segment] if share == 1 else [seed, scale_id, block, share])
    first, last = bounds[members[0]], bounds[members[-1] + 1] - 1
    # The segments that are never negatives: a contiguous range (bounds increase), found by bisection.
    if exclusion > 0:  # those with a frame within `exclusion` of the segment (or block)
        excluded = (int(np.searchsorted(bounds[1:] - 1, first - exclusion, side="left")),
                    int(np.searchsorted(bounds[:-1], last + exclusion, side="right")) - 1)
    else:  # the segment (or block) and, with exclude_neighbours, the one either side
        near = int(exclude_neighbours)
        excluded = (int(members[0]) - near, int(members[-1]) + near)
    negatives = negative_segments(int(members[0]), n_segments, n_negatives, rng, exclude_neighbours, excluded)
    pos = np.arange(bounds[segment], bounds[segment + 1])
    neg = np.concatenate([np.arange(bounds[k], bounds[k + 1]) for k in negatives])
    return np.concatenate([pos, neg]), np.concatenate([np.ones(len(pos)), -np.ones(len(neg))])


def ranking_separation(decision: np.ndarray, y: np.ndarray) -> float:
    """The share of (positive, negative) training pairs whose decisions are in the right order (ties count
    half): 1 when the SVM tells its place from every negative, 0.5 when it tells nothing."""
    pos, neg = np.sort(decision[y > 0]), np.sort(decision[y <= 0])
    below = np.searchsorted(neg, pos, side="left")
    ties = np.searchsorted(neg, pos, side="right") - below
    return float((below + 0.5 * ties).sum() / max(1, len(pos) * len(neg)))


@dataclass
class TrainedSVM:
    """One segment's SVM as plain arrays: f(x) = sum_k dual[k] exp(-gamma |x - sv[k]|^2) + intercept."""

    support_vectors: np.ndarray   # (n_sv, d) float32
    support_frames: np.ndarray    # (n_sv,) int64 reference frame indices
    dual: np.ndarray              # (n_sv,) float64, signed (positive class = the segment)
    intercept: float
    gamma: float
    C: float
    cv_accuracy: float
    platt_a: float = -1.0         # P(segment | f) = 1 / (1 + exp(platt_a * f + platt_b))
    platt_b: float = 0.0
    separation: float = float("nan")  # share of (own frame, negative frame) pairs it ranks right (<= 0.5: trivial)
    fire_rate: float = float("nan")   # share of its own frames with a positive decision (0: never fires)


def warm_up() -> None:
    """Every path of the solver once on a tiny problem (fixed C and gamma; a grid with cross-validation and
    Platt's sigmoid), as training calls it: what smo.ensure_compiled compiles and caches."""
    rng = np.random.default_rng(0)
    X = rng.standard_normal((40, 3)).astype(np.float32)
    bounds = np.arange(0, 41, 4)
    train_segment_svm(X, bounds, 0, 3, [1.0], [0.5], 2, 0, 0)
    train_segment_svm(X, bounds, 0, 3, [0.5, 1.0], [0.25, 0.5], 2, 0, 0)


@one_blas_thread
def train_segment_svm(X: np.ndarray, bounds: np.ndarray, segment: int, n_negatives: int | None, Cs, gammas,
                      folds: int, seed: int, scale_id: int, exclude_neighbours: bool = True,
                      tol: float = 1e-3, threads: int = 1, exclusion: int = 0, share: int = 1) -> TrainedSVM:
    """Train the SVM of one reference segment: positives its frames, negatives N other segments' frames.
    With one C and one gamma, they are used as they are: no cross-validation (cv_accuracy -1) and no
    Platt sigmoid (an exemplar SVM of one frame could not be cross-validated anyway)."""
    frames, y = training_set(bounds, segment, n_negatives, seed, scale_id, exclude_neighbours, exclusion, share)
    Xs = X[frames].astype(np.float64)
    Cs, gammas = np.atleast_1d(np.asarray(Cs, np.float64)), np.atleast_1d(np.asarray(gammas, np.float64))
    fixed = len(Cs) == 1 and len(gammas) == 1
    if fixed:
        C, gamma, accuracy = float(Cs[0]), float(gammas[0]), -1.0
    else:
        C, gamma, accuracy, _ = grid_search(Xs, y, Cs, gammas, folds, tol, threads)
    K = np.exp(-gamma * squared_distances(Xs, Xs))  # the chosen kernel: the final fit and Platt's folds
    sv, dual, b = smo.fit(K, y, C, tol)
    platt_a, platt_b = (-1.0, 0.0) if fixed else platt_fit(heldout_decisions(K, y, C, folds, tol),
                                                           (y > 0).astype(np.float64))
    decision = K[:, sv] @ dual + b
    return TrainedSVM(Xs[sv].astype(np.float32), frames[sv].astype(np.int64), dual.astype(np.float64), b,
                      gamma, C, accuracy, platt_a, platt_b, ranking_separation(decision, y),
                      float(np.mean(decision[y > 0] > 0)))


@dataclass
class SVMArray:
    """All SVMs of one scale, stacked (CSR-like offsets) so that scoring is a few dense products."""

    bounds: np.ndarray            # (S + 1,) reference frame boundaries
    support_vectors: np.ndarray   # (total_sv, d) float32
    support_frames: np.ndarray    # (total_sv,) int64
    sv_offsets: np.ndarray        # (S + 1,) int64: SVM i owns rows sv_offsets[i]:sv_offsets[i + 1]
    dual: np.ndarray              # (total_sv,) float64
    intercept: np.ndarray         # (S,) float64
    gamma: np.ndarray             # (S,) float64
    C: np.ndarray                 # (S,) float64
    cv_accuracy: np.ndarray       # (S,) float64
    platt_a: np.ndarray           # (S,) float64 Platt sigmoid of each SVM
    platt_b: np.ndarray           # (S,) float64
    separation: np.ndarray         # (S,) float64 share of training pairs each SVM ranks right (NaN: unknown)
    fire_rate: np.ndarray          # (S,) float64 share of its own frames each SVM fires for (NaN: unknown)

    @property
    def n_segments(self) -> int:
        return len(self.bounds) - 1

    @classmethod
    def stack(cls, bounds: np.ndarray, svms: list[TrainedSVM]) -> "SVMArray":
        offsets = np.concatenate([[0], np.cumsum([len(s.dual) for s in svms])]).astype(np.int64)
        return cls(np.asarray(bounds, np.int64), np.concatenate([s.support_vectors for s in svms]),
                   np.concatenate([s.support_frames for s in svms]), offsets,
                   np.concatenate([s.dual for s in svms]), np.array([s.intercept for s in svms]),
                   np.array([s.gamma for s in svms]), np.array([s.C for s in svms]),
                   np.array([s.cv_accuracy for s in svms]), np.array([s.platt_a for s in svms]),
                   np.array([s.platt_b for s in svms]), np.array([s.separation for s in svms]),
                   np.array([s.fire_rate for s in svms]))

    def weights(self, n_reference: int):
        """(n_reference, S) sparse matrix of the dual coefficients by support frame: with one gamma for all
        SVMs, decisions = K(query, reference frames) @ weights + intercept, for every SVM at once."""
        from scipy.sparse import csc_matrix

        owner = np.repeat(np.arange(self.n_segments), np.diff(self.sv_offsets))
        return csc_matrix((self.dual, (self.support_frames, owner)), shape=(n_reference, self.n_segments))

    def trivial(self, by_sign: bool) -> np.ndarray:
        """(S,) bool: SVMs that say nothing of their place. Where firing scores come from the decision's
        sign and size (the paper), an SVM that never fires for its own frames (the constant "not this
        place" that cross-validation on 1:9 classes picks at C = 2^-1, gamma = 2^-15); where decisions are
        compared across frames (the default recogniser), one that does not rank its own frames above its
        negatives."""
        return self.fire_rate == 0 if by_sign else self.separation <= 0.5 + 1e-9

    @one_blas_thread
    def decision(self, Q: np.ndarray) -> np.ndarray:
        """(n_query, S) decision values of every SVM for every query frame.

        SVMs that share a gamma are scored together: one kernel block against all their support vectors,
        weighted by the dual coefficients and summed per SVM (np.add.reduceat over each SVM's columns).
        """
        Q = np.asarray(Q, np.float64)
        out = np.empty((len(Q), self.n_segments))
        sizes = np.diff(self.sv_offsets)
        sv_sq = (self.support_vectors.astype(np.float64) ** 2).sum(1)
        q_sq = (Q**2).sum(1)
        for gamma in np.unique(self.gamma):
            members = np.nonzero(self.gamma == gamma)[0]
            rows = np.concatenate([np.arange(self.sv_offsets[i], self.sv_offsets[i + 1]) for i in members])
            sv = self.support_vectors[rows].astype(np.float64)
            K = q_sq[:, None] + sv_sq[rows][None, :] - 2.0 * Q @ sv.T
            np.maximum(K, 0.0, out=K)
            K *= -gamma
            np.exp(K, out=K)
            K *= self.dual[rows][None, :]
            starts = np.concatenate([[0], np.cumsum(sizes[members])[:-1]])
            sums = np.add.reduceat(K, starts, axis=1) if len(rows) else np.zeros((len(Q), len(members)))
            sums[:, sizes[members] == 0] = 0.0  # reduceat's value for an empty group is not a sum
            out[:, members] = sums + self.intercept[members]
        return out


FIRING = ("logistic", "platt")


def firing_scores(mean_decision: np.ndarray, array: "SVMArray", method: str = "logistic") -> np.ndarray:
    """F(i, j), (S_ref, S_query), from the mean decision value of SVM i over query segment j's frames
    ((S_query, S_ref) in), mapped to a positive score (docs/method.md step 5): by the logistic function, or by
    each SVM's Platt sigmoid, which puts SVMs of different output levels on one probability scale."""
    if method == "logistic":
        return (1.0 / (1.0 + np.exp(-mean_decision))).T
    if method == "platt":
        z = np.clip(mean_decision * array.platt_a[None, :] + array.platt_b[None, :], -500, 500)
        return (1.0 / (1.0 + np.exp(z))).T
    raise ValueError(f"firing score must be one of {FIRING}, got {method!r}")


def recognition_distribution(F: np.ndarray) -> np.ndarray:
    """P(i | j) = F(i, j) / sum_i F(i, j): each query segment's place recognition distribution."""
    return F / F.sum(axis=0, keepdims=True)
