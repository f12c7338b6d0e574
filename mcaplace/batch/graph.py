"""The batch's task graph: every task of every route (convert what is not MCAP, train, match, evaluate)
with its output, named by a content hash of its inputs and options, so that a rerun skips what is done and
redoes what changed; no output path leaves the output folder."""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
from pathlib import Path

from mcaplace._version import __version__
from mcaplace import options as O
from mcaplace.batch.manifest import Route
from mcaplace.errors import McaplaceError
from mcaplace.io import store

def key_of(*parts) -> str:
    return hashlib.blake2b(json.dumps(parts, sort_keys=True, default=str).encode(), digest_size=6).hexdigest()


def _safe_stem(path: Path | str) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(str(path)).name.rsplit(".", 1)[0] if Path(str(path)).suffix else Path(str(path)).name)
    return stem.strip(".") or "input"


def inside(out_dir, *parts: str) -> str:
    """The output `parts` below the output folder (a path or a store's URL), refused if it would leave it
    (names are sanitised; this is the guard)."""
    if store.is_url(out_dir):
        if any(p in ("", ".", "..") or "/" in p for p in parts):
            raise McaplaceError(store.join(str(out_dir), *parts), "would be written outside the output folder")
        return store.join(str(out_dir), *parts)
    candidate = Path(out_dir, *parts)
    resolved = candidate.resolve()
    if os.path.commonpath([str(Path(out_dir).resolve()), str(resolved)]) != str(Path(out_dir).resolve()):
        raise McaplaceError(candidate, "would be written outside the output folder")
    return str(resolved)


def _pick(options: dict, cls) -> dict:
    """The manifest options that stage `cls` reads (they also name its output)."""
    names = {f.name for f in O.declared(cls) if f.metadata["manifest"]}
    return {k: v for k, v in options.items() if k in names}


def plan_routes(routes: list[Route], out_dir):
    """Each route's tasks with their output paths (named by content hashes) and dependencies, a route at a
    time as they are asked for: a batch of 10,000 routes neither hashes them all before the first runs nor
    holds all their tasks."""
    # A reference or a GPS file shared by several routes is hashed once (the last few thousand kept, so
    # that the cache does not grow with the routes).
    hashed = functools.lru_cache(maxsize=4096)(store.fingerprint)

    def fp(p: Path | str) -> str:
        return hashed(str(p))

    for route in routes:
        tasks: list[dict] = []
        conv = _pick(route.options, O.ConvertOptions)
        for v in ("gps", "odometry"):
            if v in conv:
                conv[f"{v}_hash"] = fp(conv[v])
        ref_key = key_of(fp(route.reference), conv, __version__)
        ref_id = f"convert-{route.name}-reference-{ref_key}"
        tasks.append({"id": ref_id, "fn": "convert", "route": route.name, "args": [str(route.reference),
                      inside(out_dir, route.name, "recordings", f"{_safe_stem(route.reference)}-{ref_key}.mcap"), conv]})
        topts = _pick(route.options, O.TrainOptions)
        # Descriptor tables are named for the recordings as listed ({stem}), not for their converted copies.
        pattern = route.options.get("descriptors")
        table = O.table_for(pattern, route.reference)
        model_key = key_of(ref_key, topts, table and fp(table), __version__)
        model_id = f"train-{route.name}-{model_key}"
        tasks.append({"id": model_id, "fn": "train", "route": route.name, "deps": [ref_id], "args": [
            inside(out_dir, route.name, f"model-{model_key}.mcap"), {**route.options, "descriptors": table}]})
        eopts = _pick(route.options, O.EvaluateOptions)
        if "ground_truth" in eopts and eopts["ground_truth"] not in ("index", "position"):
            eopts["ground_truth_hash"] = fp(eopts["ground_truth"])
        for query in route.queries:
            stem = _safe_stem(query)
            q_key = key_of(fp(query), conv, __version__)
            q_id = f"convert-{route.name}-{stem}-{q_key}"
            tasks.append({"id": q_id, "fn": "convert", "args": [
                str(query), inside(out_dir, route.name, "recordings", f"{stem}-{q_key}.mcap"), conv],
                "query": str(query), "route": route.name})
            q_table = O.table_for(pattern, query)
            mopts = _pick(route.options, O.MatchOptions)
            m_key = key_of(model_key, q_key, mopts, q_table and fp(q_table), __version__)
            m_id = f"match-{route.name}-{stem}-{m_key}"
            tasks.append({"id": m_id, "fn": "match", "route": route.name, "deps": [model_id, q_id, ref_id], "args": [
                inside(out_dir, route.name, "matches", f"{stem}-{m_key}.mcap"), {**route.options, "descriptors": q_table}]})
            e_key = key_of(m_key, eopts, __version__)
            tasks.append({"id": f"evaluate-{route.name}-{stem}-{e_key}", "fn": "evaluate", "deps": [m_id],
                          "args": [inside(out_dir, route.name, "reports", f"{stem}-{e_key}"), route.options],
                          "query": str(query), "route": route.name, "summary": True})
        yield tasks
