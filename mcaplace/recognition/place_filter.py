"""The place filter: a hidden Markov model over the reference's frames, driven by how far the query moved
from one frame to the next, observing the fused evidence. numpy and numba only.

State: a reference frame r and a relative speed v (reference frames, seconds or metres travelled per query
frame, second or metre), plus one state "elsewhere" (the query is at a place the reference never saw).
From one query frame to the next:
- the speed stays, or moves to a neighbouring speed (`speed_change`), or, rarely, to any (`speed_jump`);
- the place moves by v times the query's own progress: one frame (`frames`), the time elapsed over the
  reference's frame interval (`time`), or the distance travelled mapped onto the reference's distances
  (`distance`, where stops and speed changes cost nothing), then spreads to its neighbours
  (`position_noise`: the two traverses' frames never line up exactly);
- the filter may lose the place (`relocalise`: anywhere, uniformly), leave the route (`leave`) or, from
  elsewhere, join it anywhere (`join`).
The observation of place r is exp(`sharpness` x evidence[r]) and that of elsewhere exp(`sharpness` x
`elsewhere`): evidence columns are standardised over the reference, so `elsewhere` is the evidence, in
standard deviations, below which a place is less likely than "not on this route" on any route.

Two modes of one model: `online` (the forward pass: each answer uses that frame and the ones before it)
and batch (forward-backward smoothing: each answer uses the whole query). The batch pass keeps the forward
state at checkpoints only and recomputes it between them, so memory is about sqrt(n) states.

Each frame's answer: the reference frame with the largest posterior, its confidence the posterior
probability that the query is within `window` frames of it (so in [0, 1], and never more than the
probability of being on the route), and "elsewhere" (place -1) where that state is the likeliest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from mcaplace.recognition.smo import JIT

MOTIONS = ("frames", "time", "distance")
# Relative speeds the state may take, per motion: with distances both traverses measure the same metres
# (up to an odometer's scale error); by frames or time the query may go at half to twice the reference's pace.
SPEEDS = {"distance": (0.8, 0.9, 1.0, 1.1, 1.25), "time": (0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
          "frames": (0.5, 0.75, 1.0, 1.25, 1.5, 2.0)}
LEVEL_FRAMES = 3576  # the reference length the elsewhere level was measured at (Nordland)
STILL = 0.25  # a frame that changes less than this share of a moving frame's change (75th percentile) is still


def visual_progress(features: np.ndarray, scale: float | None = None) -> tuple[np.ndarray, float]:
    """How much each frame moved on from the one before, from the frames themselves: in [0, 1], 0 where the
    image did not change (a stop, a repeated frame), 1 where it changed as a moving frame does; and the scale
    used (the 75th percentile of the changes, robust to stops covering up to three quarters of a traverse)."""
    F = np.asarray(features, np.float64)
    change = np.linalg.norm(np.diff(F, axis=0), axis=1) if len(F) > 1 else np.zeros(0)
    if scale is None:
        scale = float(np.percentile(change, 75)) if len(change) else 1.0
    moved = np.clip(change / max(STILL * scale, 1e-12), 0.0, 1.0)
    return np.concatenate([[1.0], moved]), scale


@dataclass(frozen=True)
class Motion:
    """How the place moves from one query frame to the next: `kind` and, per query step, its progress
    (`steps`, (n,) with steps[0] unused): frames 1, time in reference frame intervals, distance in metres."""

    kind: str
    steps: np.ndarray
    speeds: np.ndarray
    reference_distances: np.ndarray | None = None
    speed_prior: np.ndarray | None = None

    def _replace_kind(self, kind: str) -> "Motion":
        return Motion(kind, self.steps, self.speeds, self.reference_distances, self.speed_prior)


def motion(kind: str, speeds, query_times: np.ndarray, reference_times: np.ndarray,
           query_distances: np.ndarray | None = None, reference_distances: np.ndarray | None = None,
           query_progress: np.ndarray | None = None, reference_progress: np.ndarray | None = None) -> Motion:
    """The motion of a query of `kind` (frames, time or distance). By frames, the place moves by the frames
    that moved (visual_progress of both traverses: a stop of the query holds the place, and frames where
    the reference stood still are passed through), or by one frame a step without them."""
    n = len(query_times)
    speeds = np.asarray(speeds, np.float64)
    if kind == "frames" and query_progress is not None and reference_progress is not None:
        return motion("distance", speeds, query_times, reference_times, np.cumsum(query_progress),
                      np.cumsum(reference_progress))._replace_kind("frames")
    if kind == "frames":
        steps = np.ones(n)
    elif kind == "time":
        interval = float(np.median(np.diff(reference_times))) if len(reference_times) > 1 else 1e9
        steps = np.concatenate([[0.0], np.diff(np.asarray(query_times, np.float64)) / max(interval, 1.0)])
    elif kind == "distance":
        if query_distances is None or reference_distances is None:
            raise ValueError("distance motion needs the distances of both traverses")
        d = np.asarray(query_distances, np.float64)
        # Distance travelled, not position: a step never goes backwards, whatever the sensor's noise.
        steps = np.concatenate([[0.0], np.maximum(np.diff(d), 0.0)])
        return Motion(kind, steps, speeds, np.maximum.accumulate(np.asarray(reference_distances, np.float64)))
    else:
        raise ValueError(f"unknown motion {kind!r}; one of {', '.join(MOTIONS)}")
    return Motion(kind, steps, speeds)


@njit(**JIT)
def _targets(ti, tw, speeds, step, ref_d):
    """Where each (speed, place) goes in one step: index ti and the weight tw of ti + 1 (a linear split).
    Without reference distances the place moves by speed x step frames. With them it moves by speed x step
    metres along the reference; where the reference stood still (frames at one distance: a station, a
    tunnel without GPS) it moves through those frames at speed frames per query frame, never past them."""
    n_v, n_ref = ti.shape
    for v in range(n_v):
        j = 0
        for r in range(n_ref):
            if ref_d.shape[0] == 0:
                target = r + speeds[v] * step
            else:
                goal = ref_d[r] + speeds[v] * step
                if j < r:
                    j = r
                while j < n_ref - 1 and ref_d[j + 1] <= goal:
                    j += 1
                if ref_d[j] == goal:  # on a stretch where the reference stood still: frames [first, j]
                    first = j
                    while first > r and ref_d[first - 1] == goal:
                        first -= 1
                    target = min(float(j), max(float(first), r + speeds[v]))
                elif j < n_ref - 1:
                    target = j + (goal - ref_d[j]) / (ref_d[j + 1] - ref_d[j])
                else:
                    target = float(n_ref - 1)
            base = int(math.floor(target))
            if base >= n_ref - 1:
                ti[v, r], tw[v, r] = n_ref - 1, 0.0
            else:
                ti[v, r], tw[v, r] = base, target - base


@njit(**JIT)
def _predict(a, ae, ti, tw, prior_v, p):
    """One step forward: the predicted state (n_v, n_ref) and elsewhere, from the posterior a, ae.
    p = (speed_change, speed_jump, position_noise, relocalise, leave, join)."""
    n_v, n_ref = a.shape
    change, jump, noise, reloc, leave, join = p[0], p[1], p[2], p[3], p[4], p[5]
    total = 0.0
    for v in range(n_v):
        for r in range(n_ref):
            total += a[v, r]
    # the speed
    mixed = np.empty_like(a)
    for v in range(n_v):
        up = change if v + 1 < n_v else 0.0
        down = change if v > 0 else 0.0
        for r in range(n_ref):
            stay = 1.0 - jump - up - down
            mixed[v, r] = stay * a[v, r]
    for v in range(n_v):
        for r in range(n_ref):
            if v + 1 < n_v:
                mixed[v + 1, r] += change * a[v, r]
            if v > 0:
                mixed[v - 1, r] += change * a[v, r]
    per_place = np.zeros(n_ref)
    for v in range(n_v):
        for r in range(n_ref):
            per_place[r] += a[v, r]
    for v in range(n_v):
        for r in range(n_ref):
            mixed[v, r] += jump * prior_v[v] * per_place[r]
    # the place: pushed by the speed, then spread to the neighbours
    moved = np.zeros_like(a)
    for v in range(n_v):
        for r in range(n_ref):
            m = mixed[v, r]
            i = ti[v, r]
            w = tw[v, r]
            moved[v, i] += (1.0 - w) * m
            if w > 0.0:
                moved[v, i + 1] += w * m
    out = np.empty_like(a)
    keep = 1.0 - leave - reloc
    anywhere = (reloc * total + join * ae) / n_ref
    for v in range(n_v):
        for r in range(n_ref):
            left = moved[v, r - 1] if r > 0 else moved[v, r]
            right = moved[v, r + 1] if r + 1 < n_ref else moved[v, r]
            spread = (1.0 - 2.0 * noise) * moved[v, r] + noise * (left + right)
            out[v, r] = keep * spread + anywhere * prior_v[v]
    return out, leave * total + (1.0 - join) * ae


@njit(**JIT)
def _retrodict(b, be, ti, tw, prior_v, p):
    """One step backward (the adjoint of _predict): from b = observation x backward message at t, the
    backward message at t - 1."""
    n_v, n_ref = b.shape
    change, jump, noise, reloc, leave, join = p[0], p[1], p[2], p[3], p[4], p[5]
    keep = 1.0 - leave - reloc
    spread = np.empty_like(b)
    for v in range(n_v):
        for r in range(n_ref):
            left = b[v, r - 1] if r > 0 else b[v, r]
            right = b[v, r + 1] if r + 1 < n_ref else b[v, r]
            spread[v, r] = (1.0 - 2.0 * noise) * b[v, r] + noise * (left + right)
    pulled = np.empty_like(b)
    for v in range(n_v):
        for r in range(n_ref):
            i = ti[v, r]
            w = tw[v, r]
            val = (1.0 - w) * spread[v, i]
            if w > 0.0:
                val += w * spread[v, i + 1]
            pulled[v, r] = val
    anywhere = 0.0
    for v in range(n_v):
        for r in range(n_ref):
            anywhere += prior_v[v] * b[v, r]
    anywhere /= n_ref
    out = np.empty_like(b)
    for r in range(n_ref):
        mean_v = 0.0
        for v in range(n_v):
            mean_v += prior_v[v] * pulled[v, r]
        for v in range(n_v):
            up = change if v + 1 < n_v else 0.0
            down = change if v > 0 else 0.0
            val = (1.0 - jump - up - down) * pulled[v, r] + jump * mean_v
            if v + 1 < n_v:
                val += change * pulled[v + 1, r]
            if v > 0:
                val += change * pulled[v - 1, r]
            out[v, r] = keep * val + reloc * anywhere + leave * be
    return out, (1.0 - join) * be + join * anywhere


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


@dataclass(frozen=True)
class FilterSettings:
    """The filter's constants (the default recogniser's `filter` entry in mcaplace.confs, where each is
    explained): probabilities per query frame, evidence levels in standard deviations."""

    sharpness: float
    elsewhere: float
    speed_change: float
    speed_jump: float
    position_noise: float
    relocalise: float
    leave: float
    join: float
    window: int
    on_route: float

    @classmethod
    def from_params(cls, params: dict) -> "FilterSettings":
        return cls(**{k: params[k] for k in cls.__dataclass_fields__})

    def vector(self) -> np.ndarray:
        return np.array([self.speed_change, self.speed_jump, self.position_noise, self.relocalise, self.leave,
                         self.join], np.float64)


@dataclass
class FilterResult:
    posterior: np.ndarray      # (n, k) the k best distinct places' posterior mass within the window
    places: np.ndarray         # (n, k) int64 those places, best first (-1 padded)
    elsewhere: np.ndarray      # (n,) probability that the query frame is not on the route
    place: np.ndarray          # (n,) int64 the answer, -1 where "elsewhere" is likelier than the best place
    confidence: np.ndarray     # (n,) posterior probability of the answer within `window` frames


@njit(**JIT)
def _summarise(marginal, k, window, distinct):
    """The k best distinct places of a posterior marginal (n_ref,), each the likeliest frame left once the
    better ones and their `distinct` neighbours are taken, with its mass within +-window frames."""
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


def _speed_prior(speeds: np.ndarray) -> np.ndarray:
    return np.full(len(speeds), 1.0 / len(speeds))


class PlaceFilter:
    """The filter over one query: `run(evidence, n)` with `evidence(lo, hi)` the (n_ref, hi - lo) fused
    evidence columns (mcaplace.recognition.recogniser.FusedEvidence)."""

    def __init__(self, n_reference: int, move: Motion, settings: FilterSettings, k: int = 10, distinct: int = 10):
        self.n_ref, self.motion, self.s = n_reference, move, settings
        self.k, self.distinct = k, distinct
        self.p = settings.vector()
        # The level of "elsewhere" is set for a reference of LEVEL_FRAMES frames; a column's best chance
        # evidence grows as sqrt(2 ln n) with the reference's frames n, and the level with it.
        self.elsewhere = settings.elsewhere * math.sqrt(math.log(max(n_reference, 2)) / math.log(LEVEL_FRAMES))
        self.prior_v = _speed_prior(move.speeds) if move.speed_prior is None else np.asarray(move.speed_prior, float) / np.sum(move.speed_prior)
        self.ref_d = (np.asarray(move.reference_distances, np.float64) if move.reference_distances is not None
                      else np.empty(0))
        n_v = len(move.speeds)
        self._ti = np.empty((n_v, n_reference), np.int64)
        self._tw = np.empty((n_v, n_reference), np.float64)
        self._last_step = None

    def _step(self, t: int):
        step = float(self.motion.steps[t])
        if step != self._last_step:  # frames: every step alike, computed once
            _targets(self._ti, self._tw, self.motion.speeds, step, self.ref_d)
            self._last_step = step
        return self._ti, self._tw

    def start(self) -> tuple[np.ndarray, float]:
        n_v = len(self.motion.speeds)
        a = np.outer(self.prior_v, np.full(self.n_ref, self.s.on_route / self.n_ref))
        return a.reshape(n_v, self.n_ref), 1.0 - self.s.on_route

    def _sharpness(self, t: int) -> float:
        return self.s.sharpness * (1.0 if self.novelty is None else float(self.novelty[t]))

    def forward(self, a, ae, t: int, column: np.ndarray):
        """The filtered state after query frame t (a, ae: the state after frame t - 1, or start())."""
        if t > 0:
            ti, tw = self._step(t)
            a, ae = _predict(a, ae, ti, tw, self.prior_v, self.p)
        else:
            a = a.copy()
        ae = _observe(a, ae, np.asarray(column, np.float64), self._sharpness(t), self.elsewhere)
        return a, ae

    def answer(self, a, ae) -> tuple[np.ndarray, np.ndarray, float]:
        marginal = a.sum(axis=0)
        places, values = _summarise(marginal, self.k, self.s.window, self.distinct)
        return places, values, float(ae)

    def run(self, evidence, n: int, online: bool, block: int = 256, novelty: np.ndarray | None = None) -> FilterResult:
        self.novelty = novelty
        posterior = np.zeros((n, self.k))
        places = np.full((n, self.k), -1, np.int64)
        elsewhere = np.zeros(n)
        if online:
            a, ae = self.start()
            for lo in range(0, n, block):
                cols = np.asarray(evidence(lo, min(n, lo + block)), np.float64)
                for j in range(cols.shape[1]):
                    a, ae = self.forward(a, ae, lo + j, cols[:, j])
                    places[lo + j], posterior[lo + j], elsewhere[lo + j] = self.answer(a, ae)
        else:
            self._smooth(evidence, n, block, posterior, places, elsewhere)
        place = np.where(posterior[:, 0] >= elsewhere, places[:, 0], -1)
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
                a, ae = self.forward(a, ae, lo + j, cols[:, j])
            if len(cache) * cols.nbytes > EVIDENCE_BYTES:
                cache.pop(lo)  # recomputed on the way back
        n_v = len(self.motion.speeds)
        b, be = np.ones((n_v, self.n_ref)), 1.0
        for lo in reversed(starts):
            cols = columns(lo)
            a, ae = checkpoints.pop(lo)
            states = []
            for j in range(cols.shape[1]):
                a, ae = self.forward(a, ae, lo + j, cols[:, j])
                states.append((a, ae))
            for j in range(cols.shape[1] - 1, -1, -1):
                t = lo + j
                fa, fae = states[j]
                g = fa * b
                ge = fae * be
                total = g.sum() + ge
                g /= total
                places[t], posterior[t], elsewhere[t] = self.answer(g, ge / total)
                if t > 0:
                    like, like_e = _likelihood(cols[:, j].astype(np.float64), self._sharpness(t), self.elsewhere)
                    ti, tw = self._step(t)
                    b, be = _retrodict(b * like[None, :], be * like_e, ti, tw, self.prior_v, self.p)
                    scale = max(b.max(), be, 1e-300)
                    b /= scale
                    be /= scale
            cache.pop(lo, None)


EVIDENCE_BYTES = 1 << 30  # evidence kept between the passes; beyond this it is computed again
