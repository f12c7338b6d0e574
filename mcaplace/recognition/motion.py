"""How far the query moved, on the reference's grid of cells: the motion both place filters (the dense
one of 0.5 and the hypothesis filter) are driven by. numpy only.

The route is laid out on a uniform grid of the reference's own progress (`reference_grid`): a cell per
reference frame (by frames), per frame interval (by time) or per quarter of the median frame spacing (by
distance; frames closer than that share a cell). On that grid a query at a steady speed moves by the same
number of cells everywhere. By frames and time the images say where either traverse stood still
(`visual_progress`, `Moved` a frame at a time). `motion` is a whole query's, `OnlineMotion` a query's
that arrives frame by frame, with the same steps.
"""

from __future__ import annotations

import collections
import math
import statistics
from dataclasses import dataclass

import numpy as np

MOTIONS = ("frames", "time", "distance")  # (the options' "auto" chooses one: choose_motion)
# Relative speeds the dense filter's state may take (0.5's; the hypothesis filter's are its TrackConf's), per
# motion: with distances both traverses measure the same metres (up to an odometer's scale error); by frames
# or time the query may go at a third to twice the reference's pace (slower still, and stops, show as frames
# that did not change).
SPEEDS = {"distance": (0.8, 0.9, 1.0, 1.1, 1.25), "time": (0.33, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
          "frames": (0.33, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)}
# A frame that changed less than this share of a moving frame's change (the 75th percentile) did not move.
# Changes are bimodal: standing frames change by under 5 % of it, moving ones by over 30 % (Nordland).
STILL = 0.125
# By distance, a cell is a quarter of the reference's median frame spacing: frames closer than that (a stop,
# slow driving) share one, and a query's place moves in steps much finer than a frame.
CELLS_PER_FRAME = 4
# A query much slower than the reference (a camera at 30 frames a second against a map recorded at 3, a robot
# walking a car's route) changes by less than STILL from every frame to the next: it never moved and its
# evidence never counted (R@1 0.07 at a tenth of the pace, on full Nordland). Where `slow` is asked for, a
# frame has also moved once it changed by this share of the scale from the last frame that moved, looking at
# most SLOW_FRAMES frames back: a slow query then moves on in steps of about half a reference frame, speeds
# the filter has, while a query standing still does not (its frames differ by noise, and by a drift of the
# light too slow to add up to SLOW within SLOW_FRAMES frames: without the limit, 45 frames of a station's
# light made a step, answered 3 frames ahead at confidence 1.00).
SLOW = 0.3
SLOW_FRAMES = 8
# A query frame this many times its usual interval after the one before follows a gap in the recording (a
# log paused and resumed, bags of one drive joined, frames lost): over a gap the query may have gone anywhere,
# and nothing in the frames says so before their evidence does. The usual interval is the median of the
# last GAP_INTERVALS; a jitter of a few intervals or a dropped frame or two is no gap.
GAP = 10.0
GAP_INTERVALS = 32
# The place before a gap keeps this share of its probability, the rest is spread over the route: about what
# a new window at a candidate starts with, so that a query paused where it stood (a robot parked while its log
# was stopped) is answered there at once, and one that went on is found again as a query starting anywhere is.
# On full Nordland, pauses of 600 s: where it stood, 0 frames lost after five pauses of six (4 after the
# sixth); resumed elsewhere, right 0-13 frames on, at confidence 0.01 or less before. Keeping 0.01, a short
# query resumed elsewhere was right only after 31 frames, later than with no gap at all (16); keeping
# nothing, up to 15 frames were lost where it stood.
GAP_KEEP = 0.001
# Within a stop, a camera still sees things move (a passer-by, a door, the exposure settling): runs of at
# most this many changed frames between frames that did not change are part of the stop. Without it, a
# query standing still followed the reference's stop only up to its first such blip, and answered behind
# the truth by the rest of the stop when it drove on (on full Nordland the summer stops hold 2-frame blips).
STOP_GAP = 2
# A step of either traverse counts as at most this many cells (16 frames by distance): a GPS glitch of
# 10,000 km or a pause of a day must not stretch the grid, nor throw the place off the route.
MAX_STEP = 64


def choose_motion(wanted: str, both: bool) -> str:
    """`auto`: distance where `both` traverses have one (stops and speed changes then cost nothing), else
    frames (the images' own change tells a stop from a move, whatever the frame rate)."""
    if wanted == "auto":
        return "distance" if both else "frames"
    if wanted == "distance" and not both:
        raise ValueError("--motion distance needs odometry or GPS on both traverses")
    return wanted


def visual_progress(features: np.ndarray, scale: float | None = None, slow: float | None = None
                    ) -> tuple[np.ndarray, float]:
    """Whether each frame moved on from the one before, from the frames themselves: 1.0 where it changed as a
    moving frame does, 0.0 where it did not (a stop, a repeated frame); and the scale used (the 75th
    percentile of the changes, robust to stops covering up to three quarters of a traverse). With `slow`
    (SLOW), a frame has also moved where it changed by that much of the scale since the last that moved
    (`Moved`)."""
    F = np.asarray(features, np.float64)
    change = np.linalg.norm(np.diff(F, axis=0), axis=1) if len(F) > 1 else np.zeros(0)
    if scale is None:
        scale = float(np.percentile(change, 75)) if len(change) else 1.0
    if slow is not None:
        step = Moved(scale, slow)
        return np.array([step(f) for f in F]), scale
    moved = (change >= STILL * max(scale, 1e-12)).astype(np.float64)
    return np.concatenate([[1.0], moved]), scale


class Moved:
    """`visual_progress` a frame at a time (online): 1.0 where the frame changed from the one before as a
    moving frame does (the first frame moved), else 0.0, on the reference's scale of change; with `slow`,
    also where it changed by `slow` x the scale from the last frame that moved or, if that is further back,
    from the frame SLOW_FRAMES before it."""

    def __init__(self, scale: float, slow: float | None = None):
        self.threshold = STILL * max(scale, 1e-12)
        self.slow = math.inf if slow is None else float(slow) * max(scale, 1e-12)
        self._previous: np.ndarray | None = None
        self._since: collections.deque = collections.deque(maxlen=SLOW_FRAMES)  # the last moved frame on

    def __call__(self, q: np.ndarray) -> float:
        q = np.asarray(q, np.float64)
        moved = (self._previous is None or float(np.linalg.norm(q - self._previous)) >= self.threshold
                 or (self.slow < math.inf and float(np.linalg.norm(q - self._since[0])) >= self.slow))
        self._previous = q
        if moved:
            self._since.clear()
        self._since.append(q)
        return float(moved)


class Gaps:
    """Whether each query frame follows a gap in the recording (`GAP`), from its time, a frame at a time. A
    pass over a reversed query (times negated) finds the same gaps."""

    def __init__(self):
        self._last: int | None = None
        self._intervals: collections.deque = collections.deque(maxlen=GAP_INTERVALS)

    def __call__(self, time_ns: int) -> bool:
        last, self._last = self._last, int(time_ns)
        if last is None:
            return False
        interval = abs(int(time_ns) - last)
        # (statistics.median: the same value as numpy's, a tenth of the cost on 32 numbers, every frame)
        gap = len(self._intervals) >= 4 and interval > GAP * float(statistics.median(self._intervals))
        if not gap and interval > 0:
            self._intervals.append(interval)
        return gap


@dataclass(frozen=True)
class Motion:
    """How the place moves: `kind`; the reference's cell of each frame (`cells`, (n_ref,), non-decreasing
    from 0) and which cells are frames where the reference stood still (`reference_still`, (n_cells,)); the
    query's cumulative progress in cells at speed 1 (`progress`, (n,), from 0, held where it stood still)
    and which of its frames did not change from the one before (`still`, (n,))."""

    kind: str
    cells: np.ndarray
    reference_still: np.ndarray
    progress: np.ndarray
    still: np.ndarray
    speeds: np.ndarray
    dwell: np.ndarray

    @property
    def n_cells(self) -> int:
        return int(self.cells[-1]) + 1


def bridged(still: np.ndarray, gap: int = STOP_GAP) -> np.ndarray:
    """`still` with each run of at most `gap` moving entries between still ones made still (a blip within a
    stop); runs at either end are left as they are."""
    still = np.asarray(still, bool)
    out = still.copy()
    edges = np.diff(np.r_[0, (~still).astype(np.int8), 0])
    first, end = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    short = (first > 0) & (end < len(still)) & (end - first <= gap)
    for a, b in zip(first[short], end[short]):
        out[a:b] = True
    return out


def _grid(increments: np.ndarray) -> np.ndarray:
    """Cells of the reference's frames from the progress between frames (in cells), a jump (of the distance,
    a GPS glitch; of the clock, a pause) counting as at most MAX_STEP cells."""
    return np.rint(np.concatenate([[0.0], np.cumsum(np.minimum(increments, MAX_STEP))])).astype(np.int64)


def _filled(distances) -> np.ndarray:
    """Distances with their gaps (no fix: NaN) filled from the nearest fixes."""
    d = np.asarray(distances, np.float64)
    ok = np.isfinite(d)
    if ok.all() or not ok.any():
        return np.nan_to_num(d, nan=0.0, posinf=0.0, neginf=0.0)
    return np.interp(np.arange(len(d)), np.flatnonzero(ok), d[ok])


def reference_grid(kind: str, reference_times: np.ndarray, reference_distances: np.ndarray | None = None,
                   reference_progress: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """The reference's grid: the cell of each of its frames, which cells are frames where it stood still
    (by frames or time, from `reference_progress`), and the cell's length (1 frame, the frame interval in
    ns, or a quarter of the median frame spacing in metres)."""
    n_ref = len(reference_times)
    if kind == "frames":
        cells, unit = np.arange(n_ref, dtype=np.int64), 1.0
    elif kind == "time":
        rt = np.asarray(reference_times, np.float64)
        unit = max(float(np.median(np.diff(rt))) if n_ref > 1 else 1e9, 1.0)
        cells = _grid(np.maximum(np.diff(rt), 0.0) / unit)
    elif kind == "distance":
        if reference_distances is None:
            raise ValueError("distance motion needs the distances of both traverses")
        # Distance travelled, not position: a step never goes backwards, whatever the sensor's noise.
        rd = np.diff(np.maximum.accumulate(_filled(reference_distances)))
        unit = (float(np.median(rd[rd > 0])) if (rd > 0).any() else 1.0) / CELLS_PER_FRAME
        cells = _grid(rd / unit)
    else:
        raise ValueError(f"unknown motion {kind!r}; one of {', '.join(MOTIONS)}")
    ref_still = np.zeros(int(cells[-1]) + 1, bool)
    if kind != "distance" and reference_progress is not None:
        ref_still[cells] = np.asarray(reference_progress) < 0.5
    return cells, ref_still, unit


def motion(kind: str, speeds, query_times: np.ndarray, reference_times: np.ndarray,
           query_distances: np.ndarray | None = None, reference_distances: np.ndarray | None = None,
           query_progress: np.ndarray | None = None, reference_progress: np.ndarray | None = None) -> Motion:
    """The motion of a whole query of `kind` (frames, time or distance) along the reference's grid
    (reference_grid). By frames or time, `query_progress` and `reference_progress` (visual_progress: 1
    moved, 0 did not) say where each traverse stood still; by distance the distances say it. A gap in the
    query's distances is filled from the fixes either side (OnlineMotion, frame by frame, holds the last)."""
    n = len(query_times)
    cells, ref_still, unit = reference_grid(kind, reference_times, reference_distances, reference_progress)
    q_moved = np.ones(n) if query_progress is None or kind == "distance" else np.asarray(query_progress, np.float64)
    if kind == "frames":
        steps = np.ones(max(n - 1, 0))
    elif kind == "time":
        steps = np.maximum(np.diff(np.asarray(query_times, np.float64)), 0.0) / unit
    else:
        if query_distances is None:
            raise ValueError("distance motion needs the distances of both traverses")
        steps = np.maximum(np.diff(_filled(query_distances)), 0.0) / unit
    steps = np.minimum(np.nan_to_num(steps, nan=0.0, posinf=0.0), MAX_STEP) * q_moved[1:]
    dwell = np.zeros(n, np.int64)
    for t in range(1, n):
        dwell[t] = 0 if steps[t - 1] >= 0.5 else dwell[t - 1] + 1
    return Motion(kind, cells, ref_still, np.concatenate([[0.0], np.cumsum(steps)]), q_moved < 0.5,
                  np.asarray(speeds, np.float64), dwell)


class Recent:
    """A sequence that grows by one entry a frame, of which only the last `keep` are held, read by their
    index since the first (an online step reads frame t and t - 1): a run of days holds a few numbers."""

    def __init__(self, keep: int = 2):
        self._last: collections.deque = collections.deque(maxlen=keep)
        self.n = 0

    def append(self, value) -> None:
        self._last.append(value)
        self.n += 1

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, t: int):
        i = (t if t >= 0 else t + self.n) - (self.n - len(self._last))
        if not 0 <= i < len(self._last):
            raise IndexError(f"frame {t} is no longer held (the last {len(self._last)} of {self.n} are)")
        return self._last[i]


class OnlineMotion:
    """The motion of a query that arrives frame by frame (`add`), on the same grid as `motion`'s, with the
    same steps; a frame without a distance holds the last one (the future is not known). PlaceFilter reads
    it as a Motion: progress, still and dwell grow by one entry per frame, of which the last two are held
    (`Recent`)."""

    def __init__(self, kind: str, speeds, reference_times: np.ndarray, reference_distances: np.ndarray | None = None,
                 reference_progress: np.ndarray | None = None):
        self.kind, self.speeds = kind, np.asarray(speeds, np.float64)
        self.cells, self.reference_still, self.unit = reference_grid(kind, reference_times, reference_distances,
                                                                     reference_progress)
        self.progress, self.still, self.dwell = Recent(), Recent(), Recent()
        self._time = self._distance = None

    @property
    def n_cells(self) -> int:
        return int(self.cells[-1]) + 1

    def add(self, time_ns: int, distance: float | None, moved: float) -> int:
        """The next query frame (its time, distance travelled or None, and visual progress); its index."""
        distance = None if distance is None or not math.isfinite(distance) else float(distance)
        if not self.progress:
            step = 0.0
        elif self.kind == "frames":
            step = 1.0
        elif self.kind == "time":
            step = max(float(time_ns) - float(self._time), 0.0) / self.unit
        else:
            step = 0.0 if distance is None or self._distance is None else max(distance - self._distance, 0.0) / self.unit
        if self.kind != "distance":
            step *= moved
        step = min(step, MAX_STEP) if math.isfinite(step) else 0.0
        if self.progress:
            self.dwell.append(0 if step >= 0.5 else self.dwell[-1] + 1)
            self.progress.append(self.progress[-1] + step)
        else:
            self.dwell.append(0)
            self.progress.append(0.0)
        self.still.append(self.kind != "distance" and moved < 0.5)
        self._time = time_ns
        if distance is not None:
            self._distance = distance
        return len(self.progress) - 1


# The level of "elsewhere" is set for a reference of LEVEL_FRAMES frames (Nordland's): a column's best chance
# evidence grows as sqrt(2 ln n) with the reference's frames n, and the level with it.
LEVEL_FRAMES = 3576


def elsewhere_level(level: float, n_reference: int) -> float:
    """The evidence below which a place is less likely than "not on this route", for a reference of
    `n_reference` frames (`level`: FilterConf.elsewhere, set at LEVEL_FRAMES)."""
    return level * math.sqrt(math.log(max(n_reference, 2)) / math.log(LEVEL_FRAMES))
