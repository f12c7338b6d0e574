"""`mcaplace batch`: many recordings of several routes as one Dask task graph, on this machine or a cluster.

The manifest (TOML) names routes; each has a reference and queries (paths or globs, relative to the
manifest) and stage options, with defaults at the top. The graph: convert what is not MCAP, train one model
per route (its SVM fits spread as tasks of their own), match every query, evaluate. Every output is named
by a content hash of its inputs and options, so a rerun skips what is done and redoes what changed; outputs
are written atomically, so an interrupted batch loses nothing finished. A failing recording fails only its
own tasks; the summary says which and why.
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import json
import logging
import os
import re
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from mcaplace import __version__
from mcaplace import options as O
from mcaplace.errors import McaplaceError
from mcaplace.io.sources import source_kind

logger = logging.getLogger("mcaplace")

ROUTE_KEYS = {"name", "reference", "queries"}
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


@dataclass
class Route:
    name: str
    reference: Path
    queries: list[Path]
    options: dict = field(default_factory=dict)


# -- manifest ------------------------------------------------------------------------------------------
def _line_of(text: str, key: str, occurrence_after: int = 0) -> int:
    """The 1-based line of `key =` at or after line `occurrence_after` (for error messages)."""
    lines = text.splitlines()
    for i in range(occurrence_after, len(lines)):
        if re.match(rf"^\s*{re.escape(key)}\s*=", lines[i]):
            return i + 1
    return occurrence_after + 1


def _route_starts(text: str) -> list[int]:
    return [i for i, line in enumerate(text.splitlines()) if re.match(r"^\s*\[\[\s*route\s*\]\]", line)]


def _check_options(path: Path, text: str, opts: dict, start: int) -> dict:
    """Manifest options as option values, checked by their declarations (mcaplace.options)."""
    known = O.manifest_fields()
    out = {}
    for key, value in opts.items():
        if key not in known:
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: unknown option {key!r} "
                                      f"(known: {', '.join(sorted(known))})")
        try:
            out[key] = O.manifest_value(known[key], value, path.parent)
        except O.OptionError as exc:
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: {key}: {exc.problem}") from None
    return out


def load_manifest(path: str | os.PathLike) -> list[Route]:
    path = Path(path)
    if not path.is_file():
        raise McaplaceError(path, "no such manifest")
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError:
        raise McaplaceError(path, "not a text file") from None
    except RecursionError:
        raise McaplaceError(path, "nested too deeply to be a manifest") from None
    except tomllib.TOMLDecodeError as exc:
        raise McaplaceError(path, f"not valid TOML: {exc}") from None
    for key in data:
        if key not in ("defaults", "route"):
            raise McaplaceError(path, f"line {_line_of(text, key)}: unknown section or key {key!r} (use [defaults] and [[route]])")
    defaults = _check_options(path, text, data.get("defaults", {}), 0)
    routes_raw = data.get("route")
    if not isinstance(routes_raw, list) or not routes_raw:
        raise McaplaceError(path, "no [[route]] entries")
    starts = _route_starts(text)
    routes, names = [], set()
    for k, raw in enumerate(routes_raw):
        start = starts[k] if k < len(starts) else 0
        where = f"line {start + 1}"
        for key in ("name", "reference", "queries"):
            if key not in raw:
                raise McaplaceError(path, f"{where}: route {k + 1} has no {key!r}")
        name = raw["name"]
        if not isinstance(name, str) or not SAFE_NAME.match(name) or name in (".", ".."):
            raise McaplaceError(path, f"line {_line_of(text, 'name', start)}: route name {name!r} must be letters, "
                                      "digits, '_', '-', '.' (it names an output folder)")
        if name in names:
            raise McaplaceError(path, f"line {_line_of(text, 'name', start)}: route name {name!r} used twice")
        names.add(name)
        if not isinstance(raw["reference"], str):
            raise McaplaceError(path, f"line {_line_of(text, 'reference', start)}: reference must be a path")
        queries = raw["queries"]
        if isinstance(queries, str):
            queries = [queries]
        if not isinstance(queries, list) or not queries or not all(isinstance(q, str) for q in queries):
            raise McaplaceError(path, f"line {_line_of(text, 'queries', start)}: queries must be a list of paths or globs")
        options = {**defaults, **_check_options(path, text, {k: v for k, v in raw.items() if k not in ROUTE_KEYS}, start)}
        problem = O.shared_table_problem(options.get("descriptors"), "a route")
        if problem:
            raise McaplaceError(path, f"line {_line_of(text, 'descriptors', 0)}: descriptors: {problem}")

        def real(p: str | Path, key: str) -> Path:
            try:
                return Path(p).resolve()
            except (RuntimeError, OSError):  # Python 3.11 says RuntimeError for a symlink loop
                raise McaplaceError(path, f"line {_line_of(text, key, start)}: {key}: {p} is a symlink loop") from None

        resolved: list[Path | str] = []
        for pattern in queries:
            full = str(path.parent / pattern) if not os.path.isabs(pattern) else pattern
            if glob.has_magic(full):
                hits = sorted(real(p, "queries") for p in glob.glob(full))
                if not hits:  # said now, not after the route's model is trained
                    raise McaplaceError(path, f"line {_line_of(text, 'queries', start)}: queries: {pattern!r} matches "
                                              f"no file ({full})")
                resolved.extend(hits)
            else:
                resolved.append(real(full, "queries"))
        reference = real(path.parent / raw["reference"], "reference")
        if not reference.exists():
            raise McaplaceError(path, f"line {_line_of(text, 'reference', start)}: reference {raw['reference']!r} "
                                      f"does not exist ({reference})")
        routes.append(Route(name, reference, resolved, options))
    return routes


# -- fingerprints and output names -----------------------------------------------------------------------
def fingerprint(path: Path) -> str:
    """Content hash of a file, or of a folder's files (names and bytes, in name order)."""
    from mcaplace.io.digest import feed

    h = hashlib.blake2b(digest_size=12)
    if path.is_dir():
        for p in sorted(path.rglob("*")):
            if p.is_file():
                h.update(str(p.relative_to(path)).encode() + b"\0")
                feed(h, p)
    elif path.is_file():
        feed(h, path)
    else:
        h.update(b"missing:" + str(path).encode())
    return h.hexdigest()


