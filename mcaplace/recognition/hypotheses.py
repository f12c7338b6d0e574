"""The hypothesis filter: the place filter over a bounded set of place hypotheses, in either direction along
the route, fed by candidate places. numpy and numba only.

The model is the place filter's (mcaplace.recognition.place_filter): a hidden Markov model over (place,
speed) on the reference's grid of cells, plus "elsewhere" (not on this route), driven by how far the query
moved and observing each place's evidence. What differs is how much of it is held:

- **Hypotheses are windows.** A window is a dense block of `cells` consecutive cells times every speed; at
  most `windows` of them are held, wherever the probability is. Every cell holds the *pool*'s density
  (the probability of being on the route at a place nobody follows, spread evenly over the route), a
  window's cells what it knows beyond that, so that the cost of a step is the windows', whatever the
  route's length.
- **Speeds are signed.** Half the speeds drive the route forward, half backward: a query driving the route
  backwards, or turning round (a speed jump), is followed like any other.
- **Candidates relocalise.** Each frame, the candidate places of a nearest-neighbour index (mcaplace.
  recognition.candidates) that no window's span (its cells of any weight) is near start windows of their
  own, holding the pool's density; one that an unsure window spans but holds less of than the pool does
  takes the pool's share there. A query that starts anywhere, or comes back to the route, is found without
  a warm-up.
- **The route ends.** A hypothesis driven past either end of the route leaves it ("elsewhere"), rather
  than piling up on the last place.

Each step: `predict` (speeds mix, places move by each speed's shift, spread to their neighbours, leave or
relocalise), `claim` and `spawn` at the candidates, the caller computes each held cell's likelihood, then
`observe`, which also normalises, re-centres each window on its mass, folds overlapping windows together and drops
those no likelier than the pool. The answer of a frame is read out of the held probability over reference
frames (mcaplace.recognition.posterior). Batch (smoothed) answers combine the forward pass with a second
pass over the reversed query (posterior.combine: the two-filter smoother; the reversed chain is the same
chain with the speeds negated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mcaplace.recognition import posterior
from mcaplace.recognition.smo import JIT as _JIT

# Without fastmath: with it, LLVM reassociated the filter's sums differently when a kernel was compiled and
# when it was loaded from the cache, so that a machine's first run and its next differed in a confidence's
# last bit (4e-16). Exact sums cost the filter nothing measurable (0.9-1.0 ms a frame online either way).
JIT = dict(_JIT, fastmath=False)

# Pools: the route's probability that no window holds (U, spread over the route) and elsewhere's (E).
U, E = 0, 1
# A window's cells below this share of its likeliest cell's probability return to the pool: a sure
# hypothesis costs the few cells it is sure of, an unsure one its whole window.
SPAN = 1e-4
SPAWN = 2  # cells either side of a candidate that a new window holds


@dataclass(frozen=True)
class Grid:
    """The reference's cells (mcaplace.recognition.place_filter.reference_grid): each cell's frames
    lo..hi-1, which cells are frames where the reference stood still, and the moving cells in order (to
    skip the still ones)."""

    lo: np.ndarray        # (n_cells,) int64
    hi: np.ndarray        # (n_cells,) int64
    still: np.ndarray     # (n_cells,) bool
    moving: np.ndarray    # (n_moving,) int64 cells where the reference moved, in order
    moving_le: np.ndarray  # (n_cells,) int64 index in `moving` of the last moving cell at or before each cell
    moving_ge: np.ndarray  # (n_cells,) int64 index in `moving` of the first moving cell at or after each cell
    cell_of: np.ndarray   # (n_ref,) int64 the cell of each reference frame
    still_before: np.ndarray  # (n_cells + 1,) int64 still cells before each cell

    @property
    def n_cells(self) -> int:
        return len(self.lo)

    @classmethod
    def of(cls, cells: np.ndarray, still: np.ndarray) -> "Grid":
        """From the cell of each reference frame (non-decreasing from 0) and the still cells."""
        cells = np.asarray(cells, np.int64)
        n_ref, n_cells = len(cells), int(cells[-1]) + 1
        want = np.arange(n_cells)
        lo, hi = np.searchsorted(cells, want, "left"), np.searchsorted(cells, want, "right")
        # A cell no frame fell in (the reference jumped a distance or a time) sees its nearest frame.
        empty = lo == hi
        after, before = np.minimum(lo, n_ref - 1), np.maximum(lo - 1, 0)
        nearest = np.where(np.abs(cells[before] - want) <= np.abs(cells[after] - want), before, after)
        lo, hi = np.where(empty, nearest, lo), np.where(empty, nearest + 1, hi)
        still = np.asarray(still, bool)
        moving = np.flatnonzero(~still).astype(np.int64)
        count = np.cumsum(~still)
        return cls(lo.astype(np.int64), hi.astype(np.int64), still, moving, (count - 1).astype(np.int64),
                   np.concatenate([[0], count[:-1]]).astype(np.int64), cells,
                   np.concatenate([[0], np.cumsum(still)]).astype(np.int64))


def ladder(speeds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed speeds from positive ones (backward first, then forward, each ascending in size from the
    middle), and each speed's range of neighbours (its own direction's)."""
    pos = np.sort(np.asarray(speeds, np.float64))
    k = len(pos)
    signed = np.concatenate([-pos[::-1], pos])
    first = np.r_[np.zeros(k, np.int64), np.full(k, k, np.int64)]
    last = np.r_[np.full(k, k - 1, np.int64), np.full(k, 2 * k - 1, np.int64)]
    return signed, first, last


