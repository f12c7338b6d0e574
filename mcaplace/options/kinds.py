"""What an option is: its kind of value (how text and TOML values are read), its bounds and check
(`opt`), the problem with a value (`_problem`), and `Options`, the base that checks every declared field
when an options object is made."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

from mcaplace.errors import McaplaceError


class OptionError(McaplaceError):
    """A bad option value: reported as `--name: problem` (command line) or with its line (manifest)."""

    def __init__(self, name: str, problem: str):
        super().__init__(flag(name), problem)


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


# -- kinds of values ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Kind:
    """How one kind of value is read from the command line (text) and from a manifest (TOML values)."""

    name: str                              # shown in the documentation's tables
    parse: Callable[[str], Any]            # command-line text -> value (ValueError: a usage error)
    accepts: tuple[type, ...]              # Python / TOML types the value may have
    metavar: str = "X"


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"expected a whole number, got {text!r}") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"expected a finite number, got {text!r}")
    return value


def _scales(text: str) -> tuple[int, ...]:
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise ValueError(f"comma-separated segment counts expected, e.g. 15,40,85; got {text!r}")
    try:
        return tuple(int(p) for p in parts)
    except ValueError:
        raise ValueError(f"comma-separated segment counts expected, e.g. 15,40,85; got {text!r}") from None


def _negatives(text: str) -> int | str:
    return "all" if text.strip() == "all" else _int(text)


def _sizes(text: str) -> tuple[float, ...]:
    parts = [p.strip() for p in text.split(",")]
    if not text.strip() or any(not p for p in parts):
        raise ValueError(f"comma-separated segment sizes expected, e.g. 1,2,4; got {text!r}")
    return tuple(_float(p) for p in parts)


def _components(text: str) -> int | float:
    return _float(text) if any(c in text for c in ".eE") else _int(text)


def _rate(text: str) -> float | str:
    return "max" if text.strip() == "max" else _float(text)


INT = Kind("integer", _int, (int,), "N")
FLOAT = Kind("number", _float, (int, float), "X")
STR = Kind("text", str, (str,), "TEXT")
PATH = Kind("path", Path, (str, Path), "PATH")
BOOL = Kind("flag", lambda text: text, (bool,))
SCALES = Kind("list of integers", _scales, (list, tuple), "S1,S2,...")
NEGATIVES = Kind("integer or \"all\"", _negatives, (int, str), "N|all")
SIZES = Kind("list of numbers", _sizes, (list, tuple), "Z1,Z2,...")
COMPONENTS = Kind("integer or fraction", _components, (int, float), "K|FRACTION")
RATE = Kind("number or \"max\"", _rate, (int, float, str), "R|max")


def opt(default, help: str, kind: Kind = STR, *, choices=None, minimum=None, maximum=None, above=None,
        below=None, metavar: str | None = None, manifest: bool = True, cli: str | None = None,
        check: Callable[[Any], str | None] | None = None):
    """One declared option. `minimum`/`maximum` are inclusive bounds, `above`/`below` exclusive;
    `cli` overrides the flag; `check(value)` returns a problem or None; `manifest=False` keeps it out of
    batch manifests."""
    return field(default=default, metadata={
        "help": help, "kind": kind, "choices": choices, "minimum": minimum, "maximum": maximum, "above": above,
        "below": below, "metavar": metavar, "manifest": manifest, "cli": cli, "check": check})


def _problem(f: dataclasses.Field, value) -> str | None:
    """What is wrong with one value of a declared field, or None."""
    m = f.metadata
    kind: Kind = m["kind"]
    if value is None:
        return None if f.default is None else "needs a value"
    if isinstance(value, bool) and kind is not BOOL:
        return f"expected {kind.name}, got {value}"
    if not isinstance(value, kind.accepts):
        return f"expected {kind.name}, got {value!r}"
    if m["choices"] is not None and value not in m["choices"]:
        return f"must be one of {', '.join(map(str, m['choices']))}; got {value!r}"
    items: list = (list(value) if kind in (SCALES, SIZES) and isinstance(value, (list, tuple))
                   else [value] if isinstance(value, (int, float)) and not isinstance(value, bool) else [])
    for v in items:
        if kind is SCALES and (isinstance(v, bool) or not isinstance(v, int)):
            return f"expected whole numbers, got {v!r}"
        if kind is SIZES and (isinstance(v, bool) or not isinstance(v, (int, float))):
            return f"expected numbers, got {v!r}"
        if m["minimum"] is not None and v < m["minimum"]:
            return f"must be at least {m['minimum']}, got {v}"
        if m["maximum"] is not None and v > m["maximum"]:
            return f"must be at most {m['maximum']}, got {v}"
        if m["above"] is not None and not v > m["above"]:
            return f"must be above {m['above']}, got {v}"
        if m["below"] is not None and not v < m["below"]:
            return f"must be below {m['below']}, got {v}"
        if isinstance(v, float) and not math.isfinite(v):
            return f"must be finite, got {v}"
    return m["check"](value) if m["check"] is not None else None


class Options:
    """Base of the options dataclasses: checks every declared field when made, then `validate()`."""

    def __post_init__(self):
        for f in fields(self):
            if "kind" in f.metadata:
                problem = _problem(f, getattr(self, f.name))
                if problem:
                    raise OptionError(f.name, problem)
        self.validate()

    def validate(self) -> None:
        """Checks that tie several fields together (none by default)."""

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


def show(value) -> str:
    """A value as the help and the documentation's tables write it (scales as 15,40,85; flags on/off)."""
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    if isinstance(value, bool):
        return "on" if value else "off"
    return str(value)


def declared(cls) -> list[dataclasses.Field]:
    return [f for f in fields(cls) if "kind" in f.metadata]


def on_command_line(f: dataclasses.Field) -> bool:
    """Whether the option is a flag (`--overwrite` is each command's own, not a declared option's)."""
    return f.metadata["cli"] != "" and f.name != "overwrite"


def cli_name(f: dataclasses.Field) -> str:
    """The option's flag: its own, else --name; a switch on by default is turned off with --no-name."""
    if f.metadata["cli"]:
        return f.metadata["cli"]
    return flag(f"no_{f.name}") if f.metadata["kind"] is BOOL and f.default else flag(f.name)


def build(cls, values: dict, **extra):
    """`cls` from values (those it declares, e.g. of a manifest, parsed arguments or another stage's
    options), with `extra` taking their place."""
    names = {f.name for f in declared(cls)}
    return cls(**{**{k: v for k, v in values.items() if k in names}, **extra})