def key_of(*parts) -> str:
    return hashlib.blake2b(json.dumps(parts, sort_keys=True, default=str).encode(), digest_size=6).hexdigest()


def _safe_stem(path: Path | str) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(str(path)).name.rsplit(".", 1)[0] if Path(str(path)).suffix else Path(str(path)).name)
    return stem.strip(".") or "input"


def inside(out_dir: Path, candidate: Path) -> Path:
    """Refuse any output path that would leave the output folder (names are sanitised; this is the guard)."""
    resolved = candidate.resolve()
    if os.path.commonpath([str(out_dir.resolve()), str(resolved)]) != str(out_dir.resolve()):
        raise McaplaceError(candidate, "would be written outside the output folder")
    return resolved


# -- tasks (run on Dask workers; they return results instead of raising) ---------------------------------
def _pick(options: dict, cls) -> dict:
    """The manifest options that stage `cls` reads (they also name its output)."""
    names = {f.name for f in O.declared(cls) if f.metadata["manifest"]}
    return {k: v for k, v in options.items() if k in names}


def _ok(path, started, skipped=False, **extra):
    """A task's result. The seconds of work done by an earlier run are that run's (kept beside its output,
    `_record`), so that a rerun's table still says what the work cost."""
    seconds = round(time.perf_counter() - started, 2)
    if skipped:
        seconds = _recorded(Path(path), seconds)
    return {"status": "ok", "path": str(path), "seconds": seconds, "skipped": skipped, **extra}


def _seconds_file(out: Path) -> Path:
    return out / "batch-seconds.json" if out.is_dir() else out.with_name(out.name + ".seconds.json")


