"""The batch on a Dask cluster: a client of a local cluster or of a scheduler (every wait with a limit),
and the graph run in waves, so that the batch's own memory does not grow with the number of routes."""

from __future__ import annotations

import itertools
import logging
import time

from mcaplace import options as O
from mcaplace.batch.summary import row
from mcaplace.errors import McaplaceError
from mcaplace.parallel import cores

logger = logging.getLogger(__name__)

def client_for(opts: O.BatchOptions):
    """A client of the cluster the batch runs on, once at least one worker is there (or a clear error)."""
    import dask
    from distributed import Client, LocalCluster

    dask.config.set({"distributed.worker.daemon": False, "distributed.logging.distributed": "critical"})
    # The batch says what went wrong with the cluster in its own line; distributed's own reconnection
    # tracebacks would bury it.
    for name in ["distributed", *[n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]]:
        logging.getLogger(name).setLevel(logging.CRITICAL)
    wait = opts.worker_timeout
    cluster = None
    if opts.scheduler:
        client = _connect(opts.scheduler, wait)
    else:
        # A random port for the scheduler's web server: no dashboard is asked for, and a busy 8787 (another
        # cluster) must not make Dask warn. The workers' own logs are as quiet as the client's: a task's
        # failure comes back with its future and is said by the batch, and after Ctrl-C a worker whose
        # heartbeat finds the scheduler gone logged an ERROR with a traceback below the batch's one line.
        cluster = LocalCluster(n_workers=opts.workers or cores(), threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.CRITICAL)
        client = Client(cluster)
    try:
        client.wait_for_workers(1, timeout=wait)
    except (TimeoutError, OSError):
        close(client, cluster)
        raise McaplaceError("--scheduler" if opts.scheduler else None,
                            f"no Dask worker joined {opts.scheduler or 'the local cluster'} within {wait:g} s"
                            + (f" (start some with `dask worker {opts.scheduler}`)" if opts.scheduler else "")) from None
    return client, cluster


def _connect(address: str, wait: float):
    """A client of the scheduler at `address`, within `wait` seconds whatever answers there (something that
    accepts connections and never speaks would otherwise hold the handshake far longer)."""
    import threading

    from distributed import Client

    box: dict = {}

    def connect():
        try:
            box["client"] = Client(address, timeout=f"{wait}s")
        except Exception as exc:  # noqa: BLE001 - reported below as the scheduler's problem
            box["error"] = exc

    thread = threading.Thread(target=connect, name="mcaplace-connect", daemon=True)
    thread.start()
    thread.join(wait + 5)
    if "client" in box:
        return box["client"]
    why = type(box["error"]).__name__ if "error" in box else "no answer"
    raise McaplaceError("--scheduler", f"cannot reach the Dask scheduler at {address} within {wait:g} s ({why})")


def close(client, cluster) -> None:
    client.close(timeout=10)
    if cluster is not None:
        cluster.close(timeout=10)


ROUTES_PER_WORKER = 2  # routes in flight per worker: enough to keep every worker busy, few enough to stay small


