"""The evidence of a query frame at chosen reference frames only, with the SVMs' statistics from the model.
numpy and numba only.

The default recogniser's evidence (mcaplace.recognition.recogniser) for query frame q at reference frame r:

    e(q, r) = contrast(q, r) + svm_weight x sum_s w_s z_s(q, r) / sqrt(sum_s w_s^2)

- contrast: SeqSLAM's local contrast of the feature distance, -|q - x_r| against the same query's distances
  to the reference frames within +-contrast_window of r (a frame that resembles every place nearby is worth
  little);
- z_s: the decision of scale s's SVM of the segment holding r, standardised by that SVM's decisions on
  reference frames away from its segment (`svm_statistics`, computed at training and stored in the model):
  an SVM that fires for every frame says nothing. No statistics of the query are needed, so the first frame
  of a query has its evidence as the thousandth has;
- w_s: inversely proportional to the scale's segment size (a fine segment says where, a coarse one only
  roughly where).

`SparseEvidence.cells(...)` gives the likelihood exp(sharpness x e) of the cells the hypothesis filter holds,
each computed once per frame: a window's frames are consecutive, so that their local contrasts come from
running sums of one stretch of distances, and distances, kernel values and SVM decisions are memoised by
frame (windows overlap, and an SVM's support vectors are mostly shared by its block of segments:
mcaplace.recognition.svm_array.training_set); `pool(q)` the mean likelihood of a fixed sample of the
route's frames (the probability of places nobody follows). The cost of a frame is that of the frames
asked for, whatever the length of the route.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mcaplace.recognition.smo import JIT
from mcaplace.recognition.svm_array import SVMArray

TOP = 5          # each scale's best segments kept per frame, for the match messages
Z_MAX = 8.0      # an SVM's standardised decision is clipped here
STAT_SAMPLE = 256  # reference frames each SVM's statistics are taken over
POOL_RUNS, POOL_RUN = 8, 4  # the pool's sample: runs of consecutive frames (they share their distances)


def svm_statistics(array: SVMArray, X: np.ndarray, seed: int, exclusion: int,
                   share: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Each SVM's mean and spread of decisions over a sample of reference frames, leaving out the frames
    within `exclusion` of its segment (the same place): what makes its decisions comparable with other SVMs'
    for a query of any length, the first frame included. A frame at a time, by the kernels that score a
    query (`SparseEvidence.decisions`): memory stays that of one frame's decisions, whatever the route."""
    n, S = len(X), array.n_segments
    rng = np.random.default_rng([seed, 7, n])
    sample = np.sort(rng.choice(n, size=min(n, STAT_SAMPLE), replace=False))
    ev = SparseEvidence([array], X, [(np.zeros(S), np.ones(S))], 1, 0.0, seed, share)
    first, last = array.bounds[:-1], array.bounds[1:] - 1
    sums = np.zeros((2, 3, S))  # (frames away from the segment, every frame) x (count, sum, sum of squares)
    for j in sample:
        ev.frame(X[j])
        d = ev.decisions()
        away = (j < first - exclusion) | (j > last + exclusion)
        sums[0] += (away, np.where(away, d, 0.0), np.where(away, d * d, 0.0))
        sums[1] += (np.ones(S), d, d * d)
    count, total, squares = np.where(sums[0, 0] > 0, sums[0], sums[1])  # a tiny route: every frame
    mean = total / count
    spread = np.sqrt(np.maximum(squares / count - mean ** 2, 0.0))
    # An SVM that barely varies over the reference (a very small gamma) is measured in its scale's usual
    # spread, not its own: else any change of a query frame would count as many spreads.
    floor = max(0.1 * float(np.median(spread)), 1e-9)
    return mean, np.maximum(spread, floor)


@njit(inline="always", **JIT)
def _distance(j, q, qq, X, xsq, stamp, d_stamp, d_val):
    """The feature distance of the frame to reference frame j, memoised by the frame's stamp."""
    if d_stamp[j] != stamp:
        dot = 0.0
        for i in range(q.shape[0]):
            dot += q[i] * X[j, i]
        d_val[j] = math.sqrt(max(qq + xsq[j] - 2.0 * dot, 0.0))
        d_stamp[j] = stamp


