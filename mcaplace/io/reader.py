"""Reading recordings: channels, frames in log-time order, metadata, attachments, distance travelled.

Any MCAP file is accepted. A file whose summary is missing (truncated while recording) is read linearly up
to the damage, with a warning saying how much was read; damage inside an indexed file is an error.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from mcaplace.errors import McaplaceError, one_line
from mcaplace.io.chunks import ChunkError, ChunkLimitError, check_claim, chunk_records
from mcaplace.io.images import IMAGE_SCHEMAS, ImageDecodeError, decode_image_message
from mcaplace.io.messages import header_stamp, position, ros2_decoder
from mcaplace.io.names import RECORDING_META, natural_key
from mcaplace.tracks import haversine_path, interpolate_distance, path_length

logger = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
ODOMETER_TOPIC = "/mcaplace/odometer"
GPS_SCHEMAS = {"foxglove.LocationFix", "sensor_msgs/msg/NavSatFix"}
POSE_SCHEMAS = {"foxglove.PoseInFrame", "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"}
_REORDER_WINDOW = 4096  # messages held back to restore log-time order when reading without an index
MAX_TIME_NS = 2**63 - 1  # the latest time mcaplace holds: int64 nanoseconds since 1970 (the year 2262)


@dataclass
class Frame:
    """One camera frame: its index in the traverse, log time (ns), decoded image and stored bytes."""

    index: int
    log_time: int
    image: np.ndarray
    data: bytes | None = None  # compressed bytes as stored (JPEG/PNG), None for raw images
    format: str | None = None


@dataclass
class ChannelInfo:
    id: int
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    message_count: int | None
    metadata: dict


class McapFile:
    """One MCAP file's records (what a Recording holds): channels, messages in log-time order, metadata,
    attachments. Every method may raise McaplaceError."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise McaplaceError(self.path, "no such file")
        if self.path.is_dir():
            raise McaplaceError(self.path, "is a folder, not an MCAP file")
        self.size = self.path.stat().st_size
        self._file = open(self.path, "rb")
        if self._file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            self._file.close()
            raise McaplaceError(self.path, "not an MCAP file (bad magic bytes)")
        self._file.seek(0)
        # No record can be larger than the file: bounds what a corrupt length field can make us allocate.
        self._limit = max(self.size, 1024)
        self.summary = None
        self.truncated: str | None = None
        try:
            self._seeking = SeekingReader(self._file, record_size_limit=self._limit)
            self.summary = self._seeking.get_summary()
        except Exception:  # noqa: BLE001 - any failure here means the end of the file is damaged
            self.summary = None
        self.indexed = self.summary is not None and len(self.summary.chunk_indexes) > 0
        if self.indexed:
            # A chunk is decompressed whole: one that claims more than a recording's chunks ever hold is a
            # bomb (32 KB of zstd can claim a gigabyte), refused before it is read.
            try:  # from the index, before any work: the same check as each chunk's when it is read
                check_claim(max(c.uncompressed_size for c in self.summary.chunk_indexes))
            except ChunkLimitError as exc:
                self._file.close()
                raise McaplaceError(self.path, str(exc)) from None
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] | None = None
        self._linear_attachments: list[Attachment] | None = None
        self._linear_metadata: list[Metadata] | None = None
        if self.summary is not None:
            self._schemas = dict(self.summary.schemas)
            self._channels = dict(self.summary.channels)
            if self.summary.statistics is not None:
                self._counts = dict(self.summary.statistics.channel_message_counts)
        if self.summary is None or not self._channels:
            try:
                self._scan()
            except BaseException:  # a bomb or a signal while scanning: the file is not left open
                self._file.close()
                raise

    # -- context manager -------------------------------------------------------------------------------
    def close(self) -> None:
        self._file.close()

    # -- linear reading (no index) ---------------------------------------------------------------------
    def _linear_records(self) -> Iterator:
        """Every record from the start, stopping at the first damage with a warning (once). Schemas and
        channels are learnt on the way."""
        self._file.seek(0)
        # Chunks are read here, within limits and one record at a time (mcaplace.io.chunks), not by the library.
        reader = StreamReader(self._file, record_size_limit=self._limit, emit_chunks=True)
        messages = 0
        try:
            for outer in reader.records:
                for record in chunk_records(outer) if isinstance(outer, Chunk) else (outer,):
                    if isinstance(record, Message):
                        messages += 1
                    elif isinstance(record, Schema):
                        self._schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self._channels[record.id] = record
                    yield record
        except ChunkLimitError as exc:  # not damage: a file made to exhaust memory
            raise McaplaceError(self.path, str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - damaged bytes: keep what was read
            position = self._file.tell()
            note = (f"damaged or truncated at about byte {position} of {self.size}; "
                    f"read {messages} messages before it ({type(exc).__name__})")
            if self.truncated is None:
                logger.warning("%s: %s", self.path, note)
            self.truncated = note

    def _scan(self) -> None:
        """Without a usable summary: learn channels, counts, attachments and metadata in one pass."""
        counts: dict[int, int] = {}
        attachments, metadata = [], []
        for record in self._linear_records():
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            elif isinstance(record, Attachment):
                attachments.append(record)
            elif isinstance(record, Metadata):
                metadata.append(record)
        self._counts = counts
        self._linear_attachments, self._linear_metadata = attachments, metadata

    # -- channels --------------------------------------------------------------------------------------
    def channels(self) -> list[ChannelInfo]:
        out = []
        for cid, ch in sorted(self._channels.items()):
            schema = self._schemas.get(ch.schema_id)
            out.append(ChannelInfo(cid, ch.topic, schema.name if schema else "", schema.encoding if schema else "",
                                   ch.message_encoding, None if self._counts is None else self._counts.get(cid, 0),
                                   dict(ch.metadata)))
        return out

    # -- messages --------------------------------------------------------------------------------------
    def iter_messages(self, topics: list[str] | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) in log-time order."""
        wanted = None if topics is None else set(topics)
        if self.indexed:
            count = 0
            try:
                for item in self._indexed_messages(wanted):
                    count += 1
                    yield item
            except McaplaceError:
                raise
            except ChunkError as exc:
                raise McaplaceError(self.path, f"{exc} (after {count} messages)") from None
            except Exception as exc:  # noqa: BLE001
                raise McaplaceError(self.path, f"corrupt data after {count} messages ({type(exc).__name__}: {exc})") from None
            # Fewer messages than the index counts (a chunk left out by a damaged index): the index's
            # own statistics tell.
            if self._counts is not None:
                expected = sum(n for cid, n in self._counts.items() if cid in self._channels and
                               (wanted is None or self._channels[cid].topic in wanted))
                if count < expected:
                    raise McaplaceError(self.path, f"damaged: {count} of the {expected} messages its index lists "
                                                   "could be read (a chunk cannot be decoded)")
            return
        heap: list = []
        order = 0
        for record in self._linear_records():
            if isinstance(record, Message):
                channel = self._channels.get(record.channel_id)
                if channel is None or (wanted is not None and channel.topic not in wanted):
                    continue
                heapq.heappush(heap, (record.log_time, order, record))
                order += 1
                if len(heap) > _REORDER_WINDOW:
                    yield self._item(heapq.heappop(heap)[2])
        while heap:
            yield self._item(heapq.heappop(heap)[2])

    def _indexed_messages(self, wanted: set[str] | None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Messages in log-time order through the chunk index, as the library's SeekingReader merges them
        (chunks opened in order of their first message time; ties in file order), each chunk read by
        mcaplace.io.chunks."""
        ids = None if wanted is None else {cid for cid, c in self._channels.items() if c.topic in wanted}
        heap = [(ci.message_start_time, 0, ci.chunk_start_offset, 0, ci) for ci in self.summary.chunk_indexes
                if ids is None or not ci.message_index_offsets or ids & ci.message_index_offsets.keys()]
        heapq.heapify(heap)
        while heap:
            _, kind, offset, _, item = heapq.heappop(heap)
            if kind == 1:
                yield self._item(item)
                continue
            self._file.seek(item.chunk_start_offset + 1 + 8)  # past the record's opcode and length
            chunk = Chunk.read(ReadDataStream(self._file))
            for i, record in enumerate(chunk_records(chunk)):
                if isinstance(record, Message) and record.channel_id in self._channels and (
                        ids is None or record.channel_id in ids):
                    heapq.heappush(heap, (record.log_time, 1, offset, i, record))

    def _item(self, message: Message):
        channel = self._channels[message.channel_id]
        return self._schemas.get(channel.schema_id), channel, message

    # -- metadata and attachments ----------------------------------------------------------------------
    def metadata(self) -> dict[str, dict[str, str]]:
        if self._linear_metadata is not None:
            records = self._linear_metadata
        else:
            try:
                records = list(self._seeking.iter_metadata())
            except Exception as exc:  # noqa: BLE001
                raise McaplaceError(self.path, f"cannot read metadata ({type(exc).__name__}: {exc})") from None
        return {m.name: dict(m.metadata) for m in records}

    def attachments(self) -> list[Attachment]:
        if self._linear_attachments is not None:
            return list(self._linear_attachments)
        try:
            return list(self._seeking.iter_attachments())
        except Exception as exc:  # noqa: BLE001
            raise McaplaceError(self.path, f"cannot read attachments ({type(exc).__name__}: {exc})") from None

    def header(self) -> tuple[str, str]:
        """(library, profile) of the file's header."""
        try:
            h = self._seeking.get_header()
            return h.library, h.profile
        except Exception:  # noqa: BLE001 - a damaged header still lets the rest be listed
            return "", ""

    def time_range(self) -> tuple[int, int] | None:
        if self.summary is not None and self.summary.statistics is not None and self.summary.statistics.message_count:
            return self.summary.statistics.message_start_time, self.summary.statistics.message_end_time
        times = [m.log_time for _, _, m in self.iter_messages()]
        return (min(times), max(times)) if times else None

MAX_BAG_METADATA = 16 << 20  # bytes of a bag's metadata.yaml: rosbag2 writes kilobytes


def _listed_splits(listed: Path) -> list[str]:
    """The split files a bag's metadata.yaml lists (`rosbag2_bagfile_information.relative_file_paths`),
    read with a YAML parser (safe: plain values only); [] where it lists none."""
    import yaml

    if listed.stat().st_size > MAX_BAG_METADATA:
        raise McaplaceError(listed, f"is larger than a bag's metadata ({MAX_BAG_METADATA >> 20} MiB)")
    try:
        info = yaml.safe_load(listed.read_text(encoding="utf-8", errors="replace"))
    except (yaml.YAMLError, RecursionError) as exc:
        raise McaplaceError(listed, f"is not YAML ({one_line(str(exc))[:160]})") from None
    info = info.get("rosbag2_bagfile_information", info) if isinstance(info, dict) else None
    names = info.get("relative_file_paths") if isinstance(info, dict) else None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        return []
    return names


def bag_splits(folder: Path) -> list[Path] | None:
    """The split files of a ROS 2 bag folder (`ros2 bag record -s mcap`: metadata.yaml and .mcap splits),
    in order: as metadata.yaml lists them, else in natural name order; None if the folder is not a bag."""
    listed = folder / "metadata.yaml"
    files = sorted(p for p in folder.glob("*.mcap") if p.is_file())
    if listed.is_file():
        names = _listed_splits(listed)
        if names:
            missing = [n for n in names if not (folder / n).is_file()]
            if missing:
                raise McaplaceError(folder, f"split {missing[0]} listed in metadata.yaml is missing "
                                            f"({len(missing)} of {len(names)} splits missing)")
            return [folder / n for n in names]
    if not files:
        return None
    return sorted(files, key=lambda p: natural_key(p.name))


class BagFolder:
    """A ROS 2 bag folder's records (what a Recording holds): its splits in order, each an McapFile,
    channels merged by topic, messages in log-time order across splits (a damaged split is read up to its
    damage, with a warning that names it)."""

    def __init__(self, path: Path, splits: list[Path]):
        self.path, self.splits = path, splits
        self.parts: list[McapFile] = []
        try:
            for split in splits:
                self.parts.append(McapFile(split))
        except BaseException:
            self.close()
            raise
        self.size = sum(p.size for p in self.parts)
        damaged = [f"{p.path.name}: {p.truncated}" for p in self.parts if p.truncated]
        self.truncated = "; ".join(damaged) or None
        self.indexed = all(p.indexed for p in self.parts)

    def close(self) -> None:
        for p in self.parts:
            p.close()

    def channels(self) -> list[ChannelInfo]:
        merged: dict[str, ChannelInfo] = {}
        for part in self.parts:
            for c in part.channels():
                if c.topic in merged:
                    if merged[c.topic].message_count is not None and c.message_count is not None:
                        merged[c.topic].message_count += c.message_count
                else:
                    merged[c.topic] = ChannelInfo(len(merged) + 1, c.topic, c.schema_name, c.schema_encoding,
                                                  c.message_encoding, c.message_count, c.metadata)
        return list(merged.values())

    def iter_messages(self, topics: list[str] | None = None):
        streams = [p.iter_messages(topics) for p in self.parts]
        # Splits follow each other in time; merged by log time, so that an overlap keeps the order too.
        yield from heapq.merge(*streams, key=lambda item: item[2].log_time)

    def metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        for p in self.parts:
            out.update(p.metadata())
        return out

    def attachments(self) -> list[Attachment]:
        return [a for p in self.parts for a in p.attachments()]

    def header(self) -> tuple[str, str]:
        return self.parts[0].header()

    def time_range(self) -> tuple[int, int] | None:
        spans = [s for s in (p.time_range() for p in self.parts) if s]
        return (min(s[0] for s in spans), max(s[1] for s in spans)) if spans else None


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
            if channel.id not in decoders:
                decoders[channel.id] = (ros2_decoder(self.path, channel, schema)
                                        if schema and channel.message_encoding == "cdr" else None)
            try:
                image, data, fmt = decode_image_message(name, channel.message_encoding, message.data, decoders[channel.id])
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
            if ch.id not in decoders and ch.message_encoding == "cdr":
                decoders[ch.id] = ros2_decoder(self.path, ch, schema)
            with self.decoding(ch.topic, m):
                found = position(schema, ch, m, decoders.get(ch.id))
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
