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
import json
import logging
import os
import re
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from mcaplace import __version__
from mcaplace.errors import McaplaceError

logger = logging.getLogger("mcaplace")

# Manifest keys: name -> (type check, description). Paths are resolved against the manifest's folder.
OPTION_TYPES = {
    "features": str, "pca_components": (int, float), "scales": list, "finest": (int, float), "ratio": (int, float),
    "levels": int, "segment_by": str, "negatives": (int, str), "include_neighbours": bool, "folds": int,
    "grid": str, "firing": str, "seed": int, "fps": (int, float), "gps": str, "odometry": str, "topic": str,
    "every": int, "max_frames": int, "skip_bad": bool, "ground_truth": str, "tolerance": int,
    "segment_tolerance": int, "metres": (int, float), "seq_length": int, "baselines": bool,
}
PATH_OPTIONS = ("gps", "odometry")
ROUTE_KEYS = {"name", "reference", "queries"}
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


@dataclass
class Route:
    name: str
    reference: Path
    queries: list[Path | str]            # a str is a pattern that matched nothing (reported as failed)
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
    out = {}
    for key, value in opts.items():
        if key not in OPTION_TYPES:
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: unknown option {key!r}")
        want = OPTION_TYPES[key]
        if isinstance(value, bool) and want is not bool and bool not in (want if isinstance(want, tuple) else (want,)):
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: {key} must not be true/false")
        if not isinstance(value, want):
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: {key} has the wrong type ({type(value).__name__})")
        if key == "scales" and not (value and all(isinstance(v, int) and v > 0 for v in value)):
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: scales must be a list of positive integers")
        if key == "negatives" and isinstance(value, str) and value != "all":
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: negatives must be a number or \"all\"")
        if key in PATH_OPTIONS:
            value = str((path.parent / value).resolve())
        if key == "ground_truth" and value not in ("index", "position"):
            value = str((path.parent / value).resolve())
        out[key] = value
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
        resolved: list[Path | str] = []
        for pattern in queries:
            full = str(path.parent / pattern) if not os.path.isabs(pattern) else pattern
            if glob.has_magic(full):
                hits = sorted(Path(p).resolve() for p in glob.glob(full))
                resolved.extend(hits if hits else [pattern])
            else:
                resolved.append(Path(full).resolve())
        routes.append(Route(name, (path.parent / raw["reference"]).resolve(), resolved, options))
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
# Which manifest options each stage reads (they also name its output).
CONVERT_KEYS = ("fps", "gps", "odometry", "topic", "every", "max_frames", "skip_bad")
TRAIN_KEYS = ("features", "pca_components", "scales", "finest", "ratio", "levels", "segment_by", "negatives",
              "include_neighbours", "folds", "grid", "firing", "seed")
EVAL_KEYS = ("ground_truth", "tolerance", "segment_tolerance", "metres", "seq_length", "baselines")


def _pick(options: dict, keys) -> dict:
    return {k: options[k] for k in keys if k in options}


def _ok(path, started, skipped=False, **extra):
    return {"status": "ok", "path": str(path), "seconds": round(time.perf_counter() - started, 2), "skipped": skipped, **extra}


def _failed(error: str, started: float) -> dict:
    return {"status": "failed", "error": error, "seconds": round(time.perf_counter() - started, 2)}


def _guard(fn):
    def run(*args, **kw):
        started = time.perf_counter()
        upstream = [a for a in args if isinstance(a, dict) and a.get("status") == "failed"]
        if upstream:
            return _failed(upstream[0]["error"], started)
        try:
            return fn(started, *args, **kw)
        except McaplaceError as exc:
            return _failed(str(exc), started)
        except Exception as exc:  # noqa: BLE001 - one bad recording must not stop the batch
            return _failed(f"{type(exc).__name__}: {exc}", started)

    run.__name__ = fn.__name__
    return run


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
    if source.is_file() and convert.source_kind(source) == "mcap" and not options.get("every", 1) > 1:
        return _ok(source, started, skipped=True)
    if _finished(out):
        return _ok(out, started, skipped=True)
    kw = _pick(options, [k for k in CONVERT_KEYS if k not in PATH_OPTIONS])
    kw.update({k: Path(options[k]) for k in PATH_OPTIONS if options.get(k)})
    convert.main(source, out, convert.ConvertOptions(**kw, name=source.stem, overwrite=True))
    return _ok(out, started)


def train_options(options: dict):
    """The manifest's training options; what it leaves out keeps TrainOptions' defaults."""
    from mcaplace.stages.train import TrainOptions

    kw = _pick(options, [k for k in TRAIN_KEYS if k not in ("scales", "negatives", "include_neighbours")])
    if options.get("scales"):
        kw["scales"] = tuple(options["scales"])
    if "negatives" in options:
        kw["negatives"] = None if options["negatives"] == "all" else options["negatives"]
    if "include_neighbours" in options:
        kw["exclude_neighbours"] = not options["include_neighbours"]
    return TrainOptions(**kw, overwrite=True)


