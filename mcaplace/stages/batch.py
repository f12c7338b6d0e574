"""`mcaplace batch`: many recordings of several routes as one Dask task graph, on this machine or a cluster.

The manifest (mcaplace.batch.manifest) names routes; the graph (mcaplace.batch.graph) converts what is not
MCAP, trains one model per route, matches every query and evaluates, every output named by a content hash
of its inputs and options, so a rerun skips what is done and redoes what changed; outputs are written
atomically, so an interrupted batch loses nothing finished. It runs in waves on the cluster
(mcaplace.batch.cluster); a failing recording fails only its own tasks (mcaplace.stages.batch_tasks); the
summary (mcaplace.batch.summary) says which and why.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from mcaplace import options as O
from mcaplace.batch.cluster import close, client_for, run
from mcaplace.batch.graph import plan_routes
from mcaplace.batch.manifest import load_manifest
from mcaplace.batch.summary import SummaryWriter, format_summary
from mcaplace.errors import McaplaceError
from mcaplace.io import store
from mcaplace.stages.batch_tasks import FUNCTIONS, remove, seconds_file

logger = logging.getLogger(__name__)
__all__ = ["main", "format_summary"]  # the command line prints the table


def _outside_inputs(out_dir: Path, inputs: list[Path]) -> None:
    """The output folder may neither lie in an input folder (a reference folder of images would meet the
    batch's files next time) nor hold an input (a rerun would replace it); links are followed."""
    from mcaplace.io.atomic import is_inside

    for path in inputs:
        if path.is_dir() and is_inside(out_dir, path):
            raise McaplaceError(out_dir, f"the output folder is inside the input folder {path}: choose another")
        if is_inside(path, out_dir):
            raise McaplaceError(out_dir, f"the output folder holds the input {path}: choose another")


def _removed_first(groups):
    """--overwrite: each route's outputs (all inside the output folder) removed as the route is planned, so
    that everything is recomputed."""
    for group in groups:
        for t in group:
            target = t["args"][1] if t["fn"] == "convert" else t["args"][0]
            remove(seconds_file(target))
            remove(target)
        yield group


def main(manifest: str | os.PathLike, out_dir: str | os.PathLike,
         opts: O.BatchOptions | None = None) -> SummaryWriter:
    """Run the manifest into `out_dir` (a folder, or a store's URL such as s3://bucket/prefix); the summary
    (its counts and the rows the printed table shows; every row is in summary.parquet)."""
    opts = opts or O.BatchOptions()
    # Every local path handed to a worker is absolute (the manifest's inputs are resolved as it is read):
    # workers started in another folder would resolve a relative one against their own (every query was
    # "cancelled" on a real cluster, its lease not found).
    out_dir = str(out_dir) if store.is_url(out_dir) else Path(out_dir).absolute()
    routes = load_manifest(manifest)
    if not store.is_url(out_dir):
        if out_dir.exists() and not out_dir.is_dir():
            raise McaplaceError(out_dir, "output exists and is not a folder")
        _outside_inputs(out_dir, [Path(manifest)] + [p for r in routes for p in r.local_inputs()])
        out_dir.mkdir(parents=True, exist_ok=True)
    groups = plan_routes(routes, out_dir)
    if opts.overwrite:
        groups = _removed_first(groups)
    total = sum(len(r.queries) for r in routes)
    # The lease first: a store that refuses (credentials, endpoint, bucket) is said before a cluster starts.
    lease = store.join(str(out_dir), f".batch-{os.getpid()}-{time.time_ns()}.lease")
    store.write_text(lease, str(manifest))
    try:
        client, cluster = client_for(opts)
    except BaseException:
        store.remove(lease)
        raise
    started = time.perf_counter()
    summary = SummaryWriter(out_dir)
    try:
        for row in run(client, groups, total, opts, lease, FUNCTIONS):
            summary.add(row)
    except BaseException:
        store.remove(lease)  # tasks still running remove what they write from now on
        summary.close()  # what finished is in the summary
        raise
    finally:
        store.remove(lease)
        close(client, cluster)
    summary.close()
    logger.info("batch finished in %.1f s: %d queries, %d done before", time.perf_counter() - started,
                summary.queries, summary.done_before)
    return summary