@njit(inline="always", **JIT)
def _decision(gs, q, qq, X, xsq, stamp, d_stamp, d_val, block_of, block_off, block_frames, block_k, block_stamp,
              block_gamma, row_off, row_dual, own_off, own_frames, own_dual, intercept, gamma):
    """SVM gs's decision for the frame: its own frames' kernel values plus its block's, the support frames
    outside its segment shared by the block's SVMs (their negatives are drawn together), whose kernel values
    are computed once a frame. (Inlined where it is used: a compiled call with twenty arrays counts
    references to each.)"""
    g = gamma[gs]
    f = intercept[gs]
    for k in range(own_off[gs], own_off[gs + 1]):
        j = own_frames[k]
        _distance(j, q, qq, X, xsq, stamp, d_stamp, d_val)
        f += own_dual[k] * math.exp(-g * d_val[j] * d_val[j])
    b = block_of[gs]
    lo_b, hi_b = block_off[b], block_off[b + 1]
    shared = block_gamma[b] == g
    if shared and block_stamp[b] != stamp:
        for k in range(lo_b, hi_b):
            j = block_frames[k]
            _distance(j, q, qq, X, xsq, stamp, d_stamp, d_val)
            block_k[k] = math.exp(-g * d_val[j] * d_val[j])
        block_stamp[b] = stamp
    base = row_off[gs] - lo_b
    if shared:
        for k in range(lo_b, hi_b):
            f += row_dual[base + k] * block_k[k]
    else:  # SVMs of the block with gammas of their own (cross-validated): each its own kernel
        for k in range(lo_b, hi_b):
            w = row_dual[base + k]
            if w != 0.0:
                j = block_frames[k]
                _distance(j, q, qq, X, xsq, stamp, d_stamp, d_val)
                f += w * math.exp(-g * d_val[j] * d_val[j])
    return f


@njit(**JIT)
def _run(q, qq, X, xsq, f0, f1, stamp, d_stamp, d_val, e_stamp, e_val, window, svm_weight, seg_of, seg_base,
         block_of, block_off, block_frames, block_k, block_stamp, block_gamma, row_off, row_dual, own_off, own_frames,
         own_dual, intercept, gamma, mean, spread, weights, z_stamp, z_val, top_seg, top_z, v, c1, c2):
    """e(q, r) of the consecutive reference frames f0..f1-1, into e_val (memoised): the local contrast by
    running sums over the distances of f0 - window .. f1 - 1 + window."""
    n = X.shape[0]
    a, b = max(f0 - window, 0), min(f1 + window, n)
    c1[0] = 0.0
    c2[0] = 0.0
    for j in range(a, b):
        _distance(j, q, qq, X, xsq, stamp, d_stamp, d_val)
        x = -d_val[j]
        v[j - a] = x
        c1[j - a + 1] = c1[j - a] + x
        c2[j - a + 1] = c2[j - a] + x * x
    for r in range(f0, f1):
        if e_stamp[r] == stamp:
            continue
        lo, hi = max(r - window, 0) - a, min(r + window + 1, n) - a
        cnt = hi - lo
        m = (c1[hi] - c1[lo]) / cnt
        sd = math.sqrt(max((c2[hi] - c2[lo]) / cnt - m * m, 0.0))
        contrast = (v[r - a] - m) / max(sd, 1e-9)
        # The SVMs' evidence: each scale's z of the segment holding r, memoised per segment.
        svm = 0.0
        norm = 0.0
        for s in range(seg_of.shape[0]):
            gs = seg_base[s] + seg_of[s, r]
            if z_stamp[gs] != stamp:
                f = _decision(gs, q, qq, X, xsq, stamp, d_stamp, d_val, block_of, block_off, block_frames, block_k,
                              block_stamp, block_gamma, row_off, row_dual, own_off, own_frames, own_dual, intercept,
                              gamma)
                # A z beyond Z_MAX says no more than Z_MAX (an SVM nearly constant on the reference can put a
                # new frame thousands of its spreads away).
                z = max(min((f - mean[gs]) / spread[gs], Z_MAX), -Z_MAX)
                z_stamp[gs] = stamp
                z_val[gs] = z
                # This scale's best segments among those evaluated (insertion into the top few).
                K = top_seg.shape[1]
                if z > top_z[s, K - 1]:
                    p = K - 1
                    while p > 0 and top_z[s, p - 1] < z:
                        top_z[s, p] = top_z[s, p - 1]
                        top_seg[s, p] = top_seg[s, p - 1]
                        p -= 1
                    top_z[s, p] = z
                    top_seg[s, p] = gs - seg_base[s]
            svm += weights[s] * z_val[gs]
            norm += weights[s] * weights[s]
        e_stamp[r] = stamp
        e_val[r] = contrast + svm_weight * svm / math.sqrt(max(norm, 1e-300))