def _record(result: dict) -> None:
    """Keep a finished output's seconds beside it (read back by a rerun that skips it)."""
    if result.get("status") == "ok" and not result.get("skipped") and result.get("written", True):
        try:
            _seconds_file(Path(result["path"])).write_text(json.dumps({"seconds": result["seconds"]}))
        except OSError:
            pass  # the figure is lost, not the output


def _recorded(out: Path, default: float) -> float:
    try:
        return float(json.loads(_seconds_file(out).read_text())["seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return default


def _failed(error: str, started: float) -> dict:
    # A stage's advice names its command-line flag; in a batch the same option is a manifest key.
    for flag in re.findall(r"pass (--[a-z][a-z-]*)", error):
        key = flag[2:].replace("-", "_")
        if key in O.manifest_fields():
            error = error.replace(f"pass {flag}", f"set {key} = true in the manifest (the route or [defaults])")
    return {"status": "failed", "error": error, "seconds": round(time.perf_counter() - started, 2)}


def _guard(fn):
    """A task as Dask runs it: results instead of exceptions (one bad recording must not stop the batch),
    the output's seconds kept beside it, and nothing left behind once the batch that asked for it has gone
    (its lease file removed: Ctrl-C, or the batch's process died) – a task still running then removes
    what it wrote."""
    def run(*args, lease: str | None = None, **kw):
        started = time.perf_counter()
        upstream = [a for a in args if isinstance(a, dict) and a.get("status") == "failed"]
        if upstream:
            return _failed(upstream[0]["error"], started)
        if lease is not None and not Path(lease).exists():
            return _failed("cancelled: the batch that asked for it has ended", started)
        try:
            result = fn(started, *args, **kw)
        except McaplaceError as exc:
            return _failed(str(exc), started)
        except Exception as exc:  # noqa: BLE001 - one bad recording must not stop the batch
            return _failed(f"{type(exc).__name__}: {exc}", started)
        if lease is not None and not Path(lease).exists() and result["status"] == "ok" and not result["skipped"] \
                and result.get("written", True):
            _remove(Path(result["path"]))
            return _failed("cancelled: the batch that asked for it has ended", started)
        _record(result)
        # What the query's row adds up: this task's seconds and those of the query's tasks before it.
        result["chain_seconds"] = round(result["seconds"] + result.pop("upstream_seconds", 0.0), 2)
        return result

    run.__name__ = fn.__name__
    return run


def _remove(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists():
        path.unlink(missing_ok=True)


def _cache_of(out: Path) -> Path:
    """The route's feature cache folder (inside the output folder: a batch never writes beside its inputs)."""
    folder = out.parent if out.parent.name != "matches" else out.parent.parent
    return folder / "cache"


def _finished(out: Path) -> bool:
    """True when `out` is there from an earlier run (outputs are atomic: there means complete)."""
    if out.exists():
        return True
    out.parent.mkdir(parents=True, exist_ok=True)
    return False


@_guard
def task_convert(started, source: str, out: str, options: dict) -> dict:
    from mcaplace.stages import convert

    source, out = Path(source), Path(out)
    if source_kind(source) == "mcap" and not options.get("every", 1) > 1:
        return _ok(source, started, skipped=True, converted=False, written=False)
    if _finished(out):
        return _ok(out, started, skipped=True, converted=True)
    convert.main(source, out, O.build(O.ConvertOptions, options, name=source.stem, overwrite=True))
    return _ok(out, started, converted=True)


def _reading(cls, options: dict, recording: dict, **extra):
    """Options of a stage that reads `recording` (a convert task's result). A converted recording already
    is its camera topic, clock and track as the options chose them: only a recording read as it came
    (an MCAP file or bag folder) needs --topic."""
    if recording.get("converted"):
        options = {k: v for k, v in options.items() if k != "topic"}
    return O.build(cls, options, overwrite=True, **extra)


@_guard
def task_train(started, reference: dict, out: str, options: dict, distribute: bool) -> dict:
    from mcaplace.stages import train

    out = Path(out)
    if _finished(out):
        return _ok(out, started, skipped=True)
    worker = _worker()
    mapper = _dask_mapper() if distribute and worker is not None else None
    # In a Dask worker, training starts no processes of its own: a worker started as Dask's documentation
    # starts it (`dask worker`, under its nanny) is a daemon process, which may not have children. Its fits
    # are tasks of the cluster (several workers) or run on the worker's own threads.
    run_here = {} if worker is None or mapper is not None else {"jobs": 1, "threads": max(1, worker.state.nthreads)}
    train.main(reference["path"], out, _reading(O.TrainOptions, options, reference, cache_dir=_cache_of(out),
                                                **run_here), mapper=mapper)
    return _ok(out, started)


def _worker():
    """The Dask worker this task runs on, or None (run in the batch's own process)."""
    from distributed import get_worker

    try:
        return get_worker()
    except ValueError:
        return None


def _dask_mapper():
    """Spread SVM fits as tasks of their own on the cluster this task runs on."""
    from distributed import worker_client

    def mapper(fn, X, tasks):
        with worker_client() as client:
            x = client.scatter(X, broadcast=True)
            futures = client.map(fn, [x] * len(tasks), tasks, pure=False)
            return client.gather(futures)

    return mapper


@_guard
def task_match(started, model: dict, query: dict, reference: dict, out: str, options: dict) -> dict:
    from mcaplace.stages import match

    out = Path(out)
    if _finished(out):
        return _ok(out, started, skipped=True, upstream_seconds=query.get("chain_seconds", 0.0))
    match.main(model["path"], query["path"], out, _reading(O.MatchOptions, options, query, cache_dir=_cache_of(out),
                                                           reference=Path(reference["path"])))
    return _ok(out, started, upstream_seconds=query.get("chain_seconds", 0.0))


@_guard
def task_evaluate(started, matches: dict, out: str, options: dict) -> dict:
    from mcaplace.stages import evaluate

    out = Path(out)
    skipped = _finished(out)
    if not skipped:
        evaluate.main(matches["path"], out, O.build(O.EvaluateOptions, options, overwrite=True))
    metrics = json.loads((out / "metrics.json").read_text())
    method, m, base = _headline(metrics["methods"])  # the row's figures only: results stay small
    figures = {"level": m.get("level", "segment"), "method": method, "recall_at_1": m["recall_at_1"],
               "recall_at_100p": m["recall_at_100p"], "auc": m["auc"],
               "seqslam_recall_at_1": base["recall_at_1"] if base else None, "seqslam_auc": base["auc"] if base else None}
    return _ok(out, started, skipped=skipped, figures=figures, upstream_seconds=matches.get("chain_seconds", 0.0))


# -- the graph -------------------------------------------------------------------------------------------
def plan(routes: list[Route], out_dir: Path) -> list[dict]:
    """Every task with its output path (named by content hashes) and dependencies, in graph order."""
    tasks = []
    fp_cache: dict[Path, str] = {}

    def fp(p: Path | str) -> str:
        p = Path(p)
        if p not in fp_cache:
            fp_cache[p] = fingerprint(p)
        return fp_cache[p]

    for route in routes:
        base = inside(out_dir, out_dir / route.name)
        conv = _pick(route.options, O.ConvertOptions)
        for v in ("gps", "odometry"):
            if v in conv:
                conv[f"{v}_hash"] = fp(conv[v])
        ref_key = key_of(fp(route.reference), conv, __version__)
        ref_id = f"convert-{route.name}-reference-{ref_key}"
        tasks.append({"id": ref_id, "fn": "convert", "route": route.name, "args": [str(route.reference),
                      str(inside(out_dir, base / "recordings" / f"{_safe_stem(route.reference)}-{ref_key}.mcap")), conv]})
        topts = _pick(route.options, O.TrainOptions)
        # Descriptor tables are named for the recordings as listed ({stem}), not for their converted copies.
        pattern = route.options.get("descriptors")
        table = O.table_for(pattern, route.reference)
        model_key = key_of(ref_key, topts, table and fp(table), __version__)
        model_id = f"train-{route.name}-{model_key}"
        tasks.append({"id": model_id, "fn": "train", "route": route.name, "deps": [ref_id], "args": [
            str(inside(out_dir, base / f"model-{model_key}.mcap")), {**route.options, "descriptors": table}]})
        eopts = _pick(route.options, O.EvaluateOptions)
        if "ground_truth" in eopts and eopts["ground_truth"] not in ("index", "position"):
            eopts["ground_truth_hash"] = fp(eopts["ground_truth"])
        for query in route.queries:
            stem = _safe_stem(query)
            q_key = key_of(fp(query) if isinstance(query, Path) else f"nomatch:{query}", conv, __version__)
            q_id = f"convert-{route.name}-{stem}-{q_key}"
            tasks.append({"id": q_id, "fn": "convert", "args": [
                str(query), str(inside(out_dir, base / "recordings" / f"{stem}-{q_key}.mcap")), conv],
                "query": str(query), "route": route.name})
            q_table = O.table_for(pattern, query)
            mopts = _pick(route.options, O.MatchOptions)
            m_key = key_of(model_key, q_key, mopts, q_table and fp(q_table), __version__)
            m_id = f"match-{route.name}-{stem}-{m_key}"
            tasks.append({"id": m_id, "fn": "match", "route": route.name, "deps": [model_id, q_id, ref_id], "args": [
                str(inside(out_dir, base / "matches" / f"{stem}-{m_key}.mcap")), {**route.options, "descriptors": q_table}]})
            e_key = key_of(m_key, eopts, __version__)
            tasks.append({"id": f"evaluate-{route.name}-{stem}-{e_key}", "fn": "evaluate", "deps": [m_id],
                          "args": [str(inside(out_dir, base / "reports" / f"{stem}-{e_key}")), route.options],
                          "query": str(query), "route": route.name, "summary": True})
    return tasks


FUNCTIONS = {"convert": task_convert, "train": task_train, "match": task_match, "evaluate": task_evaluate}


def _client(opts: O.BatchOptions):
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
        # cluster) must not make Dask warn.
        cluster = LocalCluster(n_workers=opts.workers or O.cores(), threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        client.wait_for_workers(1, timeout=wait)
    except (TimeoutError, OSError):
        _close(client, cluster)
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


def _close(client, cluster) -> None:
    client.close(timeout=10)
    if cluster is not None:
        cluster.close(timeout=10)


def _outside_inputs(out_dir: Path, inputs: list[Path]) -> None:
    """The output folder may neither lie in an input folder (a reference folder of images would meet the
    batch's files next time) nor hold an input (a rerun would replace it); links are followed."""
    from mcaplace.io.atomic import is_inside

    for path in inputs:
        if path.is_dir() and is_inside(out_dir, path):
            raise McaplaceError(out_dir, f"the output folder is inside the input folder {path}: choose another")
        if is_inside(path, out_dir):
            raise McaplaceError(out_dir, f"the output folder holds the input {path}: choose another")


def main(manifest: str | os.PathLike, out_dir: str | os.PathLike, opts: O.BatchOptions | None = None) -> list[dict]:
    opts = opts or O.BatchOptions()
    out_dir = Path(out_dir)
    routes = load_manifest(manifest)
    if out_dir.exists() and not out_dir.is_dir():
        raise McaplaceError(out_dir, "output exists and is not a folder")
    _outside_inputs(out_dir, [Path(manifest)] + [p for r in routes for p in (r.reference, *r.queries)
                                                 if isinstance(p, Path)])
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = plan(routes, out_dir)
    if opts.overwrite:  # recompute everything: remove the outputs this manifest names (all inside out_dir)
        for t in tasks:
            target = Path(t["args"][1] if t["fn"] == "convert" else t["args"][0])
            _remove(target)
            _remove(_seconds_file(target))
    client, cluster = _client(opts)
    started = time.perf_counter()
    lease = out_dir / f".batch-{os.getpid()}-{time.time_ns()}.lease"
    lease.write_text(str(manifest))
    summary = SummaryWriter(out_dir)
    try:
        for row in _run(client, tasks, opts, lease):
            summary.add(row)
    except BaseException:
        lease.unlink(missing_ok=True)  # tasks still running remove what they write from now on
        summary.close()  # what finished is in the summary
        raise
    finally:
        lease.unlink(missing_ok=True)
        _close(client, cluster)
    summary.close()
    rows = summary.rows
    before = sum(r["done_before"] for r in rows)
    logger.info("batch finished in %.1f s: %d queries, %d done before", time.perf_counter() - started, len(rows), before)
    return rows


ROUTES_PER_WORKER = 2  # routes in flight per worker: enough to keep every worker busy, few enough to stay small


def _run(client, tasks: list[dict], opts: O.BatchOptions, lease: Path):
    """The graph in waves: a few routes at a time on the cluster (ROUTES_PER_WORKER per worker); a route's
    futures are released once its queries are evaluated, and the next route goes in. Yields each query's
    summary row as it finishes, so that memory does not grow with the number of routes. A cluster left
    without workers, or a lost scheduler, for `worker_timeout` seconds is an error (exit 2), after the rows
    of what finished."""
    from distributed import as_completed

    from mcaplace.progress import work_bar

    groups: dict[str, list[dict]] = {}
    for t in tasks:
        groups.setdefault(t["route"], []).append(t)
    waiting = iter(groups.values())
    n_workers = len(client.scheduler_info().get("workers", {}))
    distribute = n_workers > 1
    limit = max(2, ROUTES_PER_WORKER * max(n_workers, 1))
    running: dict[str, dict] = {}   # route -> its futures, while any of its queries is not evaluated
    left: dict[str, int] = {}       # route -> queries not evaluated yet
    evaluations: dict = {}          # a query's evaluate future -> (route, task)
    done = as_completed()

    def submit(group: list[dict]) -> None:
        futures = {}
        for t in group:
            deps = [futures[d] for d in t.get("deps", [])]
            if t["fn"] == "train":
                args = [deps[0], *t["args"], distribute]
            else:  # convert: its source; match: model, query, reference; evaluate: the matches
                args = [*deps, *t["args"]]
            futures[t["id"]] = client.submit(FUNCTIONS[t["fn"]], *args, key=t["id"], pure=False, lease=str(lease))
            if t.get("summary"):
                evaluations[futures[t["id"]]] = (t["route"], t)
                done.add(futures[t["id"]])
        route = group[0]["route"]
        running[route], left[route] = futures, sum(1 for t in group if t.get("summary"))

    for group in itertools.islice(waiting, limit):
        submit(group)
    total = sum(1 for t in tasks if t.get("summary"))
    lost_since = None
    with work_bar("batch queries", total, "query") as bar:
        while not done.is_empty() or running:
            finished = done.next_batch(block=False)
            if not finished:
                lost_since = _check_cluster(client, opts, lost_since, bar.n, total)
                time.sleep(0.2)
                continue
            lost_since = None
            for future in finished:
                route, t = evaluations.pop(future)
                if future.status == "cancelled" and client.status != "running":
                    _lost(opts, "the connection to the Dask scheduler was lost", bar.n, total)
                yield _row(t, _result_of(future))
                bar.update(1)
                left[route] -= 1
                if left[route] == 0:  # the route is done: its futures go, the next route comes in
                    del running[route], left[route]
                    group = next(waiting, None)
                    if group is not None:
                        submit(group)


def _result_of(future) -> dict:
    """A task's result; a task that never finished (its worker died each time, the scheduler gave it up) as
    a failed one."""
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - KilledWorker, CancelledError, a lost connection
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


SUMMARY_COLUMNS = (("route", "string"), ("query", "string"), ("status", "string"), ("error", "string"),
                   ("level", "string"), ("method", "string"), ("recall_at_1", "float64"), ("recall_at_100p", "float64"),
                   ("auc", "float64"), ("seqslam_recall_at_1", "float64"), ("seqslam_auc", "float64"),
                   ("seconds", "float64"), ("done_before", "bool_"), ("report", "string"))


def _headline(metrics: dict) -> tuple[str, dict, dict | None]:
    """The recogniser's figures (threshold sweep) and the SeqSLAM-style baseline's, at either level."""
    suffix = "/threshold" if any(k.endswith("/threshold") for k in metrics) else ""
    method = "mcaplace" if f"mcaplace{suffix}" in metrics else "multi"
    return method, metrics[f"{method}{suffix}"], metrics.get(f"seqslam{suffix}")


def _row(t: dict, r: dict) -> dict:
    """A query's summary row from its evaluate task's result. Seconds are the query's own chain (its
    conversion, matching and evaluation; the shared training not counted), as measured when each was done."""
    row = {name: None for name, _ in SUMMARY_COLUMNS}
    row.update(route=t["route"], query=t["query"], status=r["status"], error=r.get("error", ""),
               report=r.get("path", ""), done_before=bool(r.get("skipped")), seconds=r.get("chain_seconds"))
    if r["status"] == "ok":
        row.update(r["figures"])
    return row


class SummaryWriter:
    """summary.parquet written as the rows come (a row group per ROWS_PER_GROUP rows, then renamed into
    place when the batch ends, finished or not); `rows` keeps them for the printed table (small dicts)."""

    ROWS_PER_GROUP = 512

    def __init__(self, out_dir: Path):
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.path = out_dir / "summary.parquet"
        self.tmp = out_dir / f".summary.parquet.{os.getpid()}.tmp"
        self.schema = pa.schema([(name, getattr(pa, kind)()) for name, kind in SUMMARY_COLUMNS])
        self.writer = pq.ParquetWriter(self.tmp, self.schema)
        self.rows: list[dict] = []
        self._pending: list[dict] = []

    def add(self, row: dict) -> None:
        self.rows.append(row)
        self._pending.append(row)
        if len(self._pending) >= self.ROWS_PER_GROUP:
            self._flush()

    def _flush(self) -> None:
        import pyarrow as pa

        if self._pending:
            self.writer.write_table(pa.Table.from_pylist(self._pending, schema=self.schema))
            self._pending = []

    def close(self) -> None:
        if self.writer is None:
            return
        self._flush()
        self.writer.close()
        self.writer = None
        os.replace(self.tmp, self.path)


def format_summary(rows: list[dict]) -> str:
    """The printed table, one row per query, and below it each failure's message (so that the table stays
    readable at hundreds of routes) and how many queries an earlier run had finished."""
    # The figures are the threshold sweep over the confidence, at the evaluation's level (in its column).
    head = ("route", "query", "status", "level", "method", "R@1", "R@100P", "AUC", "SeqSLAM R@1", "SeqSLAM AUC", "s")
    body, notes = [], []
    for r in rows:
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        if r["status"] == "failed":
            notes.append(f"({len(notes) + 1}) {r['route']} / {Path(r['query']).name}: {r['error']}")
            status = f"failed ({len(notes)})"
        else:
            status = "done before" if r.get("done_before") else r["status"]
        body.append((r["route"], Path(r["query"]).name, status, r["level"] or "-", r["method"] or "-",
                     f(r["recall_at_1"]), f(r["recall_at_100p"]), f(r["auc"]), f(r["seqslam_recall_at_1"]),
                     f(r["seqslam_auc"]), f"{r['seconds']:.1f}" if r["seconds"] is not None else "-"))
    widths = [max(len(str(x[i])) for x in [head, *body]) for i in range(len(head))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(row, widths)).rstrip() for row in [head, *body]]
    before = sum(1 for r in rows if r.get("done_before"))
    if before:
        lines.append(f"{before} of {len(rows)} queries done before, skipped (--overwrite recomputes them)")
    return "\n".join(lines + notes)