def run(client, groups, total: int, opts: O.BatchOptions, lease: str, functions: dict):
    """The graph in waves, `functions` being each kind of task's function (run on the workers): a few
    routes at a time on the cluster (ROUTES_PER_WORKER per worker); a route's futures are released once its
    queries are evaluated, and the next route goes in. Yields each query's summary row as it finishes, so
    that memory does not grow with the number of routes. What a restarted scheduler forgot is submitted
    again (RESUBMISSIONS times at most). A cluster left without workers, or without its scheduler, for
    `worker_timeout` seconds is an error (exit 2), after the rows of what finished."""
    from distributed import as_completed

    from mcaplace.progress import work_bar

    waiting = iter(groups)          # each route's tasks, planned as they are taken
    submitted: dict[str, list] = {}  # route -> its tasks, while it runs (a lost route is submitted again)
    n_workers = len(client.scheduler_info().get("workers", {}))
    distribute = n_workers > 1
    limit = max(2, ROUTES_PER_WORKER * max(n_workers, 1))
    running: dict[str, dict] = {}   # route -> its futures, while any of its queries is not evaluated
    left: dict[str, int] = {}       # route -> queries not evaluated yet
    evaluations: dict = {}          # a query's evaluate future -> (route, task, attempt)
    yielded: dict[str, set] = {}    # route -> the queries whose rows are out
    attempts: dict[str, int] = {}   # route -> times submitted
    lost: set[str] = set()          # routes whose tasks the scheduler forgot (it restarted): to submit again
    done = as_completed()

    def submit(group: list[dict]) -> None:
        route = group[0]["route"]
        submitted[route] = group
        attempt = attempts[route] = attempts.get(route, 0) + 1
        out = yielded.setdefault(route, set())
        futures: dict = {}
        for t in group:
            deps = [futures[d] for d in t.get("deps", [])]
            if t["fn"] == "train":
                args = [deps[0], *t["args"], distribute]
            else:  # convert: its source; match: model, query, reference; evaluate: the matches
                args = [*deps, *t["args"]]
            # The key's first part is the task's kind, which Dask takes as its prefix: the scheduler learns
            # each kind's duration and keeps four prefixes, not four per route.
            key = (t["fn"], t["id"]) if attempt == 1 else (t["fn"], t["id"], attempt)
            futures[t["id"]] = client.submit(functions[t["fn"]], *args, key=key, pure=False, lease=str(lease))
            if t.get("summary") and t["id"] not in out:
                evaluations[futures[t["id"]]] = (route, t, attempt)
                done.add(futures[t["id"]])
        running[route], left[route] = futures, sum(1 for t in group if t.get("summary") and t["id"] not in out)

    def finish(route: str) -> None:
        """The route is done: its futures and tasks go, the next route comes in."""
        del running[route], left[route], submitted[route], yielded[route], attempts[route]
        group = next(waiting, None)
        if group is not None:
            submit(group)

    for group in itertools.islice(waiting, limit):
        submit(group)
    lost_since = None
    with work_bar("batch queries", total, "query") as bar:
        while not done.is_empty() or running:
            if lost and client.status == "running" and client.scheduler_info().get("workers"):
                # The scheduler came back (restarted): what it forgot goes in again; finished outputs are
                # skipped, so only the unfinished work is redone.
                for route in sorted(lost):
                    if attempts[route] <= RESUBMISSIONS:
                        submit(submitted[route])
                        continue
                    for t in submitted[route]:  # given up: its queries' rows say so
                        if t.get("summary") and t["id"] not in yielded[route]:
                            yield row(t, {"status": "failed", "seconds": None,
                                          "error": "the cluster lost its tasks each time it ran them"})
                            bar.update(1)
                    finish(route)
                lost.clear()
            finished = done.next_batch(block=False)
            if not finished:
                lost_since = _check_cluster(client, opts, lost_since, bar.n, total)
                time.sleep(0.2)
                continue
            lost_since = None
            for future in finished:
                route, t, attempt = evaluations.pop(future)
                if route not in attempts or attempt < attempts[route]:
                    continue  # of a submission the route has been given again since (or a finished route)
                result = _result_of(future)
                if result is None:  # forgotten, or its result went with its worker: again once it is back
                    lost.add(route)
                    continue
                yield row(t, result)
                yielded[route].add(t["id"])
                bar.update(1)
                left[route] -= 1
                if left[route] == 0:
                    finish(route)


RESUBMISSIONS = 3  # times a route's tasks are submitted again after the scheduler forgot them


def _result_of(future) -> dict | None:
    """A task's result; a task that never finished (its worker died each time, the scheduler gave it up) as
    a failed one; None where the cluster lost it: the scheduler forgot it (cancelled), or the result could
    not be fetched because the worker holding it went away (a closed connection: CommClosedError is an
    OSError), so that it is submitted again."""
    if future.status == "cancelled":
        return None
    try:
        return future.result()
    except OSError:
        return None
    except Exception as exc:  # noqa: BLE001 - KilledWorker, CancelledError
        return {"status": "failed", "error": f"the cluster could not run it ({type(exc).__name__}: {exc})",
                "seconds": None}


def _check_cluster(client, opts: O.BatchOptions, lost_since: float | None, finished: int, total: int) -> float | None:
    """None while the cluster has a scheduler and a worker; else since when it has not, and an error once
    that has lasted `worker_timeout` seconds."""
    try:
        ok = client.status == "running" and bool(client.scheduler_info().get("workers"))
    except Exception:  # noqa: BLE001 - the scheduler's connection is gone
        ok = False
    if ok:
        return None
    lost_since = lost_since or time.monotonic()
    if time.monotonic() - lost_since > opts.worker_timeout:
        _lost(opts, ("the connection to the Dask scheduler was lost" if client.status != "running"
                     else "every Dask worker left") + f" and did not come back within {opts.worker_timeout:g} s",
              finished, total)
    return lost_since


def _lost(opts: O.BatchOptions, what: str, finished: int, total: int):
    raise McaplaceError("--scheduler" if opts.scheduler else None,
                        f"{what}; {finished} of {total} queries had finished (kept, in summary.parquet): rerun to "
                        "continue")