@njit(**JIT)
def decisions(q, qq, X, xsq, stamp, d_stamp, d_val, block_of, block_off, block_frames, block_k, block_stamp,
              block_gamma, row_off, row_dual, own_off, own_frames, own_dual, intercept, gamma, lo, out):
    """The decisions of SVMs lo .. lo + len(out) - 1 for the frame, into out (for the query's statistics)."""
    for k in range(out.shape[0]):
        gs = lo + k
        out[k] = _decision(gs, q, qq, X, xsq, stamp, d_stamp, d_val, block_of, block_off, block_frames, block_k,
                            block_stamp, block_gamma, row_off, row_dual, own_off, own_frames, own_dual, intercept,
                            gamma)


@njit(**JIT)
def cell_likelihood(q, qq, X, xsq, start, alive, span, lo, hi, n_cells, sharpness, like, stamp, d_stamp, d_val,
                    e_stamp, e_val, window, svm_weight, seg_of, seg_base, block_of, block_off, block_frames, block_k,
                    block_stamp, block_gamma, row_off, row_dual, own_off, own_frames, own_dual, intercept, gamma, mean,
                    spread, weights, z_stamp, z_val, top_seg, top_z, v, c1, c2):
    """The likelihood of every held cell (those of each window's span): exp(sharpness x e), of its frames'
    mean for a cell of several."""
    for k in range(start.shape[0]):
        if not alive[k] or span[k, 1] <= span[k, 0]:
            continue
        g0, g1 = max(start[k] + span[k, 0], 0), min(start[k] + span[k, 1], n_cells) - 1
        if g1 < g0:
            continue
        f0, f1 = lo[g0], hi[g1]
        for f in range(f0, f1, 4096):  # runs of at most 4096 frames (the scratch arrays' size)
            _run(q, qq, X, xsq, f, min(f + 4096, f1), stamp, d_stamp, d_val, e_stamp, e_val, window, svm_weight,
                 seg_of, seg_base, block_of, block_off, block_frames, block_k, block_stamp, block_gamma, row_off,
                 row_dual, own_off, own_frames, own_dual, intercept, gamma, mean, spread, weights, z_stamp, z_val,
                 top_seg, top_z, v, c1, c2)
        for j in range(span[k, 0], span[k, 1]):
            g = start[k] + j
            if g < 0 or g >= n_cells:
                like[k, j] = 0.0
                continue
            total = 0.0
            for r in range(lo[g], hi[g]):
                total += math.exp(min(sharpness * e_val[r], 300.0))
            like[k, j] = total / (hi[g] - lo[g])


@njit(**JIT)
def pool_likelihood(q, qq, X, xsq, sample, sharpness, stamp, d_stamp, d_val, e_stamp, e_val, window, svm_weight,
                    seg_of, seg_base, block_of, block_off, block_frames, block_k, block_stamp, block_gamma, row_off,
                    row_dual, own_off, own_frames, own_dual, intercept, gamma, mean, spread, weights, z_stamp, z_val,
                    top_seg, top_z, v, c1, c2):
    """The mean likelihood of the sample's frames (sorted, in runs of consecutive frames)."""
    i = 0
    total = 0.0
    m = sample.shape[0]
    while i < m:
        j = i
        while j + 1 < m and sample[j + 1] == sample[j] + 1:
            j += 1
        _run(q, qq, X, xsq, sample[i], sample[j] + 1, stamp, d_stamp, d_val, e_stamp, e_val, window, svm_weight,
             seg_of, seg_base, block_of, block_off, block_frames, block_k, block_stamp, block_gamma, row_off, row_dual,
             own_off, own_frames, own_dual, intercept, gamma, mean, spread, weights, z_stamp, z_val, top_seg, top_z, v,
             c1, c2)
        for r in range(sample[i], sample[j] + 1):
            total += math.exp(min(sharpness * e_val[r], 300.0))
        i = j + 1
    return total / max(m, 1)


