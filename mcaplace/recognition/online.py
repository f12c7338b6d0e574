"""The default recogniser frame by frame, as a robot driving gets it: each answer from that frame and the
ones before it, nothing of a later frame. numpy only.

`OnlineRecogniser(model).step(descriptor, time_ns, distance)` recognises the next query frame: its features
(the model's PCA and scaling), its fused evidence (`OnlineEvidence`: each SVM standardised by its decisions
so far), one forward step of the place filter (`OnlineMotion`: the distance, time or frames since the frame
before), and its place. `mcaplace live` calls it as frames arrive; `mcaplace match --online` calls it for
every frame of a recording, so that both give the same answers for the same frames.

The query's segments (for the messages) are cut as the frames arrive, at the reference's segment size of
every scale: a frame's segment is how many reference-sized segments the query has covered since its
first frame (in frames, seconds or metres, by the model's `segment_by`).
"""

from __future__ import annotations

import math

import numpy as np

from mcaplace.recognition import place_filter
from mcaplace.recognition.motion import SPEEDS, Moved, OnlineMotion, Recent, choose_motion, visual_progress
from mcaplace.recognisers import Fusion
from mcaplace.recognition.results import FrameMatch, MatchResult, overlaps, sequenced
from mcaplace.recognition.model import PlaceModel
from mcaplace.recognition.recogniser import OnlineEvidence, Recognition
from mcaplace.recognition.segmentation import SegmentationError, extent, segment_of_frames
from mcaplace.recognition.tracker import Answer, Tracker


class OnlineSegments:
    """The query's segment at every scale, frame by frame: reference-sized segments counted from the first
    frame, numbered without gaps (a jump over a whole segment starts the next one)."""

    def __init__(self, model: PlaceModel, distances: bool):
        self.by = model.training.segment_by
        if self.by == "distance" and not distances:
            raise SegmentationError("segment-by distance needs distance travelled (convert with --gps or "
                                    "--odometry); this traverse has none")
        ref = extent(len(model.reference_times), self.by, model.reference_times, model.reference_distances)
        self.sizes = [ref / a.n_segments for a in model.arrays]
        self.origin: float | None = None
        self.covered = 0.0  # since the first frame, never less than before
        self.raw = [-1] * len(self.sizes)
        self.current = [-1] * len(self.sizes)
        self.n = 0

    def add(self, time_ns: int, distance: float | None) -> list[int]:
        """The segment of the next frame at every scale, coarse to fine."""
        at = {"frames": float(self.n), "time": time_ns / 1e9}.get(self.by, distance)
        if at is not None and math.isfinite(at) and self.origin is None:
            self.origin = at
        # Before the first distance, and where one is missing, the frame is where the last one was.
        if at is not None and math.isfinite(at) and self.origin is not None:
            self.covered = max(self.covered, at - self.origin)
        for s, size in enumerate(self.sizes):
            raw = int(math.floor(self.covered / size)) if size > 0 else 0
            if raw != self.raw[s]:
                self.raw[s], self.current[s] = raw, self.current[s] + 1
        self.n += 1
        return list(self.current)


def unsupported(model: PlaceModel) -> str | None:
    """Why the model cannot answer online, or None: only the place filter answers frame by frame."""
    conf = model.recogniser
    if isinstance(conf, Fusion) and conf.decide in ("filter", "hypotheses"):
        return None
    rule = "the paper's multi-scale verification" if conf.decide == "verify" else "the line search (--decision lines)"
    return (f"answers by {rule}, which needs the whole query; online recognition needs the place filter "
            "(a model trained with the default --config and --decision)")


class Columns:
    """Rows of fixed-shape values (each frame's answer) kept as numpy columns that grow a block at a time:
    about the values' own bytes a frame, not a Python object per value."""

    BLOCK = 4096

    def __init__(self):
        self.n = 0
        self._blocks: dict[str, list[np.ndarray]] = {}

    def append(self, **values) -> None:
        i = self.n % self.BLOCK
        for name, value in values.items():
            if i == 0:
                value = np.asarray(value)
                self._blocks.setdefault(name, []).append(np.empty((self.BLOCK, *value.shape), value.dtype))
            self._blocks[name][-1][i] = value
        self.n += 1

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, name: str) -> np.ndarray:
        return np.concatenate(self._blocks[name])[:self.n]


