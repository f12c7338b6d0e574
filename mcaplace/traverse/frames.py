"""A recording as the method's traverse: its frames' times, distances and positions, read without decoding
an image (`open_traverse`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mcaplace.errors import McaplaceError
from mcaplace.io import open_recording, source_frames
from mcaplace.io.digest import content_hash
from mcaplace.io.names import MODEL_META, RECORDING_META


@dataclass
class TraverseInfo:
    """One recording as the algorithms see it, without its descriptors."""

    path: Path
    name: str
    content_hash: str
    times: np.ndarray                # (N,) int64 ns
    distances: np.ndarray | None     # (N,) metres from the first frame, None when the recording has none
    positions: np.ndarray | None     # (N, 2) lat/lon or (N, 3) x/y/z at each frame, None when none
    position_kind: str | None        # "gps" or "pose"
    image_topic: str
    position_frame: str = ""         # frame id of the poses ("" for GPS or none)
    log_times: np.ndarray | None = None  # (N,) when each frame was recorded (times follow --time)
    sources: dict | None = None      # the clock and the GPS / odometry topics chosen
    source_index: np.ndarray | None = None  # (N,) each frame's index in the recording's source (0..N-1: none)


@dataclass
class Traverse(TraverseInfo):
    descriptors: np.ndarray | None = None   # (N, D) float32, before PCA


def open_traverse(path: str | os.PathLike, topic: str | None = None, clock: str | None = None,
                  gps_topic: str | None = None, odometry_topic: str | None = None) -> TraverseInfo:
    """Frame times (by `clock`: log or header), distances and positions (from `gps_topic` or
    `odometry_topic`, else the first such channel) of a recording; no image is decoded."""
    path = Path(path)
    with open_recording(path) as rec:
        if MODEL_META in rec.metadata():  # said before its place images are taken for a camera
            raise McaplaceError(path, "is a model (mcaplace train wrote it), not a recording: give the recording "
                                      "of the traverse")
        topic = rec.image_topic(topic)
        converted = rec.metadata().get(RECORDING_META, {})  # the topics chosen at conversion, if any
        gps_topic = gps_topic or converted.get("gps_topic") or None
        odometry_topic = odometry_topic or converted.get("odometry_topic") or None
        clock = clock or converted.get("time") or "log"
        rec.track_channel(gps_topic, odometry_topic)  # (a topic that is not one fails before the frames are read)
        name = converted.get("name") or path.stem
        log_times, times = rec.frame_times(topic, clock)
        if len(times) == 0:
            raise McaplaceError(path, f"no frames on {topic}")
        if np.any(np.diff(times) <= 0):
            at = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
            raise McaplaceError(path, f"{topic}: frame {at} is not after frame {at - 1} ({times[at]} ns): frame times "
                                      "must increase (every frame at one time? `mcaplace convert` it with --fps)")
        found = rec.distances(times, clock, gps_topic, odometry_topic)
        track = rec.track(clock, gps_topic, odometry_topic)
        where = None if track is None else (track.at(times), track.kind)
        frame_id = track.frame_id if track is not None and track.kind == "pose" else ""
        sources = {"time": clock, "gps_topic": gps_topic or "", "odometry_topic": odometry_topic or "",
                   "distance_source": found[1] if found else ""}
    return TraverseInfo(path, name, content_hash(path), times, None if found is None else found[0],
                        None if where is None else where[0], None if where is None else where[1], topic, frame_id,
                        log_times, sources, source_frames.decode(converted.get("source_frames"), len(times)))
