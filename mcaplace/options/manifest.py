"""The declared options as a batch manifest's keys (`manifest_fields`), their TOML values read and checked
(`manifest_value`); an options object is built from such values by `kinds.build`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mcaplace.io.store import is_url
from mcaplace.options.kinds import PATH, SCALES, SIZES, OptionError, _problem, declared
from mcaplace.options.stages import ConvertOptions, EvaluateOptions, Recognising, TrainOptions


def manifest_fields(classes=(ConvertOptions, TrainOptions, Recognising, EvaluateOptions)) -> dict[str, dataclasses.Field]:
    """The options a batch manifest may set, by key (a key shared by stages, such as `topic`, means the same)."""
    out: dict[str, dataclasses.Field] = {}
    for cls in classes:
        for f in declared(cls):
            if f.metadata["manifest"]:
                out.setdefault(f.name, f)
    return out


def _resolved(f: dataclasses.Field, path: Path) -> Path:
    try:
        return path.resolve()
    except (RuntimeError, OSError):  # Python 3.11 says RuntimeError for a symlink loop
        raise OptionError(f.name, f"{path} is a symlink loop") from None


def manifest_value(f: dataclasses.Field, value, base: Path):
    """A manifest (TOML) value as the option's value: lists of scales as tuples, paths resolved against
    the manifest's folder (a store's URL kept as it is). Raises OptionError on a value of the wrong kind."""
    kind = f.metadata["kind"]
    if kind in (SCALES, SIZES) and isinstance(value, list):
        value = tuple(value)
    elif is_url(value) and (kind is PATH or f.name == "ground_truth"):
        pass  # a file on object storage, kept as its URL (fetched by the worker that reads it)
    elif kind is PATH and isinstance(value, str):
        value = _resolved(f, base / value)
    elif f.name == "ground_truth" and isinstance(value, str) and value not in ("index", "position"):
        value = str(_resolved(f, base / value))
    problem = _problem(f, value)
    if problem:
        raise OptionError(f.name, problem)
    return value

