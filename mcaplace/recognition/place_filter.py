"""The place filter: a hidden Markov model over the reference's places, driven by how far the query moved
from one frame to the next, observing the fused evidence. numpy and numba only.

The route is laid out on a uniform grid of the reference's own progress (`motion`): a cell per reference
frame (by frames), per frame interval (by time) or per quarter of the median frame spacing (by distance;
frames closer than that share a cell). On that grid a query at a steady speed moves by the same number of
cells everywhere, so a step shifts each speed's places by a whole number of cells, rounded so that the
rounding errors never add up (a track at speed v is at round(v x progress), never half a cell off). A
fractional split instead would blur the place a little more at every frame.

State: a cell c and a relative speed v (cells per unit of the query's progress), plus one state "elsewhere"
(the query is at a place the reference never saw). From one query frame to the next:
- the speed stays, or moves to a neighbouring speed (`speed_change`), or, rarely, to any (`speed_jump`);
- the place moves by v times the query's progress: one cell per frame (`frames`), the time elapsed over
  the reference's frame interval (`time`), or the distance travelled over the cell (`distance`). By frames
  and time the images say where either traverse stood still (`visual_progress`): a query frame that did
  not change holds the place, or passes a frame where the reference stood still too; a moving query may
  skip the reference's still frames (`skip`: it stopped where the query did not, or its frames barely
  changed while it moved, and the evidence decides). Then the place spreads to its neighbours
  (`position_noise`: the two traverses' frames never line up exactly);
- the filter may lose the place (`relocalise`: anywhere, uniformly), leave the route (`leave`) or, from
  elsewhere, join it anywhere (`join`).
All of these are per frame moved: a query that did not move stays as it was, on the route or off it.
The observation of a cell is exp(`sharpness` x evidence) (of its frames' mean, for a cell of several), and
that of elsewhere exp(`sharpness` x `elsewhere`): evidence columns are standardised over the reference, so
`elsewhere` is the evidence, in standard deviations, below which a place is less likely than "not on this
route" on any route.

Two modes of one model: `online` (the forward pass: each answer uses that frame and the ones before it)
and batch (forward-backward smoothing: each answer uses the whole query). The batch pass keeps the forward
state at checkpoints only and recomputes it between them, so memory is about sqrt(n) states.

Each frame's answer: the reference frame with the largest posterior, its confidence the posterior
probability that the query is within `window` frames of it (so in [0, 1], and never more than the
probability of being on the route), and "elsewhere" (place -1) where that is likelier than the route.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mcaplace.recognisers import FilterConf
from mcaplace.recognition.motion import Motion, elsewhere_level
from mcaplace.recognition.smo import JIT

@njit(**JIT)
def _targets(shifts, still, ahead_still, moving_index, moving, skip, ti, tj, tw):
    """Where each (speed, cell) goes in one step: cell ti, or with weight tw cell tj. Moving, the place
    shifts by the speed's cells (ti) or, where the reference stood still within them, past those frames too
    (tj: the reference stopped where the query did not; or its frames barely changed while it moved, so
    `skip` leaves it to the evidence). Still, the place holds, or passes a frame where the reference also
    stood still (both stopped at one place)."""
    n_v, n_c = ti.shape
    last = n_c - 1
    n_moving = moving.shape[0]
    for v in range(n_v):
        s = shifts[v]
        for c in range(n_c):
            if still:
                ti[v, c] = c + 1 if c < last and ahead_still[c] else c
                tj[v, c] = ti[v, c]
                tw[v, c] = 0.0
                continue
            ti[v, c] = min(c + s, last)
            tj[v, c] = ti[v, c]
            tw[v, c] = 0.0
            if s >= 1 and n_moving > 0:
                past = moving[min(moving_index[c] + s, n_moving - 1)]
                if past > ti[v, c]:
                    tj[v, c] = past
                    tw[v, c] = skip


@njit(**JIT)
def _spread(m, noise, scale, out):
    """out = scale x m spread along each row by `noise` to each neighbour (reflecting at the ends;
    symmetric, so it is its own adjoint)."""
    n_v, n_c = m.shape
    centre = 1.0 - 2.0 * noise
    for v in range(n_v):
        row, dst = m[v], out[v]
        if n_c == 1:
            dst[0] = scale * row[0]
            continue
        dst[0] = scale * ((centre + noise) * row[0] + noise * row[1])
        for c in range(1, n_c - 1):
            dst[c] = scale * (centre * row[c] + noise * (row[c - 1] + row[c + 1]))
        dst[n_c - 1] = scale * ((centre + noise) * row[n_c - 1] + noise * row[n_c - 2])


@njit(**JIT)
def _mix_speeds(a, change, jump, prior_v, out):
    """out = the speeds' transition applied to a (n_v, n_cells): each speed keeps, moves to a neighbour
    (`change` each way) or jumps to any (`jump`, by the prior). Symmetric in the neighbours, so with
    prior-weighted jumps its adjoint is _mix_speeds_adjoint."""
    n_v, n_c = a.shape
    for v in range(n_v):
        up = change if v + 1 < n_v else 0.0
        down = change if v > 0 else 0.0
        stay = 1.0 - jump - up - down
        below, above = max(v - 1, 0), min(v + 1, n_v - 1)
        from_below = change if v > 0 else 0.0      # speed v - 1 moving up to v
        from_above = change if v + 1 < n_v else 0.0  # speed v + 1 moving down to v
        for c in range(n_c):
            out[v, c] = stay * a[v, c] + from_below * a[below, c] + from_above * a[above, c]
    per_place = a[0].copy()
    for v in range(1, n_v):
        per_place += a[v]
    for v in range(n_v):
        out[v] += (jump * prior_v[v]) * per_place


@njit(**JIT)
def _predict(a, ae, ti, tj, tw, noise, p, prior_v):
    """One step forward: the predicted state (n_v, n_cells) and elsewhere, from the posterior a, ae; each
    (speed, place) moved to its targets (_targets), then spread by `noise` to each neighbour.
    p = (speed_change, speed_jump, position_noise, relocalise, leave, join)."""
    n_v, n_c = a.shape
    change, jump, reloc, leave, join = p[0], p[1], p[3], p[4], p[5]
    total = a.sum()
    mixed = np.empty_like(a)
    _mix_speeds(a, change, jump, prior_v, mixed)
    moved = np.zeros_like(a)
    for v in range(n_v):
        for c in range(n_c):
            m = mixed[v, c]
            w = tw[v, c]
            if w > 0.0:
                moved[v, ti[v, c]] += (1.0 - w) * m
                moved[v, tj[v, c]] += w * m
            else:
                moved[v, ti[v, c]] += m
    out = mixed  # reused
    _spread(moved, noise, 1.0 - leave - reloc, out)
    anywhere = (reloc * total + join * ae) / n_c
    for v in range(n_v):
        out[v] += anywhere * prior_v[v]
    return out, leave * total + (1.0 - join) * ae


@njit(**JIT)
def _retrodict(b, be, ti, tj, tw, noise, p, prior_v):
    """One step backward (the adjoint of _predict): from b = observation x backward message at t, the
    backward message at t - 1."""
    n_v, n_c = b.shape
    change, jump, reloc, leave, join = p[0], p[1], p[3], p[4], p[5]
    anywhere = 0.0
    for v in range(n_v):
        anywhere += prior_v[v] * b[v].sum()
    anywhere /= n_c
    spread = np.empty_like(b)
    _spread(b, noise, 1.0 - leave - reloc, spread)
    g = np.empty_like(b)
    for v in range(n_v):
        for c in range(n_c):
            w = tw[v, c]
            if w > 0.0:
                g[v, c] = (1.0 - w) * spread[v, ti[v, c]] + w * spread[v, tj[v, c]]
            else:
                g[v, c] = spread[v, ti[v, c]]
    # The speeds' adjoint: neighbours alike, and a jump from v lands on u by the prior.
    out = spread  # reused
    for v in range(n_v):
        up = change if v + 1 < n_v else 0.0
        down = change if v > 0 else 0.0
        stay = 1.0 - jump - up - down
        below, above = max(v - 1, 0), min(v + 1, n_v - 1)
        for c in range(n_c):
            out[v, c] = stay * g[v, c] + down * g[below, c] + up * g[above, c]
    mean_g = prior_v[0] * g[0]
    for v in range(1, n_v):
        mean_g += prior_v[v] * g[v]
    base = reloc * anywhere + leave * be
    for v in range(n_v):
        out[v] += jump * mean_g + base
    return out, (1.0 - join) * be + join * anywhere


@njit(**JIT)
def _cell_evidence(column, lo, hi, sharpness):
    """Each cell's evidence. A cell of several frames (the reference stood still, or moved less than the
    grid's spacing) is one of them, each alike: its observation is the mean of theirs (their best alone
    would favour long cells, by chance)."""
    n_c = lo.shape[0]
    ev = np.empty(n_c)
    for c in range(n_c):
        if hi[c] - lo[c] == 1:
            ev[c] = column[lo[c]]
            continue
        top = column[lo[c]]
        for r in range(lo[c] + 1, hi[c]):
            top = max(top, column[r])
        total = 0.0
        for r in range(lo[c], hi[c]):
            total += math.exp(sharpness * (column[r] - top))
        ev[c] = top + math.log(total / (hi[c] - lo[c])) / sharpness
    return ev


@njit(**JIT)
def _frame_marginal(cell_mass, lo, hi, dwell):
    """The posterior over reference frames from that over cells. A cell of several frames is a place where
    the reference stood still (or crept): a query that stopped there too has been there `dwell` frames, and
    passes through the reference's frames one a frame (any of them is the same place)."""
    out = np.zeros(hi[-1])
    for c in range(lo.shape[0]):
        out[min(lo[c] + dwell, hi[c] - 1)] += cell_mass[c]
    return out


