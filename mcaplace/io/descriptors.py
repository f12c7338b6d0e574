"""Descriptors carried by a channel of a recording: one message per frame, made by a node or a script
that describes each image (NetVLAD, CosPlace, DINOv2, ...).

A message holds the descriptor as an array of numbers, and may hold its own time:
- JSON: a list of numbers (`{"descriptor": [...], "timestamp": {"sec": .., "nsec": ..}}`; or `time_ns`, or a
  ROS-style `header.stamp`);
- ROS 2 (CDR): any message with a number array, e.g. `std_msgs/msg/Float32MultiArray` (`data`), or a message
  of one's own with a `std_msgs/Header header`;
- protobuf: any message with a repeated number field, and optionally a google.protobuf.Timestamp `timestamp`.
The array is the field named by the user, else the message's only array of numbers.
"""

from __future__ import annotations

import json
import numbers
from dataclasses import dataclass

import numpy as np

from mcaplace.errors import McaplaceError


@dataclass
class DescriptorChannel:
    log_times: np.ndarray        # (M,) int64: when each message was recorded
    stamps: np.ndarray | None    # (M,) int64: the messages' own times, None when they have none
    values: np.ndarray           # (M, D) float32
    field: str                   # the field the descriptors were read from


def read_descriptor_channel(rec, topic: str, field: str | None = None) -> DescriptorChannel:
    """Every descriptor message of `topic` in log-time order (`rec`: an open mcaplace Recording)."""
    if topic not in rec.topics():
        raise McaplaceError(rec.path, f"no descriptor topic {topic!r} (topics: {', '.join(rec.topics()) or 'none'})")
    decoders: dict = {}
    log_times: list[int] = []
    stamps: list[int | None] = []
    rows: list[list[float]] = []
    chosen = field
    for schema, channel, message in rec.iter_messages([topic]):
        where = f"{topic} message at log time {message.log_time}"
        with rec.decoding(topic, message):
            fields, stamp = _fields(rec.path, schema, channel, message.data, decoders)
        if chosen is None:
            if not fields:
                raise McaplaceError(rec.path, f"{where}: holds no array of numbers ({schema.name if schema else 'no schema'}"
                                              f", {channel.message_encoding}): not a descriptor channel")
            if len(fields) > 1:
                raise McaplaceError(rec.path, f"{where}: has {len(fields)} arrays of numbers ({', '.join(fields)}); "
                                              "name the descriptor with --descriptor-column")
            chosen = next(iter(fields))
        if chosen not in fields:
            raise McaplaceError(rec.path, f"{where}: no array of numbers {chosen!r} "
                                          f"(arrays: {', '.join(fields) or 'none'})")
        row = fields[chosen]
        if rows and len(row) != len(rows[0]):
            raise McaplaceError(rec.path, f"{where}: a descriptor of length {len(row)}, the first was {len(rows[0])}")
        log_times.append(message.log_time)
        stamps.append(stamp)
        rows.append(row)
    if not rows:
        raise McaplaceError(rec.path, f"no messages on the descriptor topic {topic}")
    with np.errstate(over="ignore"):  # a value beyond float32 becomes infinite, refused just below
        values = np.asarray(rows, np.float32)
    if values.shape[1] < 1 or not np.all(np.isfinite(values)):
        raise McaplaceError(rec.path, f"{topic}: descriptors are empty or hold NaN, infinite values or values "
                                      f"beyond {np.finfo(np.float32).max:.1e}")
    own = None if any(s is None for s in stamps) else np.asarray(stamps, np.int64)
    return DescriptorChannel(np.asarray(log_times, np.int64), own, values, chosen or "")  # (the first message chose)


def _numbers(value) -> bool:
    """An array of numbers (bytes are not: a uint8[] field is usually an image or a blob)."""
    if isinstance(value, np.ndarray):
        return value.ndim == 1 and value.dtype.kind in "iuf" and len(value) > 0
    return (isinstance(value, (list, tuple)) and len(value) > 0
            and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value))


def _fields(path, schema, channel, data: bytes, decoders: dict) -> tuple[dict, int | None]:
    """The message's arrays of numbers by field name, and its own time in ns (or None)."""
    encoding = channel.message_encoding
    if encoding == "json":
        obj = json.loads(data)
        if not isinstance(obj, dict):
            raise ValueError("a JSON message must be an object")
        arrays = {k: v for k, v in obj.items() if _numbers(v)}
        return arrays, _json_stamp(obj)
    if encoding == "cdr":
        from mcaplace.io.messages import cdr_decoder

        msg = cdr_decoder(decoders, path, channel, schema)(data)  # (refused without a message definition)
        arrays = {k: getattr(msg, k) for k in getattr(msg, "__slots__", ()) if _numbers(getattr(msg, k))}
        stamp = getattr(getattr(msg, "header", None), "stamp", None)
        return arrays, None if stamp is None else stamp.sec * 1_000_000_000 + stamp.nanosec
    if encoding == "protobuf":
        if schema is None:
            raise ValueError("a protobuf channel without its schema cannot be decoded")
        if channel.id not in decoders:
            decoders[channel.id] = _protobuf_class(schema)
        msg = decoders[channel.id].FromString(data)
        arrays = {f.name: list(getattr(msg, f.name)) for f in msg.DESCRIPTOR.fields
                  if _repeated(f) and f.cpp_type in _PROTO_NUMBERS and len(getattr(msg, f.name))}
        ts = msg.DESCRIPTOR.fields_by_name.get("timestamp")
        stamped = ts is not None and ts.message_type is not None and ts.message_type.full_name == "google.protobuf.Timestamp"
        return arrays, (msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos) if stamped else None
    raise ValueError(f"unsupported message encoding {encoding!r} (JSON, ROS 2 CDR and protobuf are read)")


def _json_stamp(obj: dict) -> int | None:
    if isinstance(obj.get("time_ns"), int):
        return obj["time_ns"]
    ts = obj.get("timestamp") or (obj.get("header") or {}).get("stamp")
    if isinstance(ts, dict):
        return int(ts.get("sec") or 0) * 1_000_000_000 + int(ts.get("nsec", ts.get("nanosec")) or 0)
    return None


_PROTO_NUMBERS = {1, 2, 3, 4, 5, 6}  # CPPTYPE_INT32, INT64, UINT32, UINT64, DOUBLE, FLOAT


def _repeated(f) -> bool:
    is_repeated = getattr(f, "is_repeated", None)
    return bool(is_repeated) if is_repeated is not None else f.label == f.LABEL_REPEATED


def _protobuf_class(schema):
    """The message class of a protobuf channel, built from its schema (a serialised FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = list(descriptor_pb2.FileDescriptorSet.FromString(schema.data).file)
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()
    while files:  # dependencies first, in whatever order the set lists them
        ready = [f for f in files if all(d in added for d in f.dependency)]
        if not ready:
            raise ValueError(f"schema {schema.name}: unresolved imports {sorted({d for f in files for d in f.dependency} - added)}")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            files.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
