"""Per-frame descriptors of a recording, computed in chunks and cached beside it.

Cache: `<recording>.<descriptor key>.features.arrow` (Arrow IPC, one record batch per chunk) beside the
recording, or under $MCAPLACE_CACHE (default ~/.cache/mcaplace) where that folder is not writable. The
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
from mcaplace.features import describe, descriptor_key
from mcaplace.io import atomic_output, open_recording
from mcaplace.io.digest import content_hash
from mcaplace.progress import progress
from mcaplace.resources import cache_root

logger = logging.getLogger("mcaplace")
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


@dataclass
class Traverse(TraverseInfo):
    descriptors: np.ndarray | None = None   # (N, D) float32, before PCA


def open_traverse(path: str | os.PathLike, topic: str | None = None) -> TraverseInfo:
    """Frame times, distances and positions of a recording (no image is decoded)."""
    path = Path(path)
    with open_recording(path) as rec:
        topic = rec.image_topic(topic)
        name = rec.metadata().get("mcaplace.recording", {}).get("name") or path.stem
        times = rec.message_times(topic)
        if len(times) == 0:
            raise McaplaceError(path, f"no frames on {topic}")
        found, where = rec.distances(times), rec.positions(times)
        frame_id = rec.position_frame
    return TraverseInfo(path, name, content_hash(path), times, None if found is None else found[0],
                        None if where is None else where[0], None if where is None else where[1], topic, frame_id)


def _cache_paths(path: Path, key: str, digest: str, cache_dir: Path | None = None) -> list[Path]:
    if cache_dir is not None:
        return [Path(cache_dir) / f"{digest}.{key}.features.arrow"]
    beside = path.with_name(f"{path.name}.{key}.features.arrow")
    return [beside, cache_root() / f"{digest}.{key}.features.arrow"]


def _stored(conf: dict) -> tuple[pa.DataType, float]:
    """How descriptors are stored: raw pixels as uint8 (value * 255, exact), others as float32."""
    return (pa.uint8(), 255.0) if conf["descriptor"] == "raw" else (pa.float32(), 1.0)


def _read_cache(candidates: list[Path], digest: str, key: str, conf: dict) -> Iterator | None:
    for cache in candidates:
        if not cache.is_file():
            continue
        try:
            # Read batch by batch from the file (not memory-mapped: mapped pages would stay resident and the
            # memory of a long match would grow with the recording).
            reader = pa.ipc.open_file(pa.OSFile(str(cache), "rb"))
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

    def __init__(self, path: Path, digest: str, key: str, conf: dict):
        self.dtype, self.scale = _stored(conf)
        self.meta = {"recording_hash": digest, "descriptor_key": key}
        self.sink = pa.OSFile(str(path), "wb")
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


def descriptor_chunks(info: TraverseInfo, conf: dict, cache: bool = True, skip_bad: bool = False,
                      cache_dir: Path | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(log times, descriptors) chunk by chunk in frame order: from the cache when valid, else computed
    (and cached as they come), beside the recording or in `cache_dir`."""
    key = descriptor_key(conf)
    candidates = _cache_paths(info.path, key, info.content_hash, cache_dir)
    cached = _read_cache(candidates, info.content_hash, key, conf) if cache else None
    if cached is not None:
        yield from cached
        return
    target = _cache_target(candidates) if cache else None
    # An abandoned or failed pass leaves no cache: the temporary file is removed with the context.
    with (atomic_output(target, overwrite=True) if target else contextlib.nullcontext()) as tmp, \
            open_recording(info.path) as rec:
        store = _CacheFile(tmp, info.content_hash, key, conf) if tmp else None
        frames = progress(rec.iter_frames(info.image_topic, skip_bad=skip_bad), desc=f"features {info.path.name}",
                          total=len(info.times))
        for batch in _batches(frames, CHUNK):
            chunk = (np.asarray([f.log_time for f in batch], np.int64), describe([f.image for f in batch], conf))
            if store:
                store.write(*chunk)
            yield chunk
        if store:
            store.close()


def load_traverse(path: str | os.PathLike, conf: dict, topic: str | None = None, cache: bool = True,
                  skip_bad: bool = False, cache_dir: Path | None = None) -> Traverse:
    """A recording with all its descriptors in memory (what training needs)."""
    info = open_traverse(path, topic)
    chunks = list(descriptor_chunks(info, conf, cache, skip_bad, cache_dir))
    times = np.concatenate([t for t, _ in chunks])
    desc = np.concatenate([d for _, d in chunks])
    if not np.array_equal(times, info.times):
        keep = np.isin(info.times, times)  # frames skipped as unreadable
        info.times = info.times[keep]
        info.distances = None if info.distances is None else info.distances[keep]
        info.positions = None if info.positions is None else info.positions[keep]
    return Traverse(**vars(info), descriptors=desc)