@njit(**JIT)
def _likelihood(column, sharpness, elsewhere):
    """The observation of every place and of elsewhere, up to one factor (the largest is 1)."""
    n_ref = column.shape[0]
    top = elsewhere
    for r in range(n_ref):
        top = max(top, column[r])
    like = np.empty(n_ref)
    for r in range(n_ref):
        like[r] = math.exp(sharpness * (column[r] - top))
    return like, math.exp(sharpness * (elsewhere - top))


@njit(**JIT)
def _observe(a, ae, column, sharpness, elsewhere):
    """The posterior, normalised, from the prediction a (in place), ae and one evidence column."""
    n_v, n_ref = a.shape
    like, like_e = _likelihood(column, sharpness, elsewhere)
    total = ae * like_e
    for v in range(n_v):
        for r in range(n_ref):
            a[v, r] *= like[r]
            total += a[v, r]
    total = max(total, 1e-300)
    for v in range(n_v):
        for r in range(n_ref):
            a[v, r] /= total
    return ae * like_e / total


@dataclass
class FilterResult:
    posterior: np.ndarray      # (n, k) the k best distinct places' posterior mass within the window
    places: np.ndarray         # (n, k) int64 those places, best first (-1 padded)
    elsewhere: np.ndarray      # (n,) probability that the query frame is not on the route
    place: np.ndarray          # (n,) int64 the answer, -1 where "elsewhere" is likelier than the best place
    confidence: np.ndarray     # (n,) posterior probability of the answer within `window` frames


