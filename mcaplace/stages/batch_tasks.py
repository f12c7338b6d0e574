"""The batch's tasks, as Dask workers run them: each calls a stage, returns a result instead of raising (a
bad recording fails only its own tasks), keeps its seconds beside its output, skips an output an earlier
run finished, and removes what it wrote once the batch that asked for it has ended (its lease gone)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

from mcaplace import options as O
from mcaplace.batch.summary import headline
from mcaplace.errors import McaplaceError
from mcaplace.io import store
from mcaplace.io.sources import source_kind

def _ok(path, started, skipped=False, **extra):
    """A task's result. The seconds of work done by an earlier run are that run's (kept beside its output,
    `_record`), so that a rerun's table still says what the work cost."""
    seconds = round(time.perf_counter() - started, 2)
    if skipped:
        seconds = _recorded(str(path), seconds)
    return {"status": "ok", "path": str(path), "seconds": seconds, "skipped": skipped, **extra}


def seconds_file(out: str) -> str:
    """Where an output's seconds are kept: beside it (a folder's: inside it)."""
    return store.join(out, "batch-seconds.json") if store.is_dir(out) else f"{out}.seconds.json"


def _record(result: dict) -> None:
    """Keep a finished output's seconds beside it (read back by a rerun that skips it)."""
    if result.get("status") == "ok" and not result.get("skipped") and result.get("written", True):
        try:
            store.write_text(seconds_file(result["path"]), json.dumps({"seconds": result["seconds"]}))
        except OSError:
            pass  # the figure is lost, not the output


def _recorded(out: str, default: float) -> float:
    try:
        return float(json.loads(store.read_text(seconds_file(out)))["seconds"])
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
        if lease is not None and not store.exists(lease):
            return _failed("cancelled: the batch that asked for it has ended", started)
        try:
            result = fn(started, *args, **kw)
        except McaplaceError as exc:
            return _failed(str(exc), started)
        except Exception as exc:  # noqa: BLE001 - one bad recording must not stop the batch
            return _failed(f"{type(exc).__name__}: {exc}", started)
        if lease is not None and not store.exists(lease) and result["status"] == "ok" and not result["skipped"] \
                and result.get("written", True):
            remove(result["path"])
            return _failed("cancelled: the batch that asked for it has ended", started)
        _record(result)
        # What the query's row adds up: this task's seconds and those of the query's tasks before it.
        result["chain_seconds"] = round(result["seconds"] + result.pop("upstream_seconds", 0.0), 2)
        return result

    run.__name__ = fn.__name__
    return run


remove = store.remove


def _cache_of(out: str) -> Path:
    """The route's feature cache folder: inside the output folder (a batch never writes beside its
    inputs); on object storage, the worker's own temporary folder."""
    if store.is_url(out):
        return _scratch() / "cache"
    out = Path(out)
    folder = out.parent if out.parent.name != "matches" else out.parent.parent
    return folder / "cache"


def _scratch() -> Path:
    """This worker's folder for copies of inputs on object storage and outputs before they are put there."""
    folder = Path(tempfile.gettempdir()) / f"mcaplace-batch-{os.getuid() if hasattr(os, 'getuid') else 0}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _finished(out: str) -> bool:
    """True when `out` is there from an earlier run (outputs are whole or absent: there means complete)."""
    if store.finished(out):
        return True
    if not store.is_url(out):
        Path(out).parent.mkdir(parents=True, exist_ok=True)
    return False


def _input(location: str) -> Path:
    """A local path to read `location` from (a copy of it, fetched once per worker, for a URL)."""
    return store.local_copy(location, _scratch() / "inputs")


def _local_files(options: dict, cls) -> dict:
    """The options of stage `cls`, each file they name on object storage (GPS, odometry, ground truth,
    descriptor tables) replaced by this worker's copy of it."""
    kinds = {f.name: f.metadata["kind"] for f in O.declared(cls)}
    local = {k: _input(v) for k, v in options.items() if k in kinds and isinstance(v, str) and store.is_url(v)}
    # A path option takes the path; ground_truth, a word or a file, its text.
    local = {k: p if kinds[k] is O.PATH else str(p) for k, p in local.items()}
    return {k: local.get(k, v) for k, v in options.items() if k in kinds}


@contextlib.contextmanager
def _output(location: str):
    """A local path for the stage to write `location` to; on object storage it is put there when the
    stage has finished, whole (and nothing is put if it failed)."""
    if not store.is_url(location):
        yield Path(location)
        return
    folder = Path(tempfile.mkdtemp(dir=_scratch()))
    try:
        local = folder / store.name(location)
        yield local
        store.publish(local, location)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@_guard