class DenseOnline:
    """The dense place filter of mcaplace 0.5 (`--decision filter`), frame by frame: every reference frame's
    evidence, each SVM standardised by its decisions on the query's frames so far."""

    def __init__(self, model: PlaceModel, kind: str):
        conf = model.recogniser
        ref_progress, scale = visual_progress(model.reference_features)
        self.motion = OnlineMotion(kind, SPEEDS[kind], model.reference_times, model.reference_distances,
                                   ref_progress)
        self.evidence = OnlineEvidence(model.arrays, model.reference_features, conf.sequence)
        self.filter = place_filter.PlaceFilter(len(model.reference_times), self.motion, conf.filter,
                                               conf.sequence.candidates, conf.sequence.margin_window)
        # A frame that did not change (a stop, a repeated frame) says nothing new: its evidence counts for
        # what changed. Online, the query's own scale of change is not known yet: the reference's stands in.
        self.novelty = Recent()
        self.filter.novelty = self.novelty
        self.state = self.filter.start()
        self.moved = Moved(scale)

    def step(self, q: np.ndarray, time_ns: int, distance: float | None) -> Answer:
        moved = self.moved(q)
        self.novelty.append(moved)
        t = self.motion.add(int(time_ns), distance, moved)
        column, tops = self.evidence.frame(q)
        self.state, (places, values, elsewhere) = self.filter.step(self.state, t, column)
        return Answer(places, values, elsewhere, 1 if places[0] >= 0 else 0, self.filter.n_ref, tops)


class OnlineRecogniser:
    """The place of each query frame as it arrives (`step`), by the model's hypothesis filter (the default
    recogniser) or its dense place filter; `result()` is the MatchResult of every frame so far (what `match
    --online` writes), kept unless `keep` is off (a live run that records nothing: its memory then does not
    grow with the frames)."""

    def __init__(self, model: PlaceModel, motion: str | None = None, distances: bool = False, keep: bool = True):
        problem = unsupported(model)
        if problem:
            raise ValueError(problem)
        self.model, self.conf = model, model.recogniser
        conf = self.conf
        self.kind = choose_motion(motion or conf.filter.motion, distances and model.reference_distances is not None)
        self.engine = Tracker(model, self.kind).online() if model.tracks else DenseOnline(model, self.kind)
        self.segments = OnlineSegments(model, distances)
        self._fine_segment = segment_of_frames(model.arrays[-1].bounds, len(model.reference_times))
        self._rows = Columns()
        self.keep, self.n = keep, 0

    def __len__(self) -> int:
        return self.n

    def step(self, descriptor: np.ndarray, time_ns: int, distance: float | None = None) -> FrameMatch:
        """Recognise the next query frame from its descriptor (before PCA), time (ns) and distance
        travelled (m, or None). Call it inside `determinism.blas_one_thread()`, held for the whole run: the
        answers then do not depend on BLAS's threads, and the limit is not set again at every frame (a
        millisecond each)."""
        q = self.model.features.transform(np.asarray(descriptor, np.float32)[None, :])[0]
        a = self.engine.step(q, int(time_ns), distance)
        places, values, elsewhere, tops = a.places, a.values, a.elsewhere, a.tops
        t = self.n
        place = int(places[0]) if a.on_route else -1  # "not on this route" where elsewhere is the likeliest
        confidence = float(values[0]) if place >= 0 else 0.0
        candidates = places if place >= 0 else np.full_like(places, -1)
        answer = int(self._fine_segment[place]) if place >= 0 else -1
        query_segments = self.segments.add(int(time_ns), distance)
        agreement = sum(int(overlaps(self.model.arrays, s, top[:1], np.array([answer]))[0])
                        for s, (top, _) in enumerate(tops))
        self.n += 1
        direction = a.direction if place >= 0 else 0
        if self.keep:
            self._rows.append(q=q, place=place, confidence=confidence, score=values[0], candidates=candidates,
                              elsewhere=elsewhere, segments=np.asarray(query_segments, np.int64),
                              direction=direction, held=a.held,
                              **{f"top{s}": top for s, (top, _) in enumerate(tops)},
                              **{f"top_score{s}": score for s, (_, score) in enumerate(tops)})
        return FrameMatch(t, place, answer, query_segments[-1], confidence, float(values[0]), agreement, candidates,
                          elsewhere, [list(zip(map(int, top), map(float, score))) for top, score in tops],
                          query_segments, direction, a.held)

    def result(self) -> MatchResult:
        """Every frame so far as one MatchResult (online), as `match` writes it."""
        rows = self._rows
        n, n_scales = len(rows), len(self.model.arrays)
        if n == 0:
            raise ValueError("no frame recognised yet")
        Q = rows["q"].astype(np.float32)
        segments = rows["segments"]
        bounds = [np.concatenate([[0], np.flatnonzero(np.diff(segments[:, s])) + 1, [n]]).astype(np.int64)
                  for s in range(n_scales)]
        rec = Recognition(rows["place"].astype(np.int64), rows["confidence"].astype(np.float64),
                          rows["score"].astype(np.float64), rows["candidates"].astype(np.int64),
                          [rows[f"top{s}"].astype(np.int64) for s in range(n_scales)],
                          [rows[f"top_score{s}"].astype(np.float64) for s in range(n_scales)],
                          rows["elsewhere"].astype(np.float64), self.kind, rows["direction"].astype(np.int64),
                          rows["held"].astype(np.int64))
        result = sequenced(self.model, bounds, [segments[:, s] for s in range(n_scales)], rec, Q)
        result.online = True
        return result