@_guard
def task_train(started, reference: dict, out: str, options: dict, distribute: bool) -> dict:
    from mcaplace.stages import train

    out = Path(out)
    if _finished(out):
        return _ok(out, started, skipped=True)
    mapper = _dask_mapper() if distribute else None
    train.main(reference["path"], out, train_options(options), mapper=mapper)
    return _ok(out, started)


def _dask_mapper():
    """Spread SVM fits as tasks of their own on the cluster this task runs on."""
    from distributed import get_worker, worker_client

    try:
        get_worker()
    except ValueError:
        return None

    def mapper(fn, X, tasks):
        with worker_client() as client:
            x = client.scatter(X, broadcast=True)
            futures = client.map(fn, [x] * len(tasks), tasks, pure=False)
            return client.gather(futures)

    return mapper


@_guard
def task_match(started, model: dict, query: dict, reference: dict, out: str) -> dict:
    from mcaplace.stages import match

    out = Path(out)
    if _finished(out):
        return _ok(out, started, skipped=True)
    match.main(model["path"], query["path"], out, match.MatchOptions(reference=Path(reference["path"]), overwrite=True))
    return _ok(out, started)


@_guard
def task_evaluate(started, matches: dict, out: str, options: dict) -> dict:
    from mcaplace.stages import evaluate

    out = Path(out)
    skipped = _finished(out)
    if not skipped:
        kw = _pick(options, EVAL_KEYS)
        if "metres" in kw:
            kw["metres"] = float(kw["metres"])
        evaluate.main(matches["path"], out, evaluate.EvaluateOptions(**kw, overwrite=True))
    metrics = json.loads((out / "metrics.json").read_text())
    return _ok(out, started, skipped=skipped, metrics=metrics["methods"])


# -- the graph -------------------------------------------------------------------------------------------
@dataclass
class BatchOptions:
    scheduler: str | None = None   # tcp://HOST:PORT of an existing cluster; None = a LocalCluster here
    workers: int | None = None     # LocalCluster worker processes (default: the machine's cores)
    overwrite: bool = False        # recompute everything, ignoring finished outputs
    quiet: bool = False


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
        conv = _pick(route.options, CONVERT_KEYS)
        for v in ("gps", "odometry"):
            if v in conv:
                conv[f"{v}_hash"] = fp(conv[v])
        ref_key = key_of(fp(route.reference), conv, __version__)
        ref_id = f"convert-{route.name}-reference-{ref_key}"
        tasks.append({"id": ref_id, "fn": "convert", "args": [str(route.reference),
                      str(inside(out_dir, base / "recordings" / f"{_safe_stem(route.reference)}-{ref_key}.mcap")), conv]})
        topts = _pick(route.options, TRAIN_KEYS)
        model_key = key_of(ref_key, topts, __version__)
        model_id = f"train-{route.name}-{model_key}"
        tasks.append({"id": model_id, "fn": "train", "deps": [ref_id], "args": [
            str(inside(out_dir, base / f"model-{model_key}.mcap")), route.options]})
        eopts = _pick(route.options, EVAL_KEYS)
        if "ground_truth" in eopts and eopts["ground_truth"] not in ("index", "position"):
            eopts["ground_truth_hash"] = fp(eopts["ground_truth"])
        for query in route.queries:
            stem = _safe_stem(query)
            q_key = key_of(fp(query) if isinstance(query, Path) else f"nomatch:{query}", conv, __version__)
            q_id = f"convert-{route.name}-{stem}-{q_key}"
            tasks.append({"id": q_id, "fn": "convert", "args": [
                str(query), str(inside(out_dir, base / "recordings" / f"{stem}-{q_key}.mcap")), conv],
                "query": str(query), "route": route.name})
            m_key = key_of(model_key, q_key, __version__)
            m_id = f"match-{route.name}-{stem}-{m_key}"
            tasks.append({"id": m_id, "fn": "match", "deps": [model_id, q_id, ref_id], "args": [
                str(inside(out_dir, base / "matches" / f"{stem}-{m_key}.mcap"))]})
            e_key = key_of(m_key, eopts, __version__)
            tasks.append({"id": f"evaluate-{route.name}-{stem}-{e_key}", "fn": "evaluate", "deps": [m_id],
                          "args": [str(inside(out_dir, base / "reports" / f"{stem}-{e_key}")), route.options],
                          "query": str(query), "route": route.name, "summary": True})
    return tasks


FUNCTIONS = {"convert": task_convert, "train": task_train, "match": task_match, "evaluate": task_evaluate}


