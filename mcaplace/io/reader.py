"""Reading recordings: a `Recording` holds the records of an MCAP file (io.mcapfile) or of a ROS 2 bag
folder (io.bag) and reads from them the method's view: frames in log-time order, their times by a clock,
the position track (GPS or poses) and the distance travelled.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Schema

from mcaplace.errors import McaplaceError
from mcaplace.io.bag import BagFolder, bag_splits
from mcaplace.io.images import IMAGE_SCHEMAS, ImageDecodeError, decode_image_message
from mcaplace.io.mcapfile import ChannelInfo, McapFile
from mcaplace.io.messages import cdr_decoder, header_stamp, position
from mcaplace.io.names import RECORDING_META
from mcaplace.tracks import haversine_path, interpolate_distance, path_length

logger = logging.getLogger(__name__)

ODOMETER_TOPIC = "/mcaplace/odometer"
GPS_SCHEMAS = {"foxglove.LocationFix", "sensor_msgs/msg/NavSatFix"}
POSE_SCHEMAS = {"foxglove.PoseInFrame", "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"}
MAX_TIME_NS = 2**63 - 1  # the latest time mcaplace holds: int64 nanoseconds since 1970 (the year 2262)


@dataclass
class Frame:
    """One camera frame: its index in the traverse, log time (ns), decoded image and stored bytes."""

    index: int
    log_time: int
    image: np.ndarray
    data: bytes | None = None  # compressed bytes as stored (JPEG/PNG), None for raw images
    format: str | None = None


class PositionTrack(NamedTuple):
    """A recording's GPS or pose channel, decoded: each fix's time (on the clock it was read by), its
    position ((lat, lon) for GPS, (x, y, z) for poses), the kind ("gps" or "pose"), the topic and the
    frame id of the poses."""

    times: np.ndarray
    positions: np.ndarray
    kind: str
    topic: str
    frame_id: str

    def at(self, frame_times: np.ndarray) -> np.ndarray:
        """The position at each frame time, interpolated."""
        t0 = self.times[0]
        t = (self.times - t0).astype(np.float64)
        return np.stack([np.interp((frame_times - t0).astype(np.float64), t, self.positions[:, c])
                         for c in range(self.positions.shape[1])], axis=1)

    def travelled(self, frame_times: np.ndarray) -> np.ndarray:
        """The distance travelled (m) at each frame time, along the fixes."""
        xy = self.positions
        cumulative = haversine_path(xy[:, 0], xy[:, 1]) if self.kind == "gps" else path_length(xy)
        return interpolate_distance(self.times, cumulative, frame_times)


class Recording:
    """An MCAP file or a ROS 2 bag folder (`source`: an McapFile or a BagFolder), read as one: its topics,
    the camera's frames, each message's time on a clock, positions and distance travelled. Every variation
    is an argument (`clock`: "log", when a message was recorded, or "header", its own stamp; `gps_topic`,
    `pose_topic`: which channel gives positions), never a mode. Use as a context manager; every method may
    raise McaplaceError."""

    def __init__(self, source: McapFile | BagFolder):
        self.source = source
        self.path = source.path
        self.skipped_frames = 0  # frames the last iter_frames / iter_playback with skip_bad left out
        self._tracks: dict[tuple, PositionTrack | None] = {}  # decoded once per clock and channel

    # -- what the source has --------------------------------------------------------------------------
    size = property(lambda self: self.source.size)
    truncated = property(lambda self: self.source.truncated)  # what was read of a damaged file, or None
    indexed = property(lambda self: self.source.indexed)

    def close(self) -> None:
        self.source.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def channels(self) -> list[ChannelInfo]:
        return self.source.channels()

    def channel_records(self) -> list[tuple[Schema | None, Channel]]:
        return self.source.channel_records()

    def iter_messages(self, topics: list[str] | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) in log-time order."""
        return self.source.iter_messages(topics)

    def metadata(self) -> dict[str, dict[str, str]]:
        return self.source.metadata()

    def attachments(self) -> list[Attachment]:
        return self.source.attachments()

    def header(self) -> tuple[str, str]:
        """(library, profile) of the file's header."""
        return self.source.header()

    def time_range(self) -> tuple[int, int] | None:
        return self.source.time_range()

    # -- topics ------------------------------------------------------------------------------------------
    def topics(self) -> list[str]:
        return [c.topic for c in self.channels()]

    def schema_of(self, topic: str) -> str | None:
        for c in self.channels():
            if c.topic == topic:
                return c.schema_name
        return None

    def image_topic(self, topic: str | None = None) -> str:
        """The camera topic: `topic` if given, else the one mcaplace's `convert` wrote (its metadata says
        which), else the only image channel (mcaplace's own derived images under /mcaplace/ are not
        candidates when a camera channel exists)."""
        images = [c for c in self.channels() if c.schema_name in IMAGE_SCHEMAS]
        if topic is not None:
            if topic not in self.topics():
                raise McaplaceError(self.path, f"no topic {topic!r} (topics: {', '.join(self.topics()) or 'none'})")
            if topic not in [c.topic for c in images]:
                raise McaplaceError(self.path, f"topic {topic!r} is not an image topic ({self.schema_of(topic)})")
            return topic
        names = sorted({c.topic for c in images})
        converted = self.metadata().get(RECORDING_META, {}).get("image_topic") if names else None
        if converted in names:
            return converted
        camera = [t for t in names if not t.startswith("/mcaplace/")]
        if len(camera) == 1:
            return camera[0]
        if not names and self.truncated and not self.channels():
            raise McaplaceError(self.path, f"damaged before any message could be read ({self.truncated})")
        if not names:
            raise McaplaceError(self.path, "no image topic (supported: " + ", ".join(sorted(IMAGE_SCHEMAS)) + ")")
        raise McaplaceError(self.path, f"several image topics ({', '.join(names)}); choose one with --topic")

    # -- times on a clock --------------------------------------------------------------------------------
    def _time_of(self, clock: str, schema, channel, message, decoders: dict) -> int:
        if clock == "log":
            return message.log_time
        stamp = header_stamp(self.path, schema, channel, message, decoders)
        if stamp is None:
            raise McaplaceError(self.path, f"{channel.topic} has no header stamp (--time header); use --time log")
        return stamp

    def message_times(self, topic: str, clock: str = "log") -> np.ndarray:
        """The times of a topic's messages on `clock`, in log-time order."""
        return self.frame_times(topic, clock)[1]

    def frame_times(self, topic: str, clock: str = "log") -> tuple[np.ndarray, np.ndarray]:
        """(log times, times on `clock`) of a topic's messages, read in one pass (a camera topic's messages
        are most of a recording's bytes)."""
        decoders: dict = {}
        pairs = [(m.log_time, self._time_of(clock, s, c, m, decoders)) for s, c, m in self.iter_messages([topic])]
        late = next((t for pair in pairs for t in pair if t > MAX_TIME_NS), None)
        if late is not None:  # MCAP's times are unsigned 64-bit; mcaplace's (and numpy's datetime) signed
            raise McaplaceError(self.path, f"{topic}: a time of {late} ns lies outside 1970 to 2262 (2^63 ns)")
        log, times = (np.array(column, dtype=np.int64) for column in zip(*pairs)) if pairs else \
            (np.zeros(0, np.int64), np.zeros(0, np.int64))
        if clock == "header" and np.any(np.diff(times) <= 0):
            raise McaplaceError(self.path, f"{topic}: header stamps do not increase in log-time order")
        return log, times

    def iter_frames(self, topic: str | None = None, skip_bad: bool = False, clock: str = "log") -> Iterator[Frame]:
        """Decoded frames of the image topic in log-time order, timed on `clock`; a bad frame fails, or is
        skipped and counted in `self.skipped_frames` with `skip_bad`."""
        for _, _, _, frame in self.iter_playback(topic, skip_bad, every_channel=False, clock=clock):
            if frame is not None:
                yield frame

    def iter_playback(self, topic: str | None = None, skip_bad: bool = False, every_channel: bool = True,
                      clock: str = "log") -> Iterator[tuple]:
        """(schema, channel, message, frame) of every message in log-time order, `frame` the decoded Frame
        of a message of the image topic (as iter_frames gives it), else None."""
        topic = self.image_topic(topic)
        self.skipped_frames = 0
        decoders: dict[int, object] = {}  # one ROS 2 decoder a channel, for its images and their stamps
        index = 0
        topics = [c.topic for c in self.channels()] if every_channel else [topic]
        for schema, channel, message in self.iter_messages(topics):
            if channel.topic != topic:
                yield schema, channel, message, None
                continue
            name = schema.name if schema else ""
            decoder = cdr_decoder(decoders, self.path, channel, schema) if schema else None
            try:
                image, data, fmt = decode_image_message(name, channel.message_encoding, message.data, decoder)
            except RecursionError:
                raise McaplaceError(self.path, f"{topic} message at log time {message.log_time}: nested too deeply "
                                               "to be an image message") from None
            except (ImageDecodeError, ValueError, TypeError, AttributeError, McapError, IndexError) as exc:
                if skip_bad:
                    self.skipped_frames += 1
                    yield schema, channel, message, None
                    continue
                raise McaplaceError(self.path, f"{topic} message at log time {message.log_time}: {exc}") from None
            yield schema, channel, message, Frame(index, self._time_of(clock, schema, channel, message, decoders), image, data, fmt)
            index += 1

    @contextlib.contextmanager
    def decoding(self, topic: str, message: Message):
        """A message that cannot be decoded (damaged bytes, a field missing) is an error naming it."""
        try:
            yield
        except McaplaceError:
            raise
        except Exception as exc:  # noqa: BLE001 - whatever a decoder raises on damaged bytes
            raise McaplaceError(self.path, f"{topic} message at log time {message.log_time} cannot be decoded "
                                           f"({type(exc).__name__}: {exc})") from None

    # -- positions and distance travelled ------------------------------------------------------------
    def _track_channels(self, gps_topic: str | None, pose_topic: str | None) -> Iterator[tuple[ChannelInfo, str]]:
        """The channels positions may come from, in order, with their kind: `gps_topic` or `pose_topic`
        (checked to be one), else every GPS channel, then every pose channel."""
        for topic, schemas, what in ((gps_topic, GPS_SCHEMAS, "GPS"), (pose_topic, POSE_SCHEMAS, "odometry")):
            if topic is not None and self.schema_of(topic) not in schemas:
                found = [c.topic for c in self.channels() if c.schema_name in schemas]
                raise McaplaceError(self.path, f"no {what} topic {topic!r} ({what} topics: {', '.join(found) or 'none'})")
        chosen = gps_topic or pose_topic
        for schemas, kind in ((GPS_SCHEMAS, "gps"), (POSE_SCHEMAS, "pose")):
            for channel in self.channels():
                if channel.schema_name in schemas and (chosen is None or channel.topic == chosen):
                    yield channel, kind

    def track_channel(self, gps_topic: str | None = None, pose_topic: str | None = None) -> ChannelInfo | None:
        """The channel positions come from: `gps_topic` or `pose_topic` (checked to be one), else the first
        GPS channel, else the first pose channel; None if there is none."""
        return next((channel for channel, _ in self._track_channels(gps_topic, pose_topic)), None)

    def track(self, clock: str = "log", gps_topic: str | None = None,
              pose_topic: str | None = None) -> PositionTrack | None:
        """The fixes of the first of those channels that holds any (`track_channel`'s, unless it holds
        none), timed on `clock`, decoded once for each; None where there is none."""
        key = (clock, gps_topic, pose_topic)
        if key not in self._tracks:
            self._tracks[key] = next(filter(None, (self._decode_track(channel, kind, clock) for channel, kind
                                                   in self._track_channels(gps_topic, pose_topic))), None)
        return self._tracks[key]

    def _decode_track(self, channel: ChannelInfo, kind: str, clock: str) -> PositionTrack | None:
        t, xy, frame_id = [], [], ""
        decoders: dict = {}  # one ROS 2 decoder a channel, for its fixes and their stamps
        for schema, ch, m in self.iter_messages([channel.topic]):
            decoder = cdr_decoder(decoders, self.path, ch, schema)
            with self.decoding(ch.topic, m):
                found = position(schema, ch, m, decoder)
            if found is not None:
                t.append(self._time_of(clock, schema, ch, m, decoders))
                xy.append(found[0])
                frame_id = frame_id or found[1]
        if not t:
            return None
        return PositionTrack(np.asarray(t, np.int64), np.asarray(xy, np.float64), kind, channel.topic, frame_id)

    def distances(self, frame_times: np.ndarray, clock: str = "log", gps_topic: str | None = None,
                  pose_topic: str | None = None) -> tuple[np.ndarray, str] | None:
        """Distance travelled (m) at each frame time, and its source; None when the recording has none.

        Read from /mcaplace/odometer (written by `convert`) when present and no channel is chosen, else
        along the track (`track(clock, gps_topic, pose_topic)`), interpolated in time.
        """
        if ODOMETER_TOPIC in self.topics() and not (gps_topic or pose_topic):
            t, d = [], []
            for _, _, m in self.iter_messages([ODOMETER_TOPIC]):
                with self.decoding(ODOMETER_TOPIC, m):
                    d.append(float(json.loads(m.data)["distance_m"]))
                t.append(m.log_time)
            return interpolate_distance(np.asarray(t, np.int64), np.asarray(d), frame_times), "odometer"
        track = self.track(clock, gps_topic, pose_topic)
        if track is None:
            return None
        return track.travelled(frame_times), f"{track.kind}:{track.topic}"


def open_recording(path: str | os.PathLike) -> Recording:
    """An MCAP file, or a ROS 2 bag folder of MCAP splits, as one Recording."""
    path = Path(path)
    if path.is_dir():
        splits = bag_splits(path)
        if splits is None:
            raise McaplaceError(path, "is a folder without MCAP files (not a ROS 2 bag); a folder of images or a "
                                      "video is converted first (mcaplace convert FOLDER -o FILE.mcap), or give it "
                                      "to mcaplace run, which converts what is not MCAP")
        return Recording(BagFolder(path, splits))
    return Recording(McapFile(path))