@njit(**JIT)
def _predict(a, start, alive, span, still_cells, still_before, moving, moving_le, moving_ge, shifts, query_still,
             first, last, prior, p, keep):
    """Every held window one step forward, in place. p = (speed_change, speed_jump, position_noise, skip).
    Each window holds probability only on its span of cells (span[k] = first, end): after the step, the
    span is the cells holding at least SPAN of its likeliest cell's (the rest goes to the pool), so that a
    sure hypothesis costs the few cells it is sure of. Returns (probability driven past the route's ends,
    probability moved out of the windows or their spans)."""
    N, n_v, W = a.shape
    n_cells = still_cells.shape[0]
    n_moving = moving.shape[0]
    change, jump, noise, skip = p[0], p[1], p[2], p[3]
    centre = (1.0 - 2.0 * noise) * keep
    side = noise * keep
    gone = 0.0
    out = 0.0
    total = np.empty(W)
    total2 = np.empty(W + 2)
    row = np.zeros(W)
    B = np.zeros((n_v, W + 2))  # the moved and spread state, one cell of margin either side
    forward_from = n_v // 2
    for k in range(N):
        if not alive[k]:
            continue
        s0 = start[k]
        A = a[k]
        c_lo, c_hi = span[k, 0], span[k, 1]
        for c in range(c_lo, c_hi):
            t = 0.0
            for v in range(n_v):
                t += A[v, c]
            total[c] = t
        jlo, jhi = W + 2, -1  # the cells of B this window writes
        for v in range(n_v):
            # Speeds persist, move to a neighbour of the same direction, or jump to any (turning round too).
            has_up = v + 1 <= last[v]
            has_down = v - 1 >= first[v]
            stay = 1.0 - jump - (change if has_up else 0.0) - (change if has_down else 0.0)
            jv = jump * prior[v]
            for c in range(c_lo, c_hi):
                m = stay * A[v, c] + jv * total[c]
                if has_down:
                    m += change * A[v - 1, c]
                if has_up:
                    m += change * A[v + 1, c]
                row[c] = m
            s = shifts[v]
            ahead = v >= forward_from
            Bv = B[v]
            # The usual case: the query moved, and no end of the route nor any frame where the reference
            # stood still is within the shift's reach: every place moves by s, then spreads.
            lo_reach, hi_reach = s0 + min(s, 0) - 1, s0 + W + max(s, 0) + 1
            if (not query_still and lo_reach >= 0 and hi_reach <= n_cells
                    and still_before[hi_reach] == still_before[lo_reach]):
                for c in range(c_lo, c_hi):
                    m = row[c]
                    j = c + s + 1
                    if j < 1 or j > W:
                        out += keep * m
                    else:
                        Bv[j - 1] += side * m
                        Bv[j] += centre * m
                        Bv[j + 1] += side * m
                if c_hi > c_lo:
                    jlo = max(min(jlo, c_lo + s), 0)
                    jhi = min(max(jhi, c_hi - 1 + s + 2), W + 1)
                continue
            for c in range(c_lo, c_hi):
                m = row[c]
                if m == 0.0:
                    continue
                g = s0 + c
                t1 = g
                t2 = g
                w2 = 0.0
                if query_still:
                    # The query stood still: the place holds, or passes a frame where the reference stood
                    # still too (both stopped at one place; the reference's stop may start a frame later).
                    if ahead:
                        if g + 1 < n_cells and (still_cells[g + 1] or (g + 2 < n_cells and still_cells[g + 2])):
                            t1 = g + 1
                    elif g - 1 >= 0 and (still_cells[g] or still_cells[g - 1]):
                        t1 = g - 1
                else:
                    t1 = g + s
                    # Where the reference stood still within the shift, the query may pass those frames
                    # too (it stopped where the query did not): the evidence decides, by `skip`.
                    if n_moving > 0:
                        if s >= 1:
                            past = moving[min(moving_le[g] + s, n_moving - 1)]
                            if past > t1:
                                t2 = past
                                w2 = skip
                        elif s <= -1:
                            past = moving[max(moving_ge[g] + s, 0)]
                            if past < t1:
                                t2 = past
                                w2 = skip
                for q in range(2):
                    t = t1 if q == 0 else t2
                    w = (1.0 - w2) if q == 0 else w2
                    if w == 0.0:
                        continue
                    if t < 0 or t >= n_cells:
                        gone += w * m  # driven past an end of the route: no longer on it
                        continue
                    x = w * m
                    j = t - s0 + 1  # in B, with its margin
                    if j < 1 or j > W:
                        out += keep * x  # it and its spread leave the window
                        continue
                    jlo = min(jlo, j - 1)
                    jhi = max(jhi, j + 1)
                    # Position noise to each neighbour, reflecting at the route's ends.
                    if t == 0:
                        Bv[j] += centre * x + side * x
                        Bv[j + 1] += side * x
                    elif t == n_cells - 1:
                        Bv[j] += centre * x + side * x
                        Bv[j - 1] += side * x
                    else:
                        Bv[j - 1] += side * x
                        Bv[j] += centre * x
                        Bv[j + 1] += side * x
        # The new span: the cells holding at least SPAN of the likeliest cell's probability (B is zero
        # outside jlo..jhi, the cells this window wrote).
        peak = 0.0
        for c in range(jlo, jhi + 1):
            t = 0.0
            for v in range(n_v):
                t += B[v, c]
            total2[c] = t
            peak = max(peak, t)
        first_c, last_c = W, -1
        for c in range(max(jlo, 1), min(jhi, W) + 1):
            if total2[c] >= SPAN * peak and total2[c] > 0.0:
                first_c = min(first_c, c - 1)
                last_c = c - 1
        for c in range(c_lo, c_hi):
            for v in range(n_v):
                A[v, c] = 0.0
        for c in range(jlo, jhi + 1):
            inside = first_c <= c - 1 <= last_c
            if inside:
                for v in range(n_v):
                    A[v, c - 1] = B[v, c]
            else:
                out += total2[c]
            for v in range(n_v):
                B[v, c] = 0.0
        span[k, 0], span[k, 1] = (first_c, last_c + 1) if last_c >= 0 else (0, 0)
    return gone, out


