"""Writing recordings: Foxglove protobuf channels, mcaplace JSON channels, raw copies, attachments."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import AbstractSet, Iterator

from mcap.writer import CompressionType, Writer
from google.protobuf.message import Message as ProtoMessage

from mcaplace._version import __version__
from mcaplace.io.reader import Recording
from mcaplace.io.schemas import json_schema, protobuf_schema_data
from mcaplace.io.utf8 import text

LIBRARY = f"mcaplace {__version__}"


def dumps(obj) -> bytes:
    """Canonical JSON: the same object always gives the same bytes (determinism of match messages)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def serialise(message) -> bytes:
    """A message's bytes as written: a protobuf message (deterministic), raw bytes, or JSON (canonical)."""
    if isinstance(message, ProtoMessage):
        return message.SerializeToString(deterministic=True)
    if isinstance(message, (bytes, bytearray)):
        return bytes(message)
    return dumps(message)


class RecordingWriter:
    """An MCAP file being written. Call `close()` (or use `with`) to write the summary and index."""

    def __init__(self, path: str | os.PathLike, compression: str = "zstd", profile: str = ""):
        self.path = Path(path)
        self._file = open(self.path, "wb")
        # Small chunks: a recording cut short (crash, full disk) loses at most one chunk of messages.
        self._writer = Writer(self._file, chunk_size=256 * 1024, compression=CompressionType[compression.upper()])
        # The input's profile (e.g. "ros2") is kept, so that the file still replays with its tools.
        self._writer.start(profile=profile, library=LIBRARY)
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._channel_ids: dict[str, int] = {}
        self._closed = False

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self._file.close()

    def close(self) -> None:
        if not self._closed:
            self._writer.finish()
            self._file.close()
            self._closed = True

    # -- channels --------------------------------------------------------------------------------------
    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        if key not in self._schema_ids:
            self._schema_ids[key] = self._writer.register_schema(name=name, encoding=encoding, data=data)
        return self._schema_ids[key]

    def _channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict | None) -> str:
        if topic in self._channel_ids:
            raise ValueError(f"channel {topic} registered twice")
        self._channel_ids[topic] = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=schema_id,
            metadata={k: str(v) for k, v in (metadata or {}).items()})
        return topic

    def protobuf_channel(self, topic: str, cls: type[ProtoMessage], metadata: dict | None = None) -> str:
        sid = self._schema(cls.DESCRIPTOR.full_name, "protobuf", protobuf_schema_data(cls))  # type: ignore[arg-type]  # (classes hash)
        return self._channel(topic, "protobuf", sid, metadata)

    def json_channel(self, topic: str, schema_name: str, metadata: dict | None = None) -> str:
        schema = json_schema(schema_name)
        sid = self._schema(schema_name, "jsonschema", dumps(schema))
        meta = {"schema_version": schema.get("x-mcaplace-version", 1), **(metadata or {})}
        return self._channel(topic, "json", sid, meta)

    # -- messages --------------------------------------------------------------------------------------
    def write(self, topic: str, log_time: int, message, publish_time: int | None = None, sequence: int = 0) -> None:
        """Write a protobuf message, a JSON-able dict, or raw bytes on a registered channel."""
        self._writer.add_message(channel_id=self._channel_ids[topic], log_time=int(log_time), data=serialise(message),
                                 publish_time=int(log_time if publish_time is None else publish_time),
                                 sequence=sequence)

    @property
    def topics(self) -> set[str]:
        """The topics registered so far."""
        return set(self._channel_ids)

    def copy_channels(self, recording: Recording, exclude: AbstractSet[str] = frozenset(),
                      rename: dict[str, str] | None = None, merge: Iterator | None = None) -> int:
        """Copy every channel of `recording` except `exclude` unchanged: raw bytes, same times; a channel
        named in `rename` is copied under its new topic. `merge` yields (topic, log time, message) in time
        order, for registered channels: they are written between the copied messages, each after the
        copied ones of its time, so that the file stays in log-time order (as `Interleave` does).

        MCAP has no append, so adding outputs to a recording means writing a new one that holds it.
        """
        rename = rename or {}
        copied = 0
        merge = iter(merge if merge is not None else ())
        pending = next(merge, None)
        topics = [c.topic for c in recording.channels() if c.topic not in exclude]
        for schema, channel, message in (recording.iter_messages(topics) if topics else ()):
            while pending is not None and pending[1] < message.log_time:
                self.write(*pending)
                pending = next(merge, None)
            self.copy_message(schema, channel, message, rename.get(channel.topic, channel.topic))
            copied += 1
        while pending is not None:
            self.write(*pending)
            pending = next(merge, None)
        return copied

    def copy_message(self, schema, channel, message, topic: str | None = None) -> None:
        """One message of another recording, unchanged (its channel registered as it is there, once)."""
        topic = topic or channel.topic
        if topic not in self._channel_ids:
            sid = self._schema(schema.name, schema.encoding, schema.data) if schema else 0
            self._channel(topic, channel.message_encoding, sid, dict(channel.metadata))
        self._writer.add_message(channel_id=self._channel_ids[topic], log_time=message.log_time,
                                 data=message.data, publish_time=message.publish_time, sequence=message.sequence)

    def copy_records(self, recording: Recording, skip_metadata: AbstractSet[str] = frozenset()) -> None:
        """Copy attachments and metadata records of `recording` (except metadata named in `skip_metadata`)."""
        for a in recording.attachments():
            self._writer.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name,
                                        media_type=a.media_type, data=a.data)
        for name, data in recording.metadata().items():
            if name not in skip_metadata:
                self._writer.add_metadata(name, data)

    # -- attachments and metadata ----------------------------------------------------------------------
    def attach(self, name: str, media_type: str, data: bytes, log_time: int = 0) -> None:
        self._writer.add_attachment(create_time=0, log_time=int(log_time), name=text(name), media_type=media_type,
                                    data=data)

    def add_metadata(self, name: str, data: dict) -> None:
        self._writer.add_metadata(text(name), {text(str(k)): text(str(v)) for k, v in data.items()})



class Interleave:
    """A recording's messages copied as they come (`copy`) with new items (`add`: topic, log time,
    message) between them, each after the copied messages of its time: the order `copy_channels(merge=)`
    gives, for a recording that is played rather than read whole (`mcaplace live`)."""

    def __init__(self, out: RecordingWriter):
        self.out = out
        self.pending: list[tuple] = []

    def copy(self, schema, channel, message) -> None:
        self._flush(message.log_time)
        self.out.copy_message(schema, channel, message)

    def add(self, items) -> None:
        self.pending.extend(items)

    def _flush(self, before: int | None = None) -> None:
        keep = []
        for item in self.pending:
            if before is None or item[1] < before:
                self.out.write(*item)
            else:
                keep.append(item)
        self.pending = keep

    def close(self) -> None:
        self._flush()