def _client(opts: BatchOptions):
    import dask
    from distributed import Client, LocalCluster

    dask.config.set({"distributed.worker.daemon": False, "distributed.logging.distributed": "error"})
    logging.getLogger("distributed").setLevel(logging.ERROR)
    if opts.scheduler:
        try:
            return Client(opts.scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise McaplaceError(None, f"cannot reach the Dask scheduler at {opts.scheduler} ({exc})") from None
    workers = opts.workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def main(manifest: str | os.PathLike, out_dir: str | os.PathLike, opts: BatchOptions | None = None) -> list[dict]:
    opts = opts or BatchOptions()
    out_dir = Path(out_dir)
    routes = load_manifest(manifest)
    if out_dir.exists() and not out_dir.is_dir():
        raise McaplaceError(out_dir, "output exists and is not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = plan(routes, out_dir)
    if opts.overwrite:  # recompute everything: remove the outputs this manifest names (all inside out_dir)
        import shutil
        for t in tasks:
            target = Path(t["args"][1] if t["fn"] == "convert" else t["args"][0])
            if target.is_dir():
                shutil.rmtree(target)
            elif target.is_file():
                target.unlink()
    client, cluster = _client(opts)
    started = time.perf_counter()
    try:
        distribute = len(client.scheduler_info().get("workers", {})) > 1
        futures = {}
        for t in tasks:
            deps = [futures[d] for d in t.get("deps", [])]
            fn = FUNCTIONS[t["fn"]]
            if t["fn"] == "convert":
                args = t["args"]
            elif t["fn"] == "train":
                args = [deps[0], *t["args"], distribute]
            elif t["fn"] == "match":
                args = [*deps, *t["args"]]
            else:
                args = [deps[0], *t["args"]]
            futures[t["id"]] = client.submit(fn, *args, key=t["id"], pure=False)
        if not opts.quiet and sys.stderr.isatty():
            from distributed import progress
            progress(list(futures.values()))
        results = dict(zip(futures, client.gather(list(futures.values()))))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows = _summary_rows(tasks, results)
    _write_summary(out_dir, rows)
    logger.info("batch finished in %.1f s", time.perf_counter() - started)
    return rows


def _summary_rows(tasks: list[dict], results: dict) -> list[dict]:
    rows = []
    for t in tasks:
        if not t.get("summary"):
            continue
        r = results[t["id"]]
        row = {"route": t["route"], "query": t["query"], "status": r["status"], "error": r.get("error", ""),
               "multi_recall_at_100p": None, "multi_recall_at_100p_threshold": None,
               "best_single_recall_at_100p": None, "best_single_recall_at_100p_threshold": None,
               "auc": None, "seconds": None, "report": r.get("path", "")}
        # Seconds of the query's own chain (convert, match, evaluate), excluding the shared training.
        match_task = next(x for x in tasks if x["id"] == t["deps"][0])
        chain = [t["id"], match_task["id"], match_task["deps"][1]]  # evaluate, match, the query's convert
        row["seconds"] = round(sum(results[c].get("seconds", 0.0) for c in chain if c in results), 2)
        if r["status"] == "ok":
            m = r["metrics"]
            singles = [k for k in m if k.startswith("single:") and "/" not in k]
            row.update(multi_recall_at_100p=m["multi"]["recall_at_100p"],
                       multi_recall_at_100p_threshold=m["multi/threshold"]["recall_at_100p"],
                       best_single_recall_at_100p=max(m[k]["recall_at_100p"] for k in singles),
                       best_single_recall_at_100p_threshold=max(m[f"{k}/threshold"]["recall_at_100p"] for k in singles),
                       auc=m["multi"]["auc"])
        rows.append(row)
    return rows


def _write_summary(out_dir: Path, rows: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from mcaplace.io import atomic_output

    schema = pa.schema([("route", pa.string()), ("query", pa.string()), ("status", pa.string()),
                        ("error", pa.string()), ("multi_recall_at_100p", pa.float64()),
                        ("multi_recall_at_100p_threshold", pa.float64()), ("best_single_recall_at_100p", pa.float64()),
                        ("best_single_recall_at_100p_threshold", pa.float64()), ("auc", pa.float64()),
                        ("seconds", pa.float64()), ("report", pa.string())])
    table = pa.Table.from_pylist(rows, schema=schema)
    with atomic_output(out_dir / "summary.parquet", overwrite=True) as tmp:
        pq.write_table(table, tmp)


def format_summary(rows: list[dict]) -> str:
    head = ("route", "query", "status", "R@100P multi", "R@100P best single", "AUC", "s")
    body = []
    for r in rows:
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        body.append((r["route"], Path(r["query"]).name, r["status"] + (f": {r['error']}" if r["error"] else ""),
                     f(r["multi_recall_at_100p_threshold"]), f(r["best_single_recall_at_100p_threshold"]),
                     f(r["auc"]), f"{r['seconds']:.1f}" if r["seconds"] is not None else "-"))
    widths = [max(len(str(x[i])) for x in [head, *body]) for i in range(len(head))]
    return "\n".join("  ".join(str(c).ljust(w) for c, w in zip(row, widths)) for row in [head, *body])