# What becomes of a candidate (_place).
NEW, TOP_UP, COVERED, FULL = 0, 1, 2, 3


@njit(**JIT)
def _place(a, start, alive, age, span, c, density, n_cells):
    """Where candidate cell c goes: (slot, what). A window whose span is near c covers it (COVERED); but where
    that window held its cells before this frame and holds less at c than the pool does (an unsure window,
    spread thin over its cells), c takes the pool's share, as a new window's cell would (TOP_UP): an unsure
    window must not hide a candidate it barely holds. Else a new window in a free slot (NEW: its start,
    span and age set), or none is free (FULL)."""
    N, n_v, W = a.shape
    free = -1
    for k in range(N):
        if alive[k]:
            # Covered where the window holds probability: a window whose mass moved on does not hide
            # a candidate in the rest of its cells.
            if start[k] + span[k, 0] - SPAWN <= c < start[k] + span[k, 1] + SPAWN:
                j = c - start[k]
                if age[k] == 0 or not 0 <= j < W:
                    return k, COVERED
                held = 0.0
                for v in range(n_v):
                    held += a[k, v, j]
                if held >= n_v * density:
                    return k, COVERED
                span[k, 0], span[k, 1] = min(span[k, 0], j), max(span[k, 1], j + 1)
                return k, TOP_UP
        elif free < 0:
            free = k
    if free < 0:
        return -1, FULL
    s0 = c - W // 2
    s0 = max(min(s0, n_cells - W), 0) if n_cells >= W else s0
    start[free] = s0
    alive[free] = True
    age[free] = 0
    span[free, 0], span[free, 1] = max(c - SPAWN - s0, 0), min(c + SPAWN + 1 - s0, W)
    return free, NEW


