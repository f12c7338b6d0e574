"""A recording as the method's traverse: frames, times, positions (`frames`) and descriptors, computed in
chunks and cached beside it (`cache`), or made elsewhere and read from tables and channels (`given`).
`load_traverse` holds all of a recording's descriptors in memory (what training needs); matching streams
them chunk by chunk (`descriptor_chunks`)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mcaplace.errors import McaplaceError
from mcaplace.featureconf import FeaturesConf
from mcaplace.traverse.cache import CHUNK, descriptor_chunks
from mcaplace.traverse.frames import Traverse, TraverseInfo, open_traverse
from mcaplace.traverse.given import channel_descriptors, given_descriptors, table_descriptors

__all__ = ["CHUNK", "Traverse", "TraverseInfo", "channel_descriptors", "descriptor_chunks", "given_descriptors",
           "load_traverse", "open_traverse", "table_descriptors"]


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