def task_convert(started, source: str, out: str, options: dict) -> dict:
    from mcaplace.stages import convert

    local = _input(source)
    if source_kind(local) == "mcap" and not options.get("every", 1) > 1:
        return _ok(source, started, skipped=True, converted=False, written=False)
    if _finished(out):
        return _ok(out, started, skipped=True, converted=True)
    with _output(out) as target:
        convert.main(local, target, O.build(O.ConvertOptions, _local_files(options, O.ConvertOptions),
                                            name=local.stem, overwrite=True))
    return _ok(out, started, converted=True)


def _reading(cls, options: dict, recording: dict, **extra):
    """Options of a stage that reads `recording` (a convert task's result). A converted recording already
    is its camera topic, clock and track as the options chose them: only a recording read as it came
    (an MCAP file or bag folder) needs --topic."""
    if recording.get("converted"):
        options = {k: v for k, v in options.items() if k != "topic"}
    return O.build(cls, _local_files(options, cls), overwrite=True, **extra)


@_guard
def task_train(started, reference: dict, out: str, options: dict, distribute: bool) -> dict:
    from mcaplace.stages import train

    if _finished(out):
        return _ok(out, started, skipped=True)
    worker = _worker()
    mapper = _dask_mapper() if distribute and worker is not None else None
    # In a Dask worker, training starts no processes of its own: a worker started as Dask's documentation
    # starts it (`dask worker`, under its nanny) is a daemon process, which may not have children. Its fits
    # are tasks of the cluster (several workers) or run on the worker's own threads.
    run_here = {} if worker is None or mapper is not None else {"jobs": 1, "threads": max(1, worker.state.nthreads)}
    with _output(out) as target:
        train.main(_input(reference["path"]), target, _reading(O.TrainOptions, options, reference,
                                                               cache_dir=_cache_of(out), **run_here), mapper=mapper)
    return _ok(out, started)


def _worker():
    """The Dask worker this task runs on, or None (run in the batch's own process)."""
    from distributed import get_worker

    try:
        return get_worker()
    except ValueError:
        return None


def _quiet_shutdown(unraisable) -> None:
    """sys.unraisablehook of a worker: a worker ended with the batch (Ctrl-C) collects its worker_client
    after its event loop closed, and distributed's Client.__del__ then printed "Exception ignored ...
    IOLoop is closed" with a traceback after the batch's clean exit 130. That one is dropped; any other
    goes to Python's hook."""
    origin = getattr(unraisable.object, "__module__", None) or ""  # Client.__del__'s: distributed.client
    if origin.startswith(("distributed", "tornado")) and isinstance(unraisable.exc_value, RuntimeError):
        return
    sys.__unraisablehook__(unraisable)


def _dask_mapper():
    """Spread SVM fits as tasks of their own on the cluster this task runs on."""
    from distributed import worker_client

    sys.unraisablehook = _quiet_shutdown

    def mapper(fn, X, tasks):
        with worker_client() as client:
            x = client.scatter(X, broadcast=True)
            futures = client.map(fn, [x] * len(tasks), tasks, pure=False)
            return client.gather(futures)

    return mapper


@_guard
def task_match(started, model: dict, query: dict, reference: dict, out: str, options: dict) -> dict:
    from mcaplace.stages import match

    if _finished(out):
        return _ok(out, started, skipped=True, upstream_seconds=query.get("chain_seconds", 0.0))
    with _output(out) as target:
        match.main(_input(model["path"]), _input(query["path"]), target,
                   _reading(O.MatchOptions, options, query, cache_dir=_cache_of(out), reference=_input(reference["path"])))
    return _ok(out, started, upstream_seconds=query.get("chain_seconds", 0.0))


@_guard
def task_evaluate(started, matches: dict, out: str, options: dict) -> dict:
    from mcaplace.stages import evaluate

    skipped = _finished(out)
    if not skipped:
        with _output(out) as target:
            evaluate.main(_input(matches["path"]), target,
                          O.build(O.EvaluateOptions, _local_files(options, O.EvaluateOptions), overwrite=True))
    metrics = json.loads(store.read_text(store.join(out, "metrics.json")))
    method, m, base = headline(metrics["methods"])  # the row's figures only: results stay small
    figures = {"level": m.get("level", "segment"), "method": method, "recall_at_1": m["recall_at_1"],
               "recall_at_100p": m["recall_at_100p"], "auc": m["auc"],
               "seqslam_recall_at_1": base["recall_at_1"] if base else None, "seqslam_auc": base["auc"] if base else None}
    return _ok(out, started, skipped=skipped, figures=figures, upstream_seconds=matches.get("chain_seconds", 0.0))


FUNCTIONS = {"convert": task_convert, "train": task_train, "match": task_match, "evaluate": task_evaluate}