@njit(**JIT)
def _claim(a, start, alive, age, span, candidates, limit, density, n_cells, picked, slots, kinds):
    """Which of the candidate cells (distinct, best first) get a new window (at most `limit`, while a slot is
    free) or the pool's share in an unsure window (_place): their indices, slots and kinds into `picked`,
    `slots` and `kinds`, the windows' start, span and age set. How many. `_fill` then writes their
    probability, once what the frames before say of each candidate (trajectory_boost) is known: it is
    computed for these alone."""
    made = 0
    n = 0
    for i in range(candidates.shape[0]):
        if made >= limit:
            break
        c = candidates[i]
        if c < 0 or c >= n_cells:
            continue
        k, what = _place(a, start, alive, age, span, c, density, n_cells)
        if what == FULL:
            break
        if what == COVERED:
            continue
        picked[n], slots[n], kinds[n] = i, k, what
        n += 1
        made += what == NEW
    return n


@njit(**JIT)
def _fill(a, start, span, candidates, picked, slots, kinds, n, boost, density, n_cells):
    """What `_claim` picked: each new window holds the pool's `density` on its cells, times exp(boost[m, v])
    at the candidate's own cell (what the frames before said of each speed's way there); a candidate an
    unsure window barely holds takes that at its cell. Returns the probability taken from the pool."""
    _, n_v, W = a.shape
    taken = 0.0
    for m in range(n):
        k, c = slots[m], candidates[picked[m]]
        s0 = start[k]
        if kinds[m] == TOP_UP:
            for v in range(n_v):
                x = density * math.exp(min(boost[m, v], 30.0))
                a[k, v, c - s0] += x
                taken += x
            continue
        # The candidate says where, within a few cells, not how fast: its cells at every speed hold the
        # pool's density; the window's span then grows with the speeds' spread.
        j0, j1 = span[k, 0], span[k, 1]
        for v in range(n_v):
            for j in range(W):
                g = s0 + j
                a[k, v, j] = density if (j0 <= j < j1 and 0 <= g < n_cells) else 0.0
            a[k, v, c - s0] *= math.exp(min(boost[m, v], 30.0))
            for j in range(j0, j1):
                taken += a[k, v, j]
    return taken


@njit(**JIT)
def _observe(a, start, alive, span, like, n_cells):
    """Multiply each held cell by its likelihood (like: (N, W)). Returns the windows' new total."""
    N, n_v, W = a.shape
    total = 0.0
    for k in range(N):
        if not alive[k]:
            continue
        for j in range(span[k, 0], span[k, 1]):
            g = start[k] + j
            L = like[k, j] if 0 <= g < n_cells else 0.0
            for v in range(n_v):
                a[k, v, j] *= L
                total += a[k, v, j]
    return total


