"""`mcaplace convert`: an image folder, a video or an MCAP recording -> an mcaplace recording.

Output channels: /camera/image/compressed (foxglove.CompressedImage), and with odometry or GPS:
/odom/pose (foxglove.PoseInFrame), /tf (foxglove.FrameTransform), /gps (foxglove.LocationFix) and
/mcaplace/odometer (mcaplace.Odometer, the distance travelled at every frame). Other channels of an MCAP
input are copied through unchanged. Memory does not grow with the length of the input.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from mcaplace._version import __version__
from mcaplace.errors import McaplaceError
from mcaplace.io import RecordingWriter, atomic_output, check_output, open_recording, public, source_frames
from mcaplace.io import foxglove as fg
from mcaplace.io.names import RECORDING_META
from mcaplace.io.reader import ODOMETER_TOPIC
from mcaplace.io.sources import (CAMERA_TOPIC, FrameClock, Track, camera_channel, content_start, folder_frames,
                                 mcap_frames, source_kind, video_frames)
from mcaplace.options import ConvertOptions
from mcaplace.progress import progress

logger = logging.getLogger(__name__)


def _kept_aside(recording, exclude: set[str], taken: set[str], source: Path) -> dict[str, str]:
    """Input channels named like a topic mcaplace writes are kept under /input/<topic>, never dropped."""
    renamed = {}
    for topic in sorted({c.topic for c in recording.channels()} - exclude):
        if topic in taken:
            new = "/input" + topic if topic.startswith("/") else "/input/" + topic
            while new in taken or new in renamed.values():
                new += "_"
            renamed[topic] = new
            logger.warning("%s: the input's channel %s is kept as %s (mcaplace writes %s)", source, topic, new, topic)
    return renamed


# -- the stage -------------------------------------------------------------------------------------------
def main(source: str | os.PathLike, output: str | os.PathLike, opts: ConvertOptions | None = None) -> dict:
    """Convert `source` to the MCAP recording `output`; returns the summary written as metadata."""
    opts = opts or ConvertOptions()
    source, output = Path(source), Path(output)
    kind = source_kind(source)
    if kind != "mcap" and (opts.time or opts.gps_topic or opts.odometry_topic):
        raise McaplaceError(source, "--time, --gps-topic and --odometry-topic apply to MCAP inputs")
    inputs = (source, opts.timestamps, opts.gps, opts.odometry)
    for table in inputs[1:]:  # a wrong input is said before anything about the output
        if table is not None and Path(table).is_dir():
            raise McaplaceError(table, "is a folder, not a CSV file")
    check_output(output, opts.overwrite, inputs)
    clock = FrameClock(kind, opts, None if opts.start_time or opts.timestamps else content_start(source, kind), source)
    tracks = [Track(k, p) for k, p in (("odometry", opts.odometry), ("gps", opts.gps)) if p is not None]
    stats = {"skipped": 0}
    recording = open_recording(source) if kind == "mcap" else None
    try:
        if recording is not None:
            image_topic = recording.image_topic(opts.topic)
            recording.track_channel(opts.gps_topic, opts.odometry_topic)  # (checked before any frame is read)
            frames = mcap_frames(recording, image_topic, opts, stats)
        else:
            frames = folder_frames(source, opts, stats) if kind == "folder" else video_frames(source, opts, stats)
            image_topic = None
        # A ROS 2 bag keeps its profile and every channel, its camera topic included, in its own encoding (so
        # that `ros2 bag play` still replays it); mcaplace's channels are added beside them.
        profile = recording.header()[1] if recording is not None else ""
        keep_source = profile == "ros2"
        with atomic_output(output, opts.overwrite, inputs=inputs) as tmp, RecordingWriter(tmp, profile=profile) as out:
            camera_channel(out)
            for track in tracks:
                track.register(out)
            if tracks:
                out.json_channel(ODOMETER_TOPIC, "mcaplace.Odometer")
            # Odometry is more precise over short distances than GPS: it wins when both are given.
            odometer = tracks[0] if tracks else None
            count, first_t, last_t, first_d, kept = 0, None, None, None, []
            for frame in progress(frames, desc=f"convert {source.name}"):
                t = clock.time_of(frame)
                out.write(CAMERA_TOPIC, t, fg.compressed_image(t, frame.data, frame.format))
                for track in tracks:
                    track.write_frame(out, frame.index, t)
                if odometer is not None:
                    d = odometer.distance_at(frame.index, t)
                    first_d = d if first_d is None else first_d
                    out.write(ODOMETER_TOPIC, t, {"frame_index": count, "distance_m": round(max(d - first_d, 0.0), 6),
                                                  "source": odometer.kind})
                first_t = t if first_t is None else first_t
                last_t = t
                kept.append(frame.index)
                count += 1
                if opts.max_frames is not None and count >= opts.max_frames:
                    break
            if count == 0:
                raise McaplaceError(source, "no frames to convert" + (f" ({stats['skipped']} skipped as bad)" if stats["skipped"] else ""))
            for track in tracks:
                track.write_timed(out, first_t, last_t)
            if recording is not None:
                exclude = set() if keep_source else {image_topic}
                out.copy_channels(recording, exclude=exclude, rename=_kept_aside(recording, exclude, out.topics, source))
                out.copy_records(recording, skip_metadata={RECORDING_META})
            duration = (last_t - first_t) / 1e9
            summary = {
                "source": str(public(source)), "source_kind": kind, "name": opts.name or source.stem,
                "frame_count": count, "rate_hz": round((count - 1) / duration, 6) if duration > 0 else 0.0,
                "start_time_ns": first_t, "end_time_ns": last_t, "time_source": clock.source,
                "image_topic": CAMERA_TOPIC,
                "source_image_topic": image_topic or "", "distance_source": odometer.kind if odometer else "",
                "skipped_frames": stats["skipped"], "every": opts.every, "tool": "mcaplace", "tool_version": __version__,
                # Each frame keeps its index in the source, skipped frames and --every counted (ground truth).
                "source_frames": source_frames.encode(kept),
                "time": opts.time or "log", "gps_topic": opts.gps_topic or "", "odometry_topic": opts.odometry_topic or "",
            }
            out.add_metadata(RECORDING_META, summary)
    finally:
        if recording is not None:
            recording.close()
    if stats["skipped"]:
        logger.warning("%s: skipped %d unreadable frame(s)", source, stats["skipped"])
    logger.info("wrote %s: %d frames, %.1f s", public(output), count, duration)
    return summary
