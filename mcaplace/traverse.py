"""Per-frame descriptors of a recording, computed in chunks and cached beside it; or descriptors made
elsewhere, read from a table (`table_descriptors`) or from a channel of the recording (`channel_descriptors`).

Cache: `<recording>.<descriptor key>.features.arrow` (Arrow IPC, one record batch per chunk) beside the
recording, or in the user cache folder (`resources.cache_root`) where that folder is not writable, or in
`cache_dir` when one is given (batch keeps its caches in its output folder). The
descriptor key hashes the preprocessing and descriptor configuration; the file records the recording's
content hash and is recomputed when either changes. Training several scale ladders on one recording
describes it once. Raw-pixel descriptors are stored as their uint8 pixels (exactly, a quarter the size).
Descriptors are produced chunk by chunk, so that matching a long recording needs memory for one chunk.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa

from mcaplace.errors import McaplaceError
from mcaplace.featureconf import FeaturesConf
from mcaplace.features import describe
from mcaplace.io import atomic_output, open_recording, source_frames
from mcaplace.outputs.channels import panel_image
from mcaplace.io.descriptors import read_descriptor_channel
from mcaplace.io.digest import content_hash
from mcaplace.io.images import decode_image_bytes, encode_image
from mcaplace.io.names import MODEL_META, RECORDING_META
from mcaplace.io.utf8 import text
from mcaplace.progress import progress
from mcaplace.resources import cache_root

logger = logging.getLogger(__name__)
CHUNK = 256  # frames described at once: bounds the memory of decoded images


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


def _cache_paths(path: Path, key: str, digest: str, cache_dir: Path | None = None) -> list[Path]:
    if cache_dir is not None:
        return [Path(cache_dir) / f"{digest}.{key}.features.arrow"]
    beside = path.with_name(f"{path.name}.{key}.features.arrow")
    return [beside, cache_root() / f"{digest}.{key}.features.arrow"]


def _stored(conf: FeaturesConf) -> tuple[pa.DataType, float]:
    """How descriptors are stored: raw pixels as uint8 (value * 255, exact), others as float32."""
    return (pa.uint8(), 255.0) if conf.descriptor == "raw" else (pa.float32(), 1.0)


def _read_cache(candidates: list[Path], digest: str, key: str, conf: FeaturesConf) -> Iterator | None:
    for cache in candidates:
        if not cache.is_file():
            continue
        try:
            # Read batch by batch from the file (not memory-mapped: mapped pages would stay resident and the
            # memory of a long match would grow with the recording).
            reader = pa.ipc.open_file(pa.OSFile(text(str(cache)), "rb"))
            meta = reader.schema.metadata or {}
            if meta.get(b"recording_hash", b"").decode() != digest or meta.get(b"descriptor_key", b"").decode() != key:
                continue
        except (pa.ArrowException, OSError):
            logger.warning("%s: unreadable feature cache, recomputing", cache)
            continue
        return _cache_batches(reader, cache, _stored(conf)[1])
    return None


def _cache_batches(reader, cache: Path, scale: float):
    for i in range(reader.num_record_batches):
        try:
            batch = reader.get_batch(i)
            times = batch.column(0).to_numpy()
            flat = batch.column(1)
            desc = flat.flatten().to_numpy().reshape(len(batch), flat.type.list_size).astype(np.float32)
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise McaplaceError(cache, f"damaged feature cache ({exc}); delete it to recompute") from None
        yield times, desc / np.float32(scale) if scale != 1.0 else desc


def _cache_target(candidates: list[Path]) -> Path | None:
    """The first cache place whose folder can be written."""
    for cache in candidates:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(cache.parent, os.W_OK):
            return cache
    logger.warning("no writable place for the feature cache of %s", candidates[0])
    return None


class _CacheFile:
    """Writes descriptor chunks as Arrow record batches as they come."""

    def __init__(self, path: Path, digest: str, key: str, conf: FeaturesConf):
        self.dtype, self.scale = _stored(conf)
        self.meta = {"recording_hash": digest, "descriptor_key": key}
        self.sink = pa.OSFile(text(str(path)), "wb")
        self.writer = None

    def write(self, times: np.ndarray, desc: np.ndarray) -> None:
        values = np.round(desc * self.scale).astype(np.uint8) if self.scale != 1.0 else desc
        batch = pa.record_batch([pa.array(times, pa.int64()), pa.FixedSizeListArray.from_arrays(
            pa.array(values.reshape(-1), self.dtype), values.shape[1])], names=["log_time", "descriptor"])
        if self.writer is None:
            self.writer = pa.ipc.new_file(self.sink, batch.schema.with_metadata(self.meta))
        self.writer.write_batch(batch)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.sink.close()


def _batches(items, n: int):
    """Lists of n items (the last may be shorter); itertools.batched from Python 3.12."""
    items = iter(items)
    while batch := list(itertools.islice(items, n)):
        yield batch


def descriptor_chunks(info: TraverseInfo, conf: FeaturesConf, cache: bool = True, skip_bad: bool = False,
                      cache_dir: Path | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(log times, descriptors) chunk by chunk in frame order: from the cache when valid, else computed
    (and cached as they come), beside the recording or in `cache_dir`."""
    key = conf.key
    candidates = _cache_paths(info.path, key, info.content_hash, cache_dir)
    cached = _read_cache(candidates, info.content_hash, key, conf) if cache else None
    if cached is not None:
        yield from cached
        return
    target = _cache_target(candidates) if cache else None
    # An abandoned or failed pass leaves no cache: the temporary file is removed with the context. A cache
    # that cannot be written (a full disk) is given up with a warning: the descriptors are still made.
    try:
        with (atomic_output(target, overwrite=True) if target else contextlib.nullcontext()) as tmp, \
                open_recording(info.path) as rec:
            store = _CacheFile(tmp, info.content_hash, key, conf) if tmp else None
            frames = progress(rec.iter_frames(info.image_topic, skip_bad=skip_bad),
                              desc=f"features {info.path.name}", total=len(info.times))
            for batch in _batches(frames, CHUNK):
                chunk = (np.asarray([f.log_time for f in batch], np.int64), describe([f.image for f in batch], conf))
                store = _cached(store, chunk, target)
                yield chunk
            if store is None and target is not None:
                raise _NoCache
            if store:
                try:
                    store.close()
                except OSError as exc:
                    logger.warning("%s: cannot write the feature cache (%s); going on without it", target, exc)
                    raise _NoCache from None
    except _NoCache:
        pass