@njit(**JIT)
def _summarise(marginal, k, window, distinct):
    """The k best distinct places of a posterior marginal over frames (n_ref,), each the likeliest frame
    left once the better ones and their `distinct` neighbours are taken, with its mass within +-window
    frames."""
    n_ref = marginal.shape[0]
    c = np.zeros(n_ref + 1)
    for r in range(n_ref):
        c[r + 1] = c[r] + marginal[r]
    work = marginal.copy()
    places = np.full(k, -1, np.int64)
    values = np.zeros(k)
    for rank in range(k):
        b, top = -1, -1.0
        for r in range(n_ref):
            if work[r] > top:
                b, top = r, work[r]
        if b < 0:
            break
        places[rank] = b
        values[rank] = c[min(n_ref, b + window + 1)] - c[max(0, b - window)]
        for r in range(max(0, b - distinct), min(n_ref, b + distinct + 1)):
            work[r] = -np.inf
    return places, values


class PlaceFilter:
    """The filter over one query: `run(evidence, n)` with `evidence(lo, hi)` the (n_ref, hi - lo) fused
    evidence columns (mcaplace.recognition.recogniser.FusedEvidence)."""

    def __init__(self, n_reference: int, move: Motion, settings: FilterConf, k: int = 10, distinct: int = 10):
        if len(move.cells) != n_reference:
            raise ValueError(f"the motion's grid has {len(move.cells)} frames, the reference {n_reference}")
        self.n_ref, self.motion, self.s = n_reference, move, settings
        self.k, self.distinct = k, distinct
        self.p = np.array(settings.rates(), np.float64)
        self.elsewhere = elsewhere_level(settings.elsewhere, n_reference)
        self.prior_v = np.full(len(move.speeds), 1.0 / len(move.speeds))
        self.n_cells = move.n_cells
        cells = np.asarray(move.cells, np.int64)
        want = np.arange(self.n_cells)
        lo = np.searchsorted(cells, want, "left")
        hi = np.searchsorted(cells, want, "right")
        # A cell no frame fell in (the reference jumped a distance or a time) sees its nearest frame.
        empty = lo == hi
        after = np.minimum(lo, n_reference - 1)
        before = np.maximum(lo - 1, 0)
        nearest = np.where(np.abs(cells[before] - want) <= np.abs(cells[after] - want), before, after)
        self._lo = np.where(empty, nearest, lo).astype(np.int64)
        self._hi = np.where(empty, nearest + 1, hi).astype(np.int64)
        # Where the reference stood still: the cells ahead of each cell, and the moving cells in order.
        rs = np.asarray(move.reference_still, bool)
        self._ahead_still = np.r_[rs[1:], False]
        self._moving = np.flatnonzero(~rs).astype(np.int64)
        self._moving_index = (np.cumsum(~rs) - 1).astype(np.int64)
        shape = (len(move.speeds), self.n_cells)
        self._ti, self._tj, self._tw = np.empty(shape, np.int64), np.empty(shape, np.int64), np.empty(shape)
        self._last = None
        self.novelty = None

    def _step(self, t: int):
        """The step from query frame t - 1 to t: its targets (_targets), position noise and transition
        probabilities (none where the query did not move). Each speed's shift is rounded so that a steady
        speed never drifts."""
        v, prog = self.motion.speeds, self.motion.progress
        shifts = (np.rint(v * prog[t]) - np.rint(v * prog[t - 1])).astype(np.int64)
        still = bool(self.motion.still[t])
        key = (shifts.tobytes(), still)
        if key != self._last:  # most steps are alike: computed once
            _targets(shifts, still, self._ahead_still, self._moving_index, self._moving, self.s.skip,
                     self._ti, self._tj, self._tw)
            self._last = key
        # A query that did not move stays as it was: its speed, on the route or off it.
        moved = min(1.0, float(prog[t] - prog[t - 1]))
        return self._ti, self._tj, self._tw, self.s.position_noise * moved, self.p * moved

    def start(self) -> tuple[np.ndarray, float]:
        a = np.outer(self.prior_v, np.full(self.n_cells, self.s.on_route / self.n_cells))
        return a, 1.0 - self.s.on_route

    def _sharpness(self, t: int) -> float:
        return self.s.sharpness * (1.0 if self.novelty is None else float(self.novelty[t]))

    def observe(self, column: np.ndarray) -> np.ndarray:
        """A query frame's evidence on the grid (column: its evidence for every reference frame)."""
        return _cell_evidence(column, self._lo, self._hi, max(self.s.sharpness, 1e-6))

    def forward(self, a, ae, t: int, cell_evidence: np.ndarray):
        """The filtered state after query frame t (a, ae: the state after frame t - 1, or start())."""
        if t > 0:
            a, ae = _predict(a, ae, *self._step(t), self.prior_v)
        else:
            a = a.copy()
        ae = _observe(a, ae, cell_evidence, self._sharpness(t), self.elsewhere)
        return a, ae

    def step(self, state, t: int, column: np.ndarray):
        """Online, query frame t: the state after it (from `state`, the one after frame t - 1 or start())
        and its answer (answer()), from its evidence column."""
        a, ae = self.forward(*state, t, self.observe(column))
        return (a, ae), self.answer(a, ae, t)

    def answer(self, a, ae, t: int) -> tuple[np.ndarray, np.ndarray, float]:
        """The k best distinct places after query frame t (reference frames, -1 padded), their posterior
        mass within the window, and the probability of elsewhere."""
        frames = _frame_marginal(a.sum(axis=0), self._lo, self._hi, int(self.motion.dwell[t]))
        places, values = _summarise(frames, self.k, self.s.window, self.distinct)
        return places, values, float(ae)

    def run(self, evidence, n: int, online: bool, block: int = 256, novelty: np.ndarray | None = None) -> FilterResult:
        self.novelty = novelty
        posterior = np.zeros((n, self.k))
        places = np.full((n, self.k), -1, np.int64)
        elsewhere = np.zeros(n)
        if online:
            state = self.start()
            for lo in range(0, n, block):
                cols = np.asarray(evidence(lo, min(n, lo + block)), np.float64)
                for j in range(cols.shape[1]):
                    state, (places[lo + j], posterior[lo + j], elsewhere[lo + j]) = self.step(state, lo + j, cols[:, j])
        else:
            self._smooth(evidence, n, block, posterior, places, elsewhere)
        # "Not on this route" where that is likelier than being anywhere on it.
        place = np.where(elsewhere < 0.5, places[:, 0], -1)
        confidence = np.where(place >= 0, posterior[:, 0], 0.0)
        return FilterResult(posterior, places, elsewhere, place, confidence)

    def _smooth(self, evidence, n, block, posterior, places, elsewhere):
        """Forward-backward, the forward states kept at block starts only (recomputed block by block)."""
        cache: dict[int, np.ndarray] = {}
        starts = list(range(0, n, block))

        def columns(lo):
            if lo not in cache:
                cache[lo] = np.asarray(evidence(lo, min(n, lo + block)), np.float32)
            return cache[lo]

        checkpoints = {}
        a, ae = self.start()
        for lo in starts:
            checkpoints[lo] = (a, ae)
            cols = columns(lo)
            for j in range(cols.shape[1]):
                a, ae = self.forward(a, ae, lo + j, self.observe(cols[:, j].astype(np.float64)))
            if len(cache) * cols.nbytes > EVIDENCE_BYTES:
                cache.pop(lo)  # recomputed on the way back
        b, be = np.ones((len(self.motion.speeds), self.n_cells)), 1.0
        for lo in reversed(starts):
            cols = columns(lo)
            a, ae = checkpoints.pop(lo)
            states = []
            for j in range(cols.shape[1]):
                ev = self.observe(cols[:, j].astype(np.float64))
                a, ae = self.forward(a, ae, lo + j, ev)
                states.append((a, ae, ev))
            for j in range(cols.shape[1] - 1, -1, -1):
                t = lo + j
                fa, fae, ev = states[j]
                g = fa * b
                ge = fae * be
                total = g.sum() + ge
                g /= total
                places[t], posterior[t], elsewhere[t] = self.answer(g, ge / total, t)
                if t > 0:
                    like, like_e = _likelihood(ev, self._sharpness(t), self.elsewhere)
                    b, be = _retrodict(b * like[None, :], be * like_e, *self._step(t), self.prior_v)
                    scale = max(b.max(), be, 1e-300)
                    b /= scale
                    be /= scale
            cache.pop(lo, None)


EVIDENCE_BYTES = 1 << 30  # evidence kept between the passes; beyond this it is computed again
