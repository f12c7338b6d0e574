"""The default recogniser's engine: candidate places, a bounded set of hypotheses in either direction, and
evidence with the model's statistics. numpy, numba and faiss only.

Per query frame (`Pass.step`):
1. its scaled features are matched to the reference's moments (`Adaptation`: per feature, the query's mean
   and spread so far, with the reference's as a prior worth `adapt_frames` frames; a whole query's in
   batch): a winter query then looks as far from summer as the places differ, not the seasons;
2. the candidate places: the nearest reference frames in the index (mcaplace.recognition.candidates);
3. one step of the hypothesis filter (mcaplace.recognition.hypotheses), moved by the distance, time or frames
   since the frame before (mcaplace.recognition.motion.OnlineMotion; after a gap in the recording,
   motion.Gaps, the place is all but lost first), new windows at the candidates, observing the evidence
   (mcaplace.recognition.evidence) of the cells it holds.

`Tracker.online(...)` gives each frame's answer from that frame and the ones before it (`match --online`,
`live`, `locate`); `Tracker.smoothed(...)` the answer of every frame of a whole query: the same pass forward,
a second pass over the reversed query, and the two combined (posterior.combine). The cost of a frame is its
look-up, the windows and the evidence of their cells: neither grows with the route's length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mcaplace.recognition import evidence, hypotheses, motion, posterior
from mcaplace.recognition.candidates import CandidateIndex
from mcaplace.recognition.evidence import Moments, SparseEvidence, query_statistics
from mcaplace.recognition.hypotheses import Grid, HypothesisFilter
from mcaplace.recognition.recogniser import Recognition

KEEP = 64  # cells of the reversed pass's prediction a batch keeps per frame for the combination
QUERY_SAMPLE = 64  # query frames a batch takes each SVM's statistics over
STATS_BUDGET = 250_000  # multiply-adds a frame may spend, on average, on the query's statistics online
PAST = 8  # frames before a candidate that say how likely each speed's way to it was


class Adaptation:
    """The query's features matched, feature by feature, to the reference's mean and spread. Only frames that
    changed from the one before count in the query's moments (on the reference's `scale` of change, as
    motion.Moved): a query that starts standing still (a robot's log, a train at a station) would otherwise
    take its one view for its spread, and match nothing until it had driven as long again."""

    def __init__(self, mean: np.ndarray, spread: np.ndarray, prior_frames: float, scale: float):
        self.mean, self.spread = np.asarray(mean, np.float64), np.asarray(spread, np.float64)
        self.prior, self.scale = float(prior_frames), float(scale)
        self.query = Moments(self.mean, self.spread, self.prior)
        self.moved = motion.Moved(self.scale, motion.SLOW)

    def step(self, q: np.ndarray) -> np.ndarray:
        """One more frame (online): adapted by the moments of the frames so far, this one included where
        it changed."""
        q = np.asarray(q, np.float64)
        before = self._apply(q[None, :], self.query)[0]
        if not self.moved(before):
            return before
        self.query.add(q)
        return self._apply(q[None, :], self.query)[0]

    def whole(self, Q: np.ndarray) -> np.ndarray:
        """Every frame of a whole query, by the moments of its frames that changed (batch)."""
        Q = np.asarray(Q, np.float64)
        query = Moments(self.mean, self.spread, self.prior)
        query.add_rows(Q)
        Qa = self._apply(Q, query)
        moved = motion.visual_progress(Qa, self.scale, motion.SLOW)[0] > 0
        if moved.all():
            return Qa
        query = Moments(self.mean, self.spread, self.prior)
        query.add_rows(Q[moved])
        return self._apply(Q, query)

    def _apply(self, Q: np.ndarray, query: Moments) -> np.ndarray:
        sd = np.sqrt(np.maximum(query.variance, 1e-12))
        return (Q - query.mean[None, :]) / sd[None, :] * self.spread[None, :] + self.mean[None, :]


@dataclass
class Answer:
    """One frame's answer: its k best distinct places (-1 padded) and their probability within the
    confidence window, "elsewhere" (not on this route), the direction of travel along the reference at the
    best place (+1 forward, -1 backward, 0 none), the windows held, each scale's best segments among those
    evaluated, and the probability of the route's places no hypothesis follows (the dense filter follows
    every place: 0)."""

    places: np.ndarray
    values: np.ndarray
    elsewhere: float
    direction: int
    held: int
    tops: list[tuple[np.ndarray, np.ndarray]]
    unfollowed: float = 0.0

    @property
    def on_route(self) -> bool:
        """Whether the frame gets its best place: "not on this route" only where elsewhere is the likeliest
        of the three, the places held, the route's places no hypothesis follows, and elsewhere. A query
        that has just started (or lost its place) is on the route at places not yet followed: it gets its
        best held place at the low confidence it has, not "not on this route". (With nothing unfollowed:
        where elsewhere is below 0.5.)"""
        held = 1.0 - self.elsewhere - self.unfollowed
        return self.places[0] >= 0 and self.elsewhere < max(held, self.unfollowed)


class Parts:
    """What every pass over queries of one model shares: the grid of a motion, the index, the constants."""

    def __init__(self, model, kind: str):
        conf = model.recogniser
        self.model, self.kind, self.filter, self.track = model, kind, conf.filter, conf.track
        X = model.reference_features
        self.n_ref = len(X)
        self.ref_progress, self.scale = motion.visual_progress(X)
        cells, still, unit = motion.reference_grid(kind, model.reference_times, model.reference_distances,
                                                   self.ref_progress)
        self.grid = Grid.of(cells, motion.bridged(still))  # (0.5's dense filter keeps the blips)
        # A window spans `track.cells` frames' worth of cells (by distance, a cell is a fraction of a frame).
        self.window_cells = int(round(self.track.cells * self.grid.n_cells / max(self.n_ref, 1)))
        self.speeds = self.track.distance_speeds if kind == "distance" else self.track.frame_speeds
        self.adapt_mean = X.astype(np.float64).mean(axis=0)
        self.adapt_spread = np.maximum(X.astype(np.float64).std(axis=0), 1e-9)
        self.index: CandidateIndex = model.candidate_index
        self.level = motion.elsewhere_level(conf.filter.elsewhere, self.n_ref)  # as the dense filter's
        self.seed = int(model.training.seed)
        self.k = conf.sequence.candidates
        self.distinct = conf.sequence.margin_window

    def evidence(self) -> SparseEvidence:
        m = self.model
        return SparseEvidence(m.arrays, m.reference_features, m.statistics, self.track.contrast_window,
                              self.track.svm_weight, self.seed, m.recogniser.svm.share)

    def query_statistics(self, Qa: np.ndarray) -> Moments:
        """Each SVM's statistics over a sample of a whole query's frames (batch)."""
        stats = query_statistics(self.model.statistics, self.track.adapt_frames)
        ev = self.evidence()
        for j in np.unique(np.linspace(0, len(Qa) - 1, min(len(Qa), QUERY_SAMPLE)).astype(np.int64)):
            ev.frame(Qa[j])
            stats.add(ev.decisions())
        return stats

    def adaptation(self) -> Adaptation:
        return Adaptation(self.adapt_mean, self.adapt_spread, self.track.adapt_frames, self.scale)


class Pass:
    """One pass over a query, frame by frame (`step`), forward in the query's own order. With `statistics`
    (batch: the whole query's), the SVMs are standardised by them; without, by the query's frames so far
    (online): each frame adds the decisions of a slice of the SVMs, in turn, as many as STATS_BUDGET
    affords, so that a long route's statistics cost a frame what a short route's do."""

    def __init__(self, parts: Parts, statistics: Moments | None = None):
        self.parts = p = parts
        t = p.track
        self.filter = HypothesisFilter(p.grid, p.speeds, p.filter, p.window_cells, t.windows, t.spawn, t.keep_over)
        self.motion = motion.OnlineMotion(p.kind, p.speeds, p.model.reference_times, p.model.reference_distances,
                                          p.ref_progress)
        self.evidence = p.evidence()
        self.learning = statistics is None
        self.statistics = statistics or query_statistics(p.model.statistics, t.adapt_frames)
        self.evidence.standardise_by(self.statistics)
        n_svm = len(self.statistics)
        self.slice = max(1, min(n_svm, int(n_svm * STATS_BUDGET / max(self.evidence.decisions_cost, 1))))
        self._next_svm = 0
        self.like = np.zeros(self.filter.a.shape[::2])  # (windows, cells)
        self.speeds = self.filter.speeds
        self.moved = motion.Moved(p.scale, motion.SLOW)
        self.gaps = motion.Gaps()
        self.predicted = (0, 0.0, 0.0)  # with keep_prediction: cells, density, elsewhere before the frame was seen
        # The last PAST frames (a ring): features, distances' mean and spread over the pool's sample,
        # sharpness and progress, for the candidates' trajectory boost.
        dim = p.model.reference_features.shape[1]
        self.past_q, self.past_qq = np.zeros((PAST, dim)), np.zeros(PAST)
        self.past_mean, self.past_spread = np.zeros(PAST), np.ones(PAST)
        self.past_sharp, self.past_progress = np.zeros(PAST), np.zeros(PAST)
        self.n_past = 0
        self._boost = np.zeros((p.track.candidates, len(self.speeds)))

    def step(self, qa: np.ndarray, time_ns: int, distance: float | None, candidates: np.ndarray,
             keep=None) -> None:
        """The next frame: its adapted features, time, distance travelled or None, and candidate frames. With
        `keep` (three buffers: cells, forward, backward), the likeliest cells held before the frame was seen
        go there (`predicted`)."""
        f, p, ev = self.filter, self.parts, self.evidence
        if self.gaps(time_ns):
            # Over a gap in the recording the query may have gone anywhere: the place is all but lost, and
            # what the frames before it said of the way to a candidate no longer holds.
            f.lose(motion.GAP_KEEP)
            self.n_past = 0
        novelty = self.moved(qa)  # (the adapted features' change, on the reference's scale)
        t = self.motion.add(int(time_ns), distance, novelty)
        f.dwell = int(self.motion.dwell[t])
        now = self.motion.progress[t]
        before = self.motion.progress[t - 1] if t > 0 else now
        shifts = (np.rint(self.speeds * now) - np.rint(self.speeds * before)).astype(np.int64)
        cells = p.grid.cell_of[candidates[(candidates >= 0) & (candidates < p.n_ref)]]
        candidates = cells[np.sort(np.unique(cells, return_index=True)[1])]  # distinct cells, best first
        # A frame that did not change (a stop, a repeated frame) says nothing new: its evidence counts for
        # what changed (as in the dense filter).
        sharp = p.filter.sharpness * novelty
        ev.frame(qa)
        if self.learning:
            lo = self._next_svm
            hi = min(lo + self.slice, len(self.statistics))
            self.statistics.add(ev.decisions(lo, hi), lo)
            ev.standardise_by(self.statistics)
            self._next_svm = hi % len(self.statistics)
        g = p.grid
        if t > 0:
            f.predict(shifts, bool(self.motion.still[t]), min(1.0, float(now - before)))
        # The frames before say how likely each speed's way to a candidate was: asked only of the candidates
        # that get a window or a share (most are held already).
        spawning = candidates[f.claim(candidates)]
        boost = self._boost[:len(spawning)]
        evidence.trajectory_boost(spawning, g.lo, g.n_cells, ev.X, ev.xsq, self.past_q, self.past_qq, self.past_mean,
                                  self.past_spread, self.past_sharp, self.past_progress, min(self.n_past, PAST), now,
                                  self.speeds, boost)
        f.spawn(boost)
        if keep is not None:
            n = posterior.top(f.cells, f.forward, f.backward, f.held(), KEEP)
            for buffer, values in zip(keep, (f.cells, f.forward, f.backward)):
                buffer[:n] = values[:n]
            self.predicted = (n, f.direction_density(), float(f.pools[hypotheses.E]))
        pool = ev.pool(sharp)
        ev.cells(f.start, f.alive, f.span, g.lo, g.hi, sharp, self.like)
        f.observe(self.like, pool, math.exp(sharp * p.level))
        f.held()
        k = self.n_past % PAST
        d = ev.d_val[ev.sample]
        self.past_q[k], self.past_qq[k] = ev.q, ev.qq
        self.past_mean[k], self.past_spread[k] = d.mean(), max(float(d.std()), 1e-9)
        self.past_sharp[k], self.past_progress[k] = sharp, now
        self.n_past += 1

    def answer(self) -> Answer:
        """The answer of the last frame, from what this pass holds (online)."""
        p, f = self.parts, self.filter
        places, values, direction = f.answer(p.k, p.filter.window, p.distinct)
        return Answer(places, values, float(f.pools[hypotheses.E]), direction, int(f.alive.sum()),
                      self.evidence.best_segments(), float(f.pools[hypotheses.U]))


class Tracker:
    """The engine for one model and motion."""

    def __init__(self, model, kind: str):
        self.parts = Parts(model, kind)

    def online(self) -> "OnlineTrack":
        return OnlineTrack(self.parts)

    def smoothed(self, Q: np.ndarray, times: np.ndarray, distances: np.ndarray | None, progress=None) -> list[Answer]:
        """Every frame of a whole query (its scaled features Q, times, distances or None): a pass over the
        reversed query keeps each frame's prediction (its KEEP likeliest cells), then the forward pass
        combines each frame's filtered probability with it."""
        p = self.parts
        n = len(Q)
        Qa = p.adaptation().whole(Q)
        cands = p.index.search(Qa, p.track.candidates)
        stats = p.query_statistics(Qa)
        back = Pass(p, stats)
        kept_cells = np.zeros((n, KEEP), np.int64)
        kept_forward, kept_backward = np.zeros((n, KEEP)), np.zeros((n, KEEP))
        kept = np.zeros((n, 3))  # cells, density, elsewhere
        for j in range(n - 1, -1, -1):
            # Reversed, times and distances run backwards: their negatives run forwards.
            back.step(Qa[j], -int(times[j]), None if distances is None else -float(distances[j]), cands[j],
                      keep=(kept_cells[j], kept_forward[j], kept_backward[j]))
            kept[j] = back.predicted
            if progress:
                progress(1)
        ahead = Pass(p, stats)
        f = ahead.filter
        pi_e = p.filter.leave / max(p.filter.leave + p.filter.join, 1e-300)
        size = len(f.cells) + KEEP
        cells, forward, backward = np.zeros(size, np.int64), np.zeros(size), np.zeros(size)
        out = []
        for j in range(n):
            ahead.step(Qa[j], int(times[j]), None if distances is None else float(distances[j]), cands[j])
            m, elsewhere, unfollowed = posterior.combine(
                f.cells, f.forward, f.backward, f.n_held, f.direction_density(), float(f.pools[hypotheses.E]),
                kept_cells[j], kept_forward[j], kept_backward[j], int(kept[j, 0]), kept[j, 1], kept[j, 2],
                p.grid.n_cells, pi_e, cells, forward, backward)
            places, values, direction = posterior.answer(cells, forward, backward, m, p.grid.lo, p.grid.hi, f.dwell,
                                                         p.k, p.filter.window, p.distinct)
            out.append(Answer(places, values, elsewhere, direction, int(f.alive.sum()), ahead.evidence.best_segments(),
                              unfollowed))
            if progress:
                progress(1)
        return out


class OnlineTrack:
    """Online: each frame's answer from it and the frames before it."""

    def __init__(self, parts: Parts):
        self.parts = parts
        self.adapt = parts.adaptation()
        self.pass_ = Pass(parts)

    def step(self, q: np.ndarray, time_ns: int, distance: float | None) -> Answer:
        """The next frame, from its scaled features."""
        qa = self.adapt.step(q)
        cands = self.parts.index.search(qa[None, :], self.parts.track.candidates)[0]
        self.pass_.step(qa, time_ns, distance, cands)
        return self.pass_.answer()


def describe(model) -> str:
    """The engine's parts, for the log: the candidate source and the filter."""
    t = model.recogniser.track
    return (f"candidates: {model.candidate_index.describe()}, {t.candidates} a frame; hypothesis filter: up to "
            f"{t.windows} windows of {t.cells} frames, both directions")


def recognition(answers: list[Answer], kind: str) -> Recognition:
    """Every frame's answer as the Recognition matching writes ("not on this route", -1, where elsewhere is
    the likeliest: Answer.on_route)."""
    n = len(answers)
    places = np.stack([a.places for a in answers]) if n else np.zeros((0, 1), np.int64)
    values = np.stack([a.values for a in answers]) if n else np.zeros((0, 1))
    elsewhere = np.array([a.elsewhere for a in answers])
    place = np.where([a.on_route for a in answers], places[:, 0], -1).astype(np.int64)
    on = place >= 0
    n_scales = len(answers[0].tops) if n else 0
    return Recognition(place, np.where(on, values[:, 0], 0.0), values[:, 0].copy(),
                       np.where(on[:, None], places, -1), [np.stack([a.tops[s][0] for a in answers]) for s in range(n_scales)],
                       [np.stack([a.tops[s][1] for a in answers]) for s in range(n_scales)], elsewhere, kind,
                       np.where(on, [a.direction for a in answers], 0).astype(np.int64),
                       np.array([a.held for a in answers], np.int64))