class _NoCache(Exception):
    """The feature cache was given up (its temporary file is removed on the way out)."""


def _cached(store: "_CacheFile | None", chunk, target: Path | None) -> "_CacheFile | None":
    """Write a chunk to the cache; on a file system error warn once and go on without the cache."""
    if store is None:
        return None
    try:
        store.write(*chunk)
        return store
    except OSError as exc:
        logger.warning("%s: cannot write the feature cache (%s); going on without it", target, exc)
        with contextlib.suppress(OSError):
            store.sink.close()
        return None


def load_traverse(path: str | os.PathLike, conf: FeaturesConf, topic: str | None = None, cache: bool = True,
                  skip_bad: bool = False, cache_dir: Path | None = None, clock: str | None = None,
                  gps_topic: str | None = None, odometry_topic: str | None = None) -> Traverse:
    """A recording with all its descriptors in memory (what training needs)."""
    info = open_traverse(path, topic, clock, gps_topic, odometry_topic)
    # Filled chunk by chunk: the chunks and their concatenation are never in memory together.
    times, desc, filled = np.empty(len(info.times), np.int64), None, 0  # times: log times, the cache's key
    for t, d in descriptor_chunks(info, conf, cache, skip_bad, cache_dir):
        if desc is None:
            desc = np.empty((len(info.times), d.shape[1]), np.float32)
        if filled + len(d) > len(desc):
            raise McaplaceError(info.path, f"more frames than the {len(desc)} its index lists (damaged)")
        times[filled:filled + len(t)], desc[filled:filled + len(d)] = t, d
        filled += len(d)
    if desc is None:
        raise McaplaceError(info.path, f"no frame of {info.image_topic} could be read")
    times, desc = times[:filled], desc[:filled]
    if not np.array_equal(times, info.log_times):
        keep = np.isin(info.log_times, times)  # frames skipped as unreadable
        info.times, info.log_times = info.times[keep], info.log_times[keep]
        info.distances = None if info.distances is None else info.distances[keep]
        info.positions = None if info.positions is None else info.positions[keep]
        info.source_index = info.source_index[keep]
    return Traverse(**vars(info), descriptors=desc)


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


class ReferenceFrames:
    """The reference frames the match image shows (`wanted`: every recognised place; None: every frame, for
    a live run), read once and kept compressed (as stored where that is small, else as a JPEG at the
    panel's height): memory is kilobytes a place."""

    def __init__(self, path: Path, expected_hash: str, image_topic: str | None, wanted: set[int] | None = None,
                 what: str = "the recording this model was trained on"):
        if content_hash(path) != expected_hash:
            raise McaplaceError(path, f"is not {what} (content hash differs)")
        self._bytes: dict[int, bytes] = {}
        with open_recording(path) as rec:
            for frame in rec.iter_frames(image_topic):
                if wanted is None or frame.index in wanted:
                    small = frame.data is not None and len(frame.data) <= 32 << 10
                    self._bytes[frame.index] = frame.data if small else encode_image(panel_image(frame.image), "jpeg", 90)

    @classmethod
    def of_model(cls, path: Path, model, wanted: set[int] | None = None) -> "ReferenceFrames":
        """The frames of a model's reference recording."""
        return cls(path, model.reference.content_hash, model.reference.image_topic, wanted)

    def encoded(self, index: int) -> tuple[bytes, str] | None:
        """A frame's stored bytes and their format (png or jpeg), or None."""
        data = self._bytes.get(index)
        return None if data is None else (data, "png" if data[:4] == b"\x89PNG" else "jpeg")

    def get(self, index: int) -> np.ndarray | None:
        data = self._bytes.get(index)
        return None if data is None else panel_image(decode_image_bytes(data))