@njit(**JIT)
def _tidy(a, start, alive, age, span, density, n_cells, keep_over, floor):
    """After an observation (normalised): re-centre each window on its mass (the cells it leaves return to
    the pool), fold windows less than half a window apart into the likelier one where they fit, and drop
    the windows whose best state is not `keep_over` times the pool's density (after 3 frames) or below
    `floor` of the likeliest window. Returns the probability returned to the pool."""
    N, n_v, W = a.shape
    back = 0.0
    shifted = np.empty((n_v, W))
    mass = np.zeros(N)
    for k in range(N):
        if not alive[k]:
            continue
        total = 0.0
        centre = 0.0
        for j in range(span[k, 0], span[k, 1]):
            t = 0.0
            for v in range(n_v):
                t += a[k, v, j]
            total += t
            centre += j * t
        if total > 0.0:
            shift = int(round(centre / total - (W - 1) / 2.0))
            s_new = start[k] + shift
            if n_cells >= W:
                s_new = max(min(s_new, n_cells - W), 0)
            shift = s_new - start[k]
            # Re-centred once the mass is an eighth of a window off centre (a copy of the window), or
            # flush with an end of the route as soon as it would move towards it: a window kept short of
            # the end would let its mass flow out of its last cells while the route goes on.
            flush = n_cells >= W and shift != 0 and (s_new == 0 or s_new == n_cells - W)
            if abs(shift) >= max(1, W // 8) or flush:
                for v in range(n_v):
                    for j in range(W):
                        src = j + shift
                        shifted[v, j] = a[k, v, src] if 0 <= src < W else 0.0
                    for j in range(W):
                        if not (0 <= j - shift < W):
                            back += a[k, v, j]
                a[k] = shifted
                start[k] = s_new
                span[k, 0] = max(span[k, 0] - shift, 0)
                span[k, 1] = min(span[k, 1] - shift, W)
                if span[k, 1] <= span[k, 0]:
                    span[k, 0], span[k, 1] = 0, 0
        mass[k] = total
    # Fold a window into a likelier one less than half a window away (the states they share add up), where
    # the cells it holds fit in the likelier one's: folded, a window that holds the cells next to the other's
    # lost them to the pool (a new window at the true place was folded away into an unsure one's, frame after
    # frame, until the query had driven out of its reach). Held cells in two windows add up (`held`).
    for k in range(N):
        if not alive[k]:
            continue
        for m in range(N):
            if m == k or not alive[m] or mass[m] > mass[k] or (mass[m] == mass[k] and m < k):
                continue
            d = start[m] - start[k]
            if abs(d) >= W // 2 or not (0 <= span[m, 0] + d and span[m, 1] + d <= W):
                continue
            for v in range(n_v):
                for j in range(span[m, 0], span[m, 1]):
                    a[k, v, j + d] += a[m, v, j]
                    a[m, v, j] = 0.0
            lo_m, hi_m = span[m, 0] + d, span[m, 1] + d
            if hi_m > lo_m:
                if span[k, 1] > span[k, 0]:
                    span[k, 0], span[k, 1] = min(span[k, 0], lo_m), max(span[k, 1], hi_m)
                else:
                    span[k, 0], span[k, 1] = lo_m, hi_m
            mass[k] += mass[m]
            mass[m] = 0.0
            alive[m] = False
    top = 0.0
    for k in range(N):
        if alive[k]:
            top = max(top, mass[k])
    for k in range(N):
        if not alive[k]:
            continue
        age[k] += 1
        best = 0.0
        for v in range(n_v):
            for j in range(span[k, 0], span[k, 1]):
                best = max(best, a[k, v, j])
        if mass[k] < floor * top or (age[k] > 3 and best < keep_over * density):
            back += mass[k]
            alive[k] = False
            for v in range(n_v):
                for j in range(span[k, 0], span[k, 1]):
                    a[k, v, j] = 0.0
    return back


@njit(**JIT)
def density(n_v, n_cells, pools):
    """The pool's probability per (cell, speed) state: spread over every cell of the route, held or not (a
    window's cells hold what it knows beyond it, as posterior.combine counts them). Spread over the cells no window
    holds only, it would pile up on the few left where the windows nearly cover a short route."""
    return pools[U] / (n_v * max(n_cells, 1))


@njit(**JIT)
def advance(a, start, alive, span, pools, still, still_before, moving, moving_le, moving_ge, shifts, query_still,
            first, last, prior, rates, moved):
    """From the frame before to this one: `shifts` cells for each speed, whether the query stood still, and
    how far it moved (`moved`, at most 1: a query that did not move keeps its state). rates = (speed_change,
    speed_jump, position_noise, skip, leave, relocalise, join), per frame moved."""
    moved = min(max(moved, 0.0), 1.0)
    leave, reloc, join = rates[4] * moved, rates[5] * moved, rates[6] * moved
    keep = 1.0 - leave - reloc
    route = pools[U]
    N, n_v, W = a.shape
    for k in range(N):
        if alive[k]:
            for v in range(n_v):
                for j in range(span[k, 0], span[k, 1]):
                    route += a[k, v, j]
    p = np.array([rates[0] * moved, rates[1] * moved, rates[2] * moved, rates[3]])
    gone, out = _predict(a, start, alive, span, still, still_before, moving, moving_le, moving_ge, shifts,
                         query_still, first, last, prior, p, keep)
    elsewhere = pools[E]
    pools[E] = elsewhere * (1.0 - join) + leave * route + gone
    pools[U] = pools[U] * keep + out + reloc * route + join * elsewhere


@njit(**JIT)
def observe(a, start, alive, age, span, pools, like, pool_like, elsewhere_like, n_cells, keep_over, floor):
    """This frame's likelihoods: of each held cell ((windows, cells)), of the pool (the mean over the
    route's places), and of elsewhere; then normalise and tidy the windows. False if nothing is left."""
    N, n_v, W = a.shape
    held = _observe(a, start, alive, span, like, n_cells)
    pools[U] *= pool_like
    pools[E] *= elsewhere_like
    total = held + pools[U] + pools[E]
    if not (total > 0.0 and total < np.inf):
        return False
    for k in range(N):
        if alive[k]:
            for v in range(n_v):
                for j in range(span[k, 0], span[k, 1]):
                    a[k, v, j] /= total
    pools[U] /= total
    pools[E] /= total
    pools[U] += _tidy(a, start, alive, age, span, density(n_v, n_cells, pools), n_cells, keep_over, floor)
    return True


class HypothesisFilter:
    """The filter over one pass of a query, frame by frame: `predict(...)`, `claim(candidates)`, `spawn(boost)`,
    the caller's likelihood of every held cell (`start`, `alive`: the windows), `observe(like, ...)`, then
    `held()`."""

    def __init__(self, grid: Grid, speeds, conf, cells: int, windows: int, spawn: int, keep_over: float):
        self.grid = grid
        self.speeds, self.first, self.last = ladder(speeds)
        self.n_v = len(self.speeds)
        self.prior = np.full(self.n_v, 1.0 / self.n_v)
        self.rates = np.array([conf.speed_change, conf.speed_jump, conf.position_noise, conf.skip, conf.leave,
                               conf.relocalise, conf.join], np.float64)
        W = min(int(cells), max(grid.n_cells, 1))
        self.a = np.zeros((int(windows), self.n_v, W))
        self.start = np.zeros(int(windows), np.int64)
        self.alive = np.zeros(int(windows), np.bool_)
        self.age = np.zeros(int(windows), np.int64)
        self.span = np.zeros((int(windows), 2), np.int64)  # each window's cells holding probability: first, end
        self.pools = np.array([conf.on_route, 1.0 - conf.on_route])
        self.spawn_limit, self.keep_over = int(spawn), float(keep_over)
        # What `claim` picked for `spawn`: the candidates, and each pick's index, slot and kind.
        self._claimed, self._n_claimed = np.zeros(0, np.int64), 0
        self._picked, self._slots, self._kinds = (np.zeros(0, np.int64) for _ in range(3))
        # What `held` writes: the held cells and their probability by direction.
        self.cells = np.empty(int(windows) * W, np.int64)
        self.forward = np.empty(int(windows) * W)
        self.backward = np.empty(int(windows) * W)
        self.n_held = 0  # entries `held` wrote last
        self.dwell = 0  # frames the query has stood still (where a cell holds several frames: which of them)

    def density(self) -> float:
        """The pool's probability per (cell, speed) state."""
        return float(density(self.n_v, self.grid.n_cells, self.pools))

    def direction_density(self) -> float:
        """The pool's probability per cell and direction of travel (what posterior.combine takes)."""
        return self.density() * self.n_v / 2

    def predict(self, shifts: np.ndarray, query_still: bool, moved: float) -> None:
        g = self.grid
        advance(self.a, self.start, self.alive, self.span, self.pools, g.still, g.still_before, g.moving, g.moving_le,
                g.moving_ge, np.asarray(shifts, np.int64), bool(query_still), self.first, self.last, self.prior,
                self.rates, float(moved))

    def lose(self, keep: float) -> None:
        """The place is all but lost (a gap in the recording): all but `keep` of the windows' probability
        returns to the pool, spread over the route, so that the candidates' new windows compete with them."""
        for k in np.flatnonzero(self.alive):
            lo, hi = self.span[k]
            self.pools[U] += (1.0 - keep) * float(self.a[k, :, lo:hi].sum())
            self.a[k] *= keep

    def claim(self, candidates: np.ndarray) -> np.ndarray:
        """Which of the candidate cells (distinct, best first) get a new window or the pool's share in an
        unsure window (their indices, best first); the windows are placed, `spawn` fills them."""
        self._claimed = candidates = np.asarray(candidates, np.int64)
        if len(self._picked) < len(candidates):
            self._picked, self._slots, self._kinds = (np.zeros(len(candidates), np.int64) for _ in range(3))
        self._n_claimed = int(_claim(self.a, self.start, self.alive, self.age, self.span, candidates,
                                     self.spawn_limit, self.density(), self.grid.n_cells, self._picked,
                                     self._slots, self._kinds))
        return self._picked[:self._n_claimed]

    def spawn(self, boost: np.ndarray) -> None:
        """What `claim` picked, with each one's boost by speed ((picked, speeds))."""
        taken = _fill(self.a, self.start, self.span, self._claimed, self._picked, self._slots, self._kinds,
                      self._n_claimed, boost, self.density(), self.grid.n_cells)
        self.pools[U] = max(self.pools[U] - taken, 0.0)

    def observe(self, like: np.ndarray, pool_like: float, elsewhere_like: float) -> None:
        if not observe(self.a, self.start, self.alive, self.age, self.span, self.pools, like, float(pool_like),
                       float(elsewhere_like), self.grid.n_cells, self.keep_over, FLOOR):
            raise FloatingPointError("the hypotheses lost all probability")

    def held(self) -> int:
        """The held probability by cell into `cells`, `forward` and `backward` (sorted distinct); how many
        (also kept as `n_held`)."""
        self.n_held = int(posterior.held(self.a, self.start, self.alive, self.span, self.grid.n_cells, self.cells, self.forward,
                               self.backward))
        return self.n_held

    def answer(self, k: int, window: int, distinct: int) -> tuple[np.ndarray, np.ndarray, int]:
        """The k best distinct places of what `held` last wrote, their probability, the direction."""
        return posterior.answer(self.cells, self.forward, self.backward, self.n_held, self.grid.lo, self.grid.hi, self.dwell,
                      k, window, distinct)


FLOOR = 1e-9  # a window below this share of the likeliest window's probability is dropped