@njit(**JIT)
def trajectory_boost(candidates, lo, n_cells, X, xsq, past_q, past_qq, past_mean, past_spread, past_sharp, past_progress,
                     n_past, progress, speeds, out):
    """For each candidate cell and speed: what the last n_past frames said of having come there at that speed,
    relative to a place chosen at random (log units of the filter's likelihood), from the feature distance
    alone (standardised by each past frame's distances to the pool's sample): a new hypothesis starts as
    if it had been followed for those frames (Lazy data association's search on demand, cheaply)."""
    dim = X.shape[1]
    for i in range(candidates.shape[0]):
        c = candidates[i]
        for v in range(speeds.shape[0]):
            total = 0.0
            for k in range(n_past):
                s = past_sharp[k]
                if s == 0.0:
                    continue
                g = c - (int(round(speeds[v] * progress)) - int(round(speeds[v] * past_progress[k])))
                if g < 0 or g >= n_cells:
                    continue
                r = lo[g]
                dot = 0.0
                for j in range(dim):
                    dot += past_q[k, j] * X[r, j]
                d = math.sqrt(max(past_qq[k] + xsq[r] - 2.0 * dot, 0.0))
                e = (past_mean[k] - d) / past_spread[k]
                total += s * e - 0.5 * s * s  # a random place's e is about N(0, 1): its boost averages 0
            out[i, v] = total


