"""`mcaplace live`: a model and a source -> places recognised as the source plays, shown in Foxglove while
it runs, and recorded.

The source is anything `convert` reads (a recording, a ROS 2 bag, a video, an image folder), played at its
recorded pace times `--rate` (or as fast as recognition goes: `--rate max`), or a camera or stream that
OpenCV opens (device number or URL), at its own pace. Each frame is recognised online (the place filter's
forward step: its answer from that frame and the ones before it; mcaplace.recognition.online), and what
`match` writes for it is published at once on a Foxglove WebSocket server (the same channels, schemas and
bytes, so that the matches layout works live) and written to `-o` (the file `match --online` would have
written for the frames seen, scores.npz included, so that `evaluate` reads it). A frame that falls behind
the pace (its successor is already due) is not recognised but counted as dropped; nothing queues.

Ctrl-C (or SIGTERM) ends the run within a frame: the recording is closed, valid and in place. A source that
ends ends the run; one that breaks ends it with a one-line error after the recording is closed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import signal
import threading
import time
from array import array
from pathlib import Path

import numpy as np

from mcaplace._version import __version__
from mcaplace.determinism import blas_one_thread
from mcaplace.errors import McaplaceError
from mcaplace.features import describe
from mcaplace.io import RecordingWriter, atomic_output, check_output, public
from mcaplace.outputs.channels import LOCATION_TOPIC, LOG_TOPIC, MATCH_TOPIC, MATCH_TOPICS, PLACE_LINE_TOPIC, POSE_TOPIC
from mcaplace.outputs.live_server import LiveServer, Tee
from mcaplace.outputs.modelfile import read_model
from mcaplace.stages.playback import Pace, Playback
from mcaplace.recognition.tracker import describe as engine_parts
from mcaplace.outputs.reference_frames import ReferenceFrames
from mcaplace.traverse import TraverseInfo
from mcaplace.io.writer import Interleave
from mcaplace.options import LiveOptions
from mcaplace.progress import work_bar
from mcaplace.recognition.online import OnlineRecogniser, unsupported
from mcaplace.stages.stream import MatchStream

logger = logging.getLogger(__name__)
LOG_EVERY = 100  # frames between the log's lines on how a live run stands
# What a viewer that joins late gets from the start of the run (mcaplace.outputs.live_server): the answers (its
# plots), the map's lines and fixes (the query's GPS track too) and the log; not the images, which are large
# and of which only the latest is shown.
LIVE_HISTORY = (MATCH_TOPIC, LOG_TOPIC, PLACE_LINE_TOPIC, LOCATION_TOPIC, POSE_TOPIC, "foxglove.LocationFix")


@contextlib.contextmanager
def _stopped_by_signals():
    """An Event set by Ctrl-C, SIGTERM or SIGHUP while the run plays: it ends between two items, never inside a
    write, so that the recording closes whole. (In a thread other than the main one, signals stay as they are.)"""
    stop = threading.Event()
    stop.signum = signal.SIGINT  # which signal ended the run (a run stopped otherwise says SIGINT)
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}

    def stopped(sig, _frame):
        stop.signum = sig
        stop.set()

    for sig in previous:
        signal.signal(sig, stopped)
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(model_path: str | os.PathLike, source: str, output: str | os.PathLike | None = None,
         opts: LiveOptions | None = None, on_serving=None) -> dict:
    """Play `source` against the model; returns the run's summary. `on_serving(url)` is called once the
    server listens (the command line prints it)."""
    opts = opts or LiveOptions()
    model_path = Path(model_path)
    output = Path(output) if output is not None else None
    if output is None and not opts.serve:
        raise McaplaceError(None, "--no-serve needs -o: with neither, nothing would be seen or kept")
    inputs = (model_path, *([Path(source)] if Path(source).exists() else []), opts.reference)
    if output is not None:
        check_output(output, opts.overwrite, inputs)
    model = read_model(model_path)
    if unsupported(model):
        raise McaplaceError(model_path, f"{unsupported(model)}: live needs a model that answers frame by frame")
    if model.conf.given is not None:
        raise McaplaceError(model_path, f"was trained on {model.conf.given.name} descriptors made elsewhere: "
                                        "live describes frames itself")
    refs = ReferenceFrames.of_model(Path(opts.reference), model) if opts.reference is not None else None
    with Playback(source, opts.topic, opts.time, opts.gps_topic, opts.odometry_topic, opts.fps) as playback, \
            _stopped_by_signals() as stop:
        server = LiveServer(opts.host, opts.port, history=LIVE_HISTORY) if opts.serve else None
        if server is not None and opts.host not in ("127.0.0.1", "localhost", "::1"):
            logger.warning("serving on %s: the Foxglove WebSocket protocol has no authentication, anyone who can "
                           "reach port %d sees the camera and the answers", opts.host, server.port)
        try:
            served = (lambda: on_serving(server.url)) if server is not None and on_serving is not None else (lambda: None)
            if output is None:
                summary = _play(model, model_path, playback, refs, Tee(server, None, stop), opts, served=served)
            else:
                with atomic_output(output, opts.overwrite, inputs=inputs) as tmp:
                    profile = playback.recording.header()[1] if playback.recording is not None else ""
                    with RecordingWriter(tmp, profile=profile) as out:
                        merge = Interleave(out)
                        summary = _play(model, model_path, playback, refs, Tee(server, merge, stop), opts, out,
                                        served=served)
            if summary.get("error"):  # the source broke: said in one line, after what came before it is kept
                kept = f" (the {summary['frames']} frames before it are recorded in {public(output)})" if output else ""
                raise McaplaceError(None, summary["error"] + kept)
            return summary
        finally:
            if server is not None:
                server.close()


def _play(model, model_path: Path, playback: Playback, refs, sinks: Tee, opts: LiveOptions,
          out: RecordingWriter | None = None, served=lambda: None) -> dict:
    traverse = playback.traverse
    has_distance = traverse is not None and traverse.distances is not None
    engine = OnlineRecogniser(model, opts.motion, has_distance, keep=out is not None)
    with blas_one_thread():
        _warm_up(model, opts.motion, has_distance)
    stream = MatchStream(model, public(model_path), traverse, refs)
    # The match channels exist before anyone is told where to connect (the borders are sized at the first
    # frame): a channel made while a client connects can miss it (foxglove-sdk answers the client's
    # subscription with "Unknown channel ID", and the viewer never shows that topic).
    stream.register(sinks, None)
    playback.announce(sinks, skip=MATCH_TOPICS)  # so are the source's (its match streams are replaced)
    served()
    started = False
    stop = sinks.stop
    pace = Pace("max" if playback.live else opts.rate, stop)
    latency = Latencies()
    # The frames recognised, kept only to record them (-o): a run that serves alone holds no list that grows.
    seen, times = (array("q"), array("q")) if out is not None else (None, None)
    n_seen, dropped, last_frame_log = 0, 0, None
    on_route = None  # whether the last answer had a place (None: no answer yet)
    error, interrupted = None, False
    wall = time.perf_counter()
    with work_bar(f"live {Path(str(playback.source)).name}", opts.max_frames or playback.total or 0, "frame") as bar, \
            blas_one_thread():  # once for the run (recognition.online.OnlineRecogniser.step)
        try:
            for item in playback.items(stop):
                late = pace.wait(item.log_time)
                if stop.is_set():
                    interrupted = True
                    break
                frame = item.frame
                if not started and frame is not None:
                    # At the first frame (its size sizes the borders): the route and the log.
                    stream.size(frame.image.shape[:2])
                    started, t0 = True, frame.log_time
                    sinks.publish(stream.route(t0), latched=True)
                    sinks.publish([stream.log(t0, f"mcaplace {__version__} live: model {model_path.name} (scales "
                                                  f"{model.scales}, {model.conf.name}), source {playback.source}, "
                                                  f"online, place filter by {engine.kind}"
                                                  + (f"; {engine_parts(model)}" if model.tracks else ""))])
                if item.copied is not None and item.copied[1].topic not in MATCH_TOPICS:
                    sinks.copy(*item.copied)  # (a recording that holds match streams already: replaced)
                elif item.written is not None:
                    sinks.publish([item.written])
                if frame is None:
                    continue
                # Behind the pace by more than a frame: its successor is due, this one is dropped.
                period = None if pace.rate is None or last_frame_log is None else \
                    (item.log_time - last_frame_log) / 1e9 / pace.rate
                last_frame_log = item.log_time
                if period is not None and late > period:
                    dropped += 1
                    continue
                arrived = time.perf_counter()
                i = frame.index
                distance = None if not has_distance else float(traverse.distances[i])
                match = engine.step(describe([frame.image], model.conf)[0], frame.log_time, distance)
                if sinks.server is not None:
                    sinks.server.catch_up()
                sinks.publish(stream.frame(i, frame.log_time, match, frame.image))
                # The log speaks as the run goes, in the recording's time: where the answer comes and goes,
                # and every LOG_EVERY frames how it stands.
                if (match.place >= 0) != on_route:
                    on_route = match.place >= 0
                    sinks.publish([stream.log(frame.log_time, f"query frame {i}: " + (
                        f"place found: reference frame {match.place} (confidence {match.confidence:.2f})" if on_route
                        else f"{stream.none}" + (f" (probability {match.not_on_route:.2f})"
                                                 if match.not_on_route is not None else "")))])
                if (n_seen + 1) % LOG_EVERY == 0:
                    sinks.publish([stream.log(frame.log_time, f"{n_seen + 1} frames recognised, {stream.answered} "
                                                              f"with a place; median latency {latency.median_ms():.1f} ms")])
                latency.add(time.perf_counter() - arrived)
                n_seen, last_time = n_seen + 1, frame.log_time
                if seen is not None:
                    seen.append(i)
                    times.append(frame.log_time)
                bar.update(1)
                if opts.max_frames is not None and n_seen >= opts.max_frames:
                    break
        except McaplaceError as exc:  # the source broke: what was seen is kept
            error = str(exc)
    dropped += playback.dropped
    seconds = time.perf_counter() - wall
    figures = latency.figures()
    answered = stream.answered
    summary = stream.summary(public(playback.path) if playback.path else playback.source, n_seen, answered,
                             motion=engine.kind, online=True, dropped=dropped,
                             rate=str(opts.rate) if not playback.live else "camera", seconds=round(seconds, 3),
                             frames_per_second=round(n_seen / seconds, 2) if seconds > 0 else 0.0, **figures,
                             interrupted=interrupted, signal=int(stop.signum) if interrupted else 0, error=error)
    line = (f"{n_seen} frames recognised ({answered} with a place), {dropped} dropped behind the pace; latency "
            + (f"median {figures['latency_p50_ms']:.1f} ms, p90 {figures['latency_p90_ms']:.1f}, p99 "
               f"{figures['latency_p99_ms']:.1f}, max {figures['latency_max_ms']:.1f}" if figures else "-")
            + f"; {summary['frames_per_second']:.1f} frames/s" + (" (interrupted)" if interrupted else ""))
    logger.info("%s", line)
    if started:
        sinks.publish([stream.log(last_time if n_seen else t0, line)])
    if out is not None:
        if sinks.merge is not None:
            sinks.merge.close()
        result = engine.result() if seen else None
        if result is not None:
            summary["finest_segments"] = len(result.query_bounds[-1]) - 1
        # A source that broke while it played is not read again for its attachments and metadata (past the
        # damage they may be gone): the frames seen before it are what the recording keeps.
        stream.finish(out, _seen_traverse(playback, seen or [], times or []), result, {**summary, "live": True},
                      playback.recording if error is None else None)
    return summary


class Latencies:
    """Each frame's latency as a histogram of 10 µs bins up to 1 s (the maximum exact): its percentiles
    within 10 µs, in a fixed 400 kB however long the run."""

    BIN, BINS = 1e-5, 100_000

    def __init__(self):
        self.counts = np.zeros(self.BINS + 1, np.int32)  # the last bin: 1 s or more
        self.n, self.max = 0, 0.0

    def add(self, seconds: float) -> None:
        self.counts[min(int(seconds / self.BIN), self.BINS)] += 1
        self.n, self.max = self.n + 1, max(self.max, seconds)

    def median_ms(self) -> float:
        """The median so far, ms (0 before any frame)."""
        if not self.n:
            return 0.0
        b = int(np.searchsorted(np.cumsum(self.counts), math.ceil(self.n / 2)))
        return min((b + 0.5) * self.BIN, self.max) * 1000

    def figures(self) -> dict:
        """p50, p90, p99 and the maximum in ms (a bin's middle; nothing when no frame was recognised)."""
        if not self.n:
            return {}
        cumulative = np.cumsum(self.counts)
        out = {}
        for p in (50, 90, 99):
            b = int(np.searchsorted(cumulative, math.ceil(p / 100 * self.n)))
            out[f"latency_p{p}_ms"] = round(min((b + 0.5) * self.BIN, self.max) * 1000, 3)
        out["latency_max_ms"] = round(self.max * 1000, 3)
        return out


def _warm_up(model, motion: str | None, has_distance: bool) -> None:
    """One frame through a scratch recogniser before the first real one: numba's kernels load (from its
    cache) at their first call, and the first frame's latency is then a frame's (300 ms less)."""
    width, height = model.conf.size
    scratch = OnlineRecogniser(model, motion, has_distance)
    scratch.step(describe([np.zeros((height, width, 3), np.uint8)], model.conf)[0], 0, 0.0 if has_distance else None)


def _seen_traverse(playback: Playback, seen: list[int], times: list[int]) -> TraverseInfo:
    """The traverse of the frames recognised (dropped ones left out), as score_arrays reads it."""
    idx = np.asarray(seen, np.int64)
    t = playback.traverse
    if t is None:
        return TraverseInfo(Path(str(playback.source)), str(playback.source), "", np.asarray(times, np.int64),
                            None, None, None, playback.image_topic, source_index=idx)
    source = np.arange(len(t.times)) if t.source_index is None else np.asarray(t.source_index)
    return dataclasses.replace(t, times=t.times[idx], distances=None if t.distances is None else t.distances[idx],
                               positions=None if t.positions is None else t.positions[idx], source_index=source[idx],
                               log_times=None if t.log_times is None else t.log_times[idx])
