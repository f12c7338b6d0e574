"""A traverse's descriptors, computed in chunks and cached beside the recording (`descriptor_chunks`).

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
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa

from mcaplace.errors import McaplaceError
from mcaplace.featureconf import FeaturesConf
from mcaplace.features import describe
from mcaplace.io import atomic_output, open_recording
from mcaplace.io.utf8 import text
from mcaplace.progress import progress
from mcaplace.resources import cache_root
from mcaplace.traverse.frames import TraverseInfo

logger = logging.getLogger(__name__)

CHUNK = 256  # frames described at once: bounds the memory of decoded images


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