def _blocks(array: SVMArray, share: int) -> dict[str, np.ndarray]:
    """One scale's SVMs in blocks of `share` consecutive segments: each SVM's support frames inside its own
    segment (`own_*`, CSR), and those outside it as a dense row over its block's frames (`block_*`, `row_*`):
    the block's SVMs drew their negatives together, so that these are nearly the same few frames."""
    S, n = array.n_segments, int(array.bounds[-1])
    share = max(1, min(int(share), S))
    owner = np.repeat(np.arange(S), np.diff(array.sv_offsets))
    frames = array.support_frames.astype(np.int64)
    own = (frames >= array.bounds[owner]) & (frames < array.bounds[owner + 1])
    block_of = (np.arange(S) // share).astype(np.int64)
    n_blocks = int(block_of[-1]) + 1
    b_out = block_of[owner[~own]]
    keys, where = np.unique(b_out * n + frames[~own], return_inverse=True)
    block_frames = keys % n
    block_off = np.searchsorted(keys // n, np.arange(n_blocks + 1)).astype(np.int64)
    sizes = np.diff(block_off)[block_of]                     # each SVM's row: its block's frames
    row_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    row_dual = np.zeros(int(sizes.sum()))
    row_dual[row_off[owner[~own]] + where - block_off[b_out]] = array.dual[~own]
    first = np.arange(0, S, share)
    lo_g, hi_g = np.minimum.reduceat(array.gamma, first), np.maximum.reduceat(array.gamma, first)
    return {"block_of": block_of, "block_off": block_off, "block_frames": block_frames.astype(np.int64),
            "block_gamma": np.where(lo_g == hi_g, lo_g, np.nan), "row_off": row_off, "row_dual": row_dual,
            "own_off": np.concatenate([[0], np.cumsum(np.bincount(owner[own], minlength=S))]).astype(np.int64),
            "own_frames": frames[own], "own_dual": array.dual[own].astype(np.float64)}


class SparseEvidence:
    """The evidence of one pass over a query (a frame at a time: `frame(q)`, then `cells` and `pool`)."""

    def __init__(self, arrays: list[SVMArray], X: np.ndarray, statistics: list[tuple[np.ndarray, np.ndarray]],
                 contrast_window: int, svm_weight: float, seed: int, share: int = 1):
        self.X = np.ascontiguousarray(X, np.float64)
        n = len(self.X)
        self.xsq = (self.X ** 2).sum(axis=1)
        self.window, self.svm_weight = int(contrast_window), float(svm_weight)
        self.seg_of = np.stack([np.repeat(np.arange(a.n_segments), np.diff(a.bounds)) for a in arrays]).astype(np.int64)
        self.seg_base = np.concatenate([[0], np.cumsum([a.n_segments for a in arrays])[:-1]]).astype(np.int64)
        parts = [_blocks(a, share) for a in arrays]
        block_base = np.concatenate([[0], np.cumsum([len(p["block_gamma"]) for p in parts])[:-1]]).astype(np.int64)
        frame_base = np.concatenate([[0], np.cumsum([len(p["block_frames"]) for p in parts])[:-1]]).astype(np.int64)
        row_base = np.concatenate([[0], np.cumsum([len(p["row_dual"]) for p in parts])[:-1]]).astype(np.int64)
        own_base = np.concatenate([[0], np.cumsum([len(p["own_dual"]) for p in parts])[:-1]]).astype(np.int64)
        self.block_of = np.concatenate([p["block_of"] + b for p, b in zip(parts, block_base)])
        self.block_off = np.concatenate([p["block_off"][:-1] + f for p, f in zip(parts, frame_base)]
                                        + [[frame_base[-1] + len(parts[-1]["block_frames"])]]).astype(np.int64)
        self.block_frames = np.concatenate([p["block_frames"] for p in parts])
        self.block_gamma = np.concatenate([p["block_gamma"] for p in parts])
        self.row_off = np.concatenate([p["row_off"] + r for p, r in zip(parts, row_base)])
        self.row_dual = np.concatenate([p["row_dual"] for p in parts])
        self.own_off = np.concatenate([p["own_off"][:-1] + o for p, o in zip(parts, own_base)]
                                      + [[own_base[-1] + len(parts[-1]["own_dual"])]]).astype(np.int64)
        self.own_frames = np.concatenate([p["own_frames"] for p in parts])
        self.own_dual = np.concatenate([p["own_dual"] for p in parts])
        self.intercept = np.concatenate([a.intercept for a in arrays]).astype(np.float64)
        self.gamma = np.concatenate([a.gamma for a in arrays]).astype(np.float64)
        self.mean = np.concatenate([m for m, _ in statistics]).astype(np.float64)
        self.spread = np.concatenate([s for _, s in statistics]).astype(np.float64)
        self.weights = np.array([a.n_segments for a in arrays], np.float64) / arrays[-1].n_segments
        self.z_stamp = np.full(len(self.intercept), -1, np.int64)
        self.z_val = np.zeros(len(self.intercept))
        self.block_k = np.zeros(len(self.block_frames))
        self.block_stamp = np.full(len(self.block_gamma), -1, np.int64)
        self.d_stamp = np.full(n, -1, np.int64)
        self.d_val = np.zeros(n)
        scratch = 4096 + 2 * self.window + 1
        self.v, self.c1, self.c2 = np.zeros(scratch), np.zeros(scratch + 1), np.zeros(scratch + 1)
        self.e_stamp = np.full(n, -1, np.int64)
        self.e_val = np.zeros(n)
        self.top_seg = np.full((len(arrays), TOP), -1, np.int64)
        self.top_z = np.full((len(arrays), TOP), -np.inf)
        # The pool's sample: runs of consecutive frames spread along the route, the same for every pass.
        rng = np.random.default_rng([seed, 11, n])
        starts = np.sort(rng.choice(max(n - POOL_RUN + 1, 1), size=min(POOL_RUNS, max(n - POOL_RUN + 1, 1)),
                                    replace=False))
        self.sample = np.unique(np.clip(starts[:, None] + np.arange(POOL_RUN)[None, :], 0, n - 1).ravel())
        self.stamp = -1
        self.q = np.zeros(self.X.shape[1])
        self.qq = 0.0

    def frame(self, q: np.ndarray) -> None:
        """The next query frame (its adapted, scaled features): what `cells` and `pool` evaluate."""
        self.stamp += 1
        self.q = np.ascontiguousarray(q, np.float64)
        self.qq = float(self.q @ self.q)
        self.top_seg[:] = -1
        self.top_z[:] = -np.inf

    def args(self):
        """The memos and arrays the compiled kernels take, in their order."""
        return (self.stamp, self.d_stamp, self.d_val, self.e_stamp, self.e_val, self.window, self.svm_weight,
                self.seg_of, self.seg_base, self.block_of, self.block_off, self.block_frames, self.block_k,
                self.block_stamp, self.block_gamma, self.row_off, self.row_dual, self.own_off, self.own_frames,
                self.own_dual, self.intercept, self.gamma, self.mean, self.spread, self.weights, self.z_stamp,
                self.z_val, self.top_seg, self.top_z, self.v, self.c1, self.c2)

    def cells(self, start: np.ndarray, alive: np.ndarray, span: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              sharpness: float, like: np.ndarray) -> np.ndarray:
        """The likelihood of every held cell of the windows (start, alive, span), into `like` ((windows, W))."""
        cell_likelihood(self.q, self.qq, self.X, self.xsq, start, alive, span, lo, hi, len(lo), sharpness, like,
                        *self.args())
        return like

    def pool(self, sharpness: float) -> float:
        """The mean likelihood of the route's places (over its fixed sample)."""
        return float(pool_likelihood(self.q, self.qq, self.X, self.xsq, self.sample, sharpness, *self.args()))

    def standardise_by(self, statistics: "Moments") -> None:
        """Each SVM's mean and spread from now on (in place: the kernels hold these arrays)."""
        self.mean[:] = statistics.mean
        self.spread[:] = statistics.spread

    def decisions(self, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """The decisions for the frame of SVMs lo .. hi - 1 (every scale's, concatenated; default all)."""
        hi = len(self.intercept) if hi is None else hi
        out = np.empty(max(hi - lo, 0))
        decisions(self.q, self.qq, self.X, self.xsq, self.stamp, self.d_stamp, self.d_val, self.block_of,
                  self.block_off, self.block_frames, self.block_k, self.block_stamp, self.block_gamma, self.row_off,
                  self.row_dual, self.own_off, self.own_frames, self.own_dual, self.intercept, self.gamma, lo, out)
        return out

    @property
    def decisions_cost(self) -> int:
        """The work of one `decisions()` of every SVM (multiply-adds): what sets how many a frame can afford."""
        return int(self.X.size + len(self.own_dual) + len(self.row_dual))

    def best_segments(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per scale, the best segments among those evaluated this frame and their z, best first."""
        return [(self.top_seg[s].copy(), np.where(np.isfinite(self.top_z[s]), self.top_z[s], 0.0))
                for s in range(len(self.top_seg))]


class Moments:
    """Running mean and spread of each of a set of values, with a prior mean and spread worth `prior`
    observations each: a few observations move them a little, many decide them."""

    def __init__(self, mean: np.ndarray, spread: np.ndarray, prior: float):
        mean, spread = np.asarray(mean, np.float64), np.asarray(spread, np.float64)
        self.s1 = prior * mean
        self.s2 = prior * (spread ** 2 + mean ** 2)
        self.n = np.full(len(mean), float(prior))

    def __len__(self) -> int:
        return len(self.n)

    def add(self, x: np.ndarray, lo: int = 0) -> None:
        """One more observation of values lo .. lo + len(x) - 1."""
        part = slice(lo, lo + len(x))
        self.s1[part] += x
        self.s2[part] += x * x
        self.n[part] += 1.0

    def add_rows(self, X: np.ndarray) -> None:
        """One more observation of every value per row of X."""
        self.s1 += X.sum(axis=0)
        self.s2 += (X * X).sum(axis=0)
        self.n += len(X)

    @property
    def mean(self) -> np.ndarray:
        return self.s1 / self.n

    @property
    def variance(self) -> np.ndarray:
        return self.s2 / self.n - self.mean ** 2

    @property
    def spread(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.variance, 1e-18))


def query_statistics(statistics: list[tuple[np.ndarray, np.ndarray]], prior_frames: float) -> Moments:
    """Each SVM's statistics over the query's frames (every scale's SVMs, concatenated), with the model's as
    a prior worth `prior_frames` frames: an SVM that fires for every frame of this query says nothing of it
    (a texture that resembles a stretch of the route everywhere is not that stretch). Online, the frames so
    far, each SVM over those it was evaluated on (`add` a slice of SVMs a frame); in batch, a sample of the
    whole query. `SparseEvidence.standardise_by` reads them."""
    return Moments(np.concatenate([m for m, _ in statistics]), np.concatenate([s for _, s in statistics]),
                   prior_frames)
