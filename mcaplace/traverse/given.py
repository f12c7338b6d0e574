"""Descriptors made elsewhere, one per frame of a traverse: read from a table (`table_descriptors`) or from
a channel of the recording (`channel_descriptors`)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pyarrow as pa

from mcaplace.errors import McaplaceError
from mcaplace.io import open_recording
from mcaplace.io.descriptors import read_descriptor_channel
from mcaplace.io.utf8 import text
from mcaplace.traverse.frames import TraverseInfo

logger = logging.getLogger(__name__)


def table_descriptors(info: TraverseInfo, path: Path, column: str | None = None) -> tuple[np.ndarray, str]:
    """Descriptors made elsewhere, one per frame of the recording: a Parquet or Arrow IPC table with a key
    column (frame_index: the frame's position in the recording; or time_ns: its log time) and one list or
    fixed-size-list column of numbers. Returns ((N, D) float32 in frame order, the column's name)."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise McaplaceError(path, "no such descriptor table")
    try:
        table = pq.read_table(text(str(path)))
    except (pa.ArrowException, OSError):
        try:
            with pa.OSFile(text(str(path)), "rb") as f:
                table = pa.ipc.open_file(f).read_all()
        except (pa.ArrowException, OSError):
            try:
                with pa.OSFile(text(str(path)), "rb") as f:
                    table = pa.ipc.open_stream(f).read_all()
            except (pa.ArrowException, OSError):
                raise McaplaceError(path, "not a Parquet or Arrow table") from None
    lists = [f.name for f in table.schema if pa.types.is_list(f.type) or pa.types.is_fixed_size_list(f.type)
             or pa.types.is_large_list(f.type)]
    if column is None:
        if len(lists) != 1:
            raise McaplaceError(path, f"needs one list column of descriptors, has {len(lists)} ({', '.join(lists)}); "
                                      "name it with --descriptor-column")
        column = lists[0]
    elif column not in lists:
        raise McaplaceError(path, f"no list column {column!r} (list columns: {', '.join(lists) or 'none'})")
    names = table.schema.names
    key = "frame_index" if "frame_index" in names else "time_ns" if "time_ns" in names else None
    if key is None:
        raise McaplaceError(path, "needs a key column frame_index or time_ns")
    try:
        values = table.column(column).combine_chunks()
        lengths = np.unique(values.value_lengths().to_numpy(zero_copy_only=False)) if not \
            pa.types.is_fixed_size_list(values.type) else np.array([values.type.list_size])
        if len(lengths) != 1 or lengths[0] < 1:
            raise McaplaceError(path, f"descriptors in {column!r} have different lengths ({lengths[:5].tolist()})")
        flat = values.flatten().to_numpy(zero_copy_only=False).astype(np.float32)
        desc = flat.reshape(len(table), int(lengths[0]))
        keys = table.column(key).to_numpy().astype(np.int64)
    except (pa.ArrowException, ValueError, TypeError) as exc:
        raise McaplaceError(path, f"unreadable descriptors ({exc})") from None
    if not np.all(np.isfinite(desc)):
        raise McaplaceError(path, "descriptors hold NaN or infinite values")
    wanted = np.arange(len(info.times)) if key == "frame_index" else info.times
    order = {int(k): i for i, k in enumerate(keys)}
    missing = [i for i, k in enumerate(wanted) if int(k) not in order]
    if missing:
        raise McaplaceError(path, f"{len(missing)} of {len(wanted)} frames of {info.path.name} have no row "
                                  f"(by {key}; the first: frame {missing[0]})")
    return np.ascontiguousarray(desc[[order[int(k)] for k in wanted]]), column


def channel_descriptors(info: TraverseInfo, topic: str, field: str | None = None) -> tuple[np.ndarray, str]:
    """Descriptors made elsewhere, from a channel of the recording (`mcaplace.io.descriptors`), one message
    per frame. A message belongs to its frame by the first rule that gives every frame one message:
    its own stamp equals the frame's (header stamp or log time: a node that copies the image's header);
    its log time equals the frame's (a script that writes them beside the images); or it is the one
    message logged between the frame and the next (a node that describes each frame as it comes).
    Returns ((N, D) float32 in frame order, the descriptors' name `topic:field`)."""
    with open_recording(info.path) as rec:
        found = read_descriptor_channel(rec, topic, field)
    log = info.log_times

    def image_stamps():  # a pass over the camera topic: read only when the frames' own times did not do
        if info.sources and info.sources.get("time") == "header":
            return None  # the frames' times are their stamps already
        try:
            with open_recording(info.path) as rec:
                return rec.message_times(info.image_topic, "header")
        except McaplaceError:
            return None  # images without header stamps: only their log times can be matched

    stamped = found.stamps is not None
    at_stamp = {int(s): j for j, s in enumerate(found.stamps)} if stamped else {}

    def by_stamp(keys):
        return None if keys is None else np.array([at_stamp.get(int(k), -1) for k in keys], np.int64)

    def by_log():
        where = {int(t): j for j, t in enumerate(found.log_times)}
        return np.array([where.get(int(t), -1) for t in log], np.int64)

    def next_message():
        following = np.append(log[1:], np.iinfo(np.int64).max)
        lo, hi = np.searchsorted(found.log_times, log, "left"), np.searchsorted(found.log_times, following, "left")
        return np.where(hi - lo == 1, lo, -1)

    own = [info.times] if np.array_equal(info.times, log) else [info.times, log]  # one key set on the log clock
    candidates = [("stamp", lambda keys=keys: by_stamp(keys)) for keys in own] if stamped else []
    candidates += [("stamp", lambda: by_stamp(image_stamps()))] if stamped else []
    candidates += [("log time", by_log), ("the next message", next_message)]
    rules = []
    for rule, make in candidates:
        index = make()
        if index is None:
            continue
        if np.all(index >= 0):
            logger.info("%s: descriptors from %s (%s), matched to the frames by %s", info.path.name, topic,
                        found.field, rule)
            return np.ascontiguousarray(found.values[index]), f"{topic}:{found.field}"
        rules.append((rule, index))
    rule, index = max(rules, key=lambda r: int(np.sum(r[1] >= 0)))
    missing = np.flatnonzero(index < 0)
    raise McaplaceError(info.path, f"{len(missing)} of {len(log)} frames have no descriptor message on {topic} "
                                   f"({len(found.values)} messages; matched at best by {rule}; the first frame "
                                   f"without: {missing[0]})")


def given_descriptors(info: TraverseInfo, opts, source: str | os.PathLike | None = None) -> tuple[np.ndarray, str]:
    """The descriptors made elsewhere that `opts` (a RecordingInput) names for the recording `source`: from
    its table (`--descriptors`, {stem} replaced by the source's name) or its channel (`--descriptor-topic`)."""
    if opts.descriptor_topic is not None:
        return channel_descriptors(info, opts.descriptor_topic, opts.descriptor_column)
    return table_descriptors(info, opts.descriptors_for(source or info.path), opts.descriptor_column)
