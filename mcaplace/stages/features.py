"""Per-frame descriptors of a recording, computed in chunks and cached beside it.

Cache: `<recording>.<descriptor key>.features.arrow` (Arrow IPC) beside the recording, or under
$MCAPLACE_CACHE (default ~/.cache/mcaplace) where that folder is not writable. The descriptor key hashes
the preprocessing and descriptor configuration; the file records the recording's content hash and is
recomputed when either changes. Training several scale ladders on one recording describes it once.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from mcaplace.errors import McaplaceError
from mcaplace.features import describe, descriptor_key
from mcaplace.io import atomic_output, open_recording
from mcaplace.progress import progress

logger = logging.getLogger("mcaplace")
CHUNK = 256  # frames described at once: bounds the memory of decoded images


@dataclass
class Traverse:
    """One recording as the algorithms see it: frame times, distance travelled, descriptors."""

    path: Path
    name: str
    content_hash: str
    times: np.ndarray                # (N,) int64 ns
    distances: np.ndarray | None     # (N,) metres from the first frame, None when the recording has none
    positions: np.ndarray | None     # (N, 2) lat/lon or (N, 3) x/y/z at each frame, None when none
    position_kind: str | None        # "gps" or "pose"
    descriptors: np.ndarray          # (N, D) float32, before PCA
    image_topic: str


def content_hash(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _cache_paths(path: Path, key: str, digest: str) -> list[Path]:
    beside = path.with_name(f"{path.name}.{key}.features.arrow")
    home = Path(os.environ.get("MCAPLACE_CACHE", Path.home() / ".cache" / "mcaplace"))
    return [beside, home / f"{digest}.{key}.features.arrow"]


def _read_cache(candidates: list[Path], digest: str, key: str):
    for cache in candidates:
        if not cache.is_file():
            continue
        try:
            with pa.memory_map(str(cache)) as source:
                table = pa.ipc.open_file(source).read_all()
            meta = table.schema.metadata or {}
            if meta.get(b"recording_hash", b"").decode() != digest or meta.get(b"descriptor_key", b"").decode() != key:
                continue
            times = table.column("log_time").to_numpy()
            flat = table.column("descriptor").combine_chunks()
            dim = flat.type.list_size
            desc = flat.flatten().to_numpy().reshape(-1, dim).astype(np.float32)
            return times, desc
        except (pa.ArrowException, OSError, KeyError, ValueError):
            logger.warning("%s: unreadable feature cache, recomputing", cache)
    return None


def _write_cache(candidates: list[Path], digest: str, key: str, conf: dict, times, desc) -> None:
    dim = desc.shape[1]
    table = pa.table({"log_time": pa.array(times, pa.int64()),
                      "descriptor": pa.FixedSizeListArray.from_arrays(pa.array(desc.reshape(-1), pa.float32()), dim)})
    table = table.replace_schema_metadata({"recording_hash": digest, "descriptor_key": key,
                                           "conf": json.dumps(conf, sort_keys=True)})
    for cache in candidates:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            with atomic_output(cache, overwrite=True) as tmp, pa.OSFile(str(tmp), "wb") as sink:
                with pa.ipc.new_file(sink, table.schema) as writer:
                    writer.write_table(table)
            return
        except (OSError, McaplaceError):
            continue
    logger.warning("no writable place for the feature cache of %s", candidates[0])


def load_traverse(path: str | os.PathLike, conf: dict, topic: str | None = None, cache: bool = True,
                  skip_bad: bool = False) -> Traverse:
    """Read a recording's frame times and distances, and its descriptors (from the cache when valid)."""
    path = Path(path)
    with open_recording(path) as rec:
        topic = rec.image_topic(topic)
        meta = rec.metadata().get("mcaplace.recording", {})
        name = meta.get("name") or path.stem
        digest = content_hash(path)
        key = descriptor_key(conf)
        candidates = _cache_paths(path, key, digest)
        cached = _read_cache(candidates, digest, key) if cache else None
        if cached is not None:
            times, desc = cached
        else:
            times_list, chunks, images = [], [], []
            frames = rec.iter_frames(topic, skip_bad=skip_bad)
            for frame in progress(frames, desc=f"features {path.name}", total=_count(rec, topic)):
                images.append(frame.image)
                times_list.append(frame.log_time)
                if len(images) == CHUNK:
                    chunks.append(describe(images, conf))
                    images = []
            if images:
                chunks.append(describe(images, conf))
            if not chunks:
                raise McaplaceError(path, f"no frames on {topic}")
            times, desc = np.asarray(times_list, np.int64), np.concatenate(chunks)
            if cache:
                _write_cache(candidates, digest, key, conf, times, desc)
        found = rec.distances(times)
        where = rec.positions(times)
    if np.any(np.diff(times) < 0):  # iter_messages returns log-time order; a cache must agree
        raise McaplaceError(path, "frame times are not in order")
    return Traverse(path, name, digest, times, None if found is None else found[0],
                    None if where is None else where[0], None if where is None else where[1], desc, topic)


def _count(rec, topic: str) -> int | None:
    for c in rec.channels():
        if c.topic == topic:
            return c.message_count
    return None
