"""The batch manifest (TOML): routes, each a reference and queries (paths or globs, relative to the
manifest) with stage options, defaults at the top; every option checked by its declaration
(mcaplace.options), every mistake reported with its line."""

from __future__ import annotations

import glob
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from mcaplace import options as O
from mcaplace.errors import McaplaceError
from mcaplace.io import store

ROUTE_KEYS = {"name", "reference", "queries"}
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


@dataclass
class Route:
    name: str
    reference: Path | str        # a path, or a store's URL
    queries: list[Path | str]
    options: dict = field(default_factory=dict)

    def local_inputs(self) -> list[Path]:
        """Every local file the route reads: its recordings and the files its options name (GPS,
        odometry, a ground-truth table), so that no output may hold one."""
        named = [self.options.get(k) for k in ("gps", "odometry")]
        truth = self.options.get("ground_truth")
        named.append(truth if truth not in (None, "index", "position") else None)
        return [Path(p) for p in (self.reference, *self.queries, *named)
                if p is not None and not store.is_url(str(p))]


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
    """Manifest options as option values, checked by their declarations (mcaplace.options); a file an
    option names (GPS, odometry, timestamps, ground truth) must exist, as on the command line, whether or
    not the route's recordings need it (an MCAP input has its own positions)."""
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
        # (a descriptor table's path is a pattern, one table per recording: checked where it is filled in)
        named = out[key] if known[key].metadata["kind"] is O.PATH and key != "descriptors" else (
            out[key] if key == "ground_truth" and out[key] not in ("index", "position") else None)
        if named is not None and not store.is_url(str(named)) and not Path(named).is_file():
            raise McaplaceError(path, f"line {_line_of(text, key, start)}: {key}: {named} is not a file")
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
    if not isinstance(data.get("defaults", {}), dict):
        raise McaplaceError(path, f"line {_line_of(text, 'defaults')}: defaults must be a table ([defaults] and "
                                  "its options)")
    defaults = _check_options(path, text, data.get("defaults", {}), 0)
    routes_raw = data.get("route")
    if not isinstance(routes_raw, list) or not routes_raw:
        raise McaplaceError(path, "no [[route]] entries")
    if not all(isinstance(r, dict) for r in routes_raw):
        raise McaplaceError(path, f"line {_line_of(text, 'route')}: each route must be a table ([[route]] and its "
                                  "keys), not a value")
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

        def real(p: str | Path, key: str, start: int = start) -> Path:
            try:
                return Path(p).resolve()
            except (RuntimeError, OSError):  # Python 3.11 says RuntimeError for a symlink loop
                raise McaplaceError(path, f"line {_line_of(text, key, start)}: {key}: {p} is a symlink loop") from None

        resolved: list[Path | str] = []
        for pattern in queries:
            if store.is_url(pattern):  # on object storage: kept as a URL, its globs listed there
                hits = store.glob(pattern) if glob.has_magic(pattern) else [pattern]
                if not hits:
                    raise McaplaceError(path, f"line {_line_of(text, 'queries', start)}: queries: {pattern!r} "
                                              "matches no object")
                resolved.extend(hits)
                continue
            full = str(path.parent / pattern) if not os.path.isabs(pattern) else pattern
            if glob.has_magic(full):
                hits = sorted(real(p, "queries") for p in glob.glob(full))
                if not hits:  # said now, not after the route's model is trained
                    raise McaplaceError(path, f"line {_line_of(text, 'queries', start)}: queries: {pattern!r} matches "
                                              f"no file ({full})")
                resolved.extend(hits)
            else:
                resolved.append(real(full, "queries"))
        reference = raw["reference"] if store.is_url(raw["reference"]) else real(path.parent / raw["reference"],
                                                                                  "reference")
        if not store.exists(str(reference)):
            raise McaplaceError(path, f"line {_line_of(text, 'reference', start)}: reference {raw['reference']!r} "
                                      f"does not exist ({reference})")
        routes.append(Route(name, reference, resolved, options))
    return routes
