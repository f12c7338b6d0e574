"""Decoding one message's fields that mcaplace reads beside images: a GPS fix or a pose (`position`), a
message's own time (`header_stamp`), for Foxglove's protobuf and JSON messages and ROS 2's CDR, whose
decoder (`ros2_decoder`, once per channel: `cdr_decoder`) is made from the channel's message definition."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.records import Channel, Schema
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from mcaplace.errors import McaplaceError
from mcaplace.io.schemas import FOXGLOVE_TYPES, LocationFix, PoseInFrame


def position(schema, channel, message, decoder):
    """((lat, lon) or (x, y, z), frame id) from one GPS or pose message; None when it holds no fix."""
    name = schema.name if schema else ""
    if name == "foxglove.LocationFix" and channel.message_encoding == "protobuf":
        fix = LocationFix.FromString(message.data)
        ok = np.isfinite(fix.latitude) and np.isfinite(fix.longitude)
        return ((fix.latitude, fix.longitude), fix.frame_id) if ok else None
    if name == "foxglove.PoseInFrame" and channel.message_encoding == "protobuf":
        msg = PoseInFrame.FromString(message.data)
        p = msg.pose.position
        return (p.x, p.y, p.z), msg.frame_id
    if channel.message_encoding == "json":
        obj = json.loads(message.data)
        if "latitude" in obj:
            return (obj["latitude"], obj["longitude"]), obj.get("frame_id", "")
        p = obj.get("pose", {}).get("position", {})
        return (p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0)), obj.get("frame_id", "")
    if decoder is None:
        return None
    msg = decoder(message.data)
    frame_id = msg.header.frame_id
    if name == "sensor_msgs/msg/NavSatFix":
        return None if msg.status.status < 0 else ((msg.latitude, msg.longitude), frame_id)
    pose = msg.pose.pose if name == "nav_msgs/msg/Odometry" else msg.pose
    return (pose.position.x, pose.position.y, pose.position.z), frame_id


def ros2_decoder(path: Path, channel: Channel, schema: Schema | None):
    """The CDR decoder of a ROS 2 channel; a message definition that is missing or cannot be parsed is bad
    input. (A factory per channel: the library's factory caches decoders by schema id, which files share.)"""
    if schema is None:
        raise McaplaceError(path, f"{channel.topic}: a ROS 2 (cdr) channel without a message definition (schema)")
    try:
        return Ros2DecoderFactory().decoder_for("cdr", schema)
    except RecursionError:
        problem = "nested too deeply"
    except Exception as exc:  # noqa: BLE001 - the parser raises many kinds on a garbled definition
        problem = f"{type(exc).__name__}: {exc}"
    raise McaplaceError(path, f"{channel.topic}: the ROS 2 message definition of {schema.name[:80]!r} cannot be "
                              f"read ({problem[:200]})")


def cdr_decoder(decoders: dict, path: Path, channel: Channel, schema: Schema | None):
    """The ROS 2 decoder of a CDR channel, made once per channel and kept in `decoders` (by channel id);
    None for a channel of another encoding."""
    if channel.id not in decoders:
        decoders[channel.id] = ros2_decoder(path, channel, schema) if channel.message_encoding == "cdr" else None
    return decoders[channel.id]


def header_stamp(path: Path, schema, channel, message, decoders: dict) -> int | None:
    """A message's own time: header.stamp (ROS 2), or the `timestamp` of Foxglove messages; None if none."""
    name = schema.name if schema else ""
    try:
        if channel.message_encoding == "protobuf" and name in FOXGLOVE_TYPES:
            ts = FOXGLOVE_TYPES[name].FromString(message.data).timestamp
            return ts.seconds * 1_000_000_000 + ts.nanos
        if channel.message_encoding == "json":
            ts = json.loads(message.data).get("timestamp") or {}
            return int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0)) if ts else None
        if channel.message_encoding == "cdr" and schema is not None:
            stamp = cdr_decoder(decoders, path, channel, schema)(message.data).header.stamp
            return stamp.sec * 1_000_000_000 + stamp.nanosec
    except (AttributeError, ValueError, TypeError, KeyError, McapError, DecodeError):
        return None
    return None
