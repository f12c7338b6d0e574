"""Files shipped with mcaplace: the JSON Schemas (schemas/) and the bundled Nordland sample (tests/data/nordland).

An installed wheel holds them as mcaplace/schemas and mcaplace/sample (see pyproject's package-dir); a
source checkout has them at the top level. Both are looked for, in that order.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_CHECKOUT = _PACKAGE.parent


def _first(*candidates: Path) -> Path:
    for c in candidates:
        if c.is_dir():
            return c
    raise FileNotFoundError(f"mcaplace data not found in {', '.join(map(str, candidates))}; reinstall mcaplace")


def schemas_dir() -> Path:
    return _first(_PACKAGE / "schemas", _CHECKOUT / "schemas")


def sample_dir() -> Path:
    return _first(_PACKAGE / "sample", _CHECKOUT / "tests" / "data" / "nordland")


def cache_root() -> Path:
    """The user's cache folder for mcaplace: $MCAPLACE_CACHE, else $XDG_CACHE_HOME/mcaplace, else
    ~/.cache/mcaplace (feature caches that cannot lie beside their recording, and the compiled solver)."""
    if os.environ.get("MCAPLACE_CACHE"):
        return Path(os.environ["MCAPLACE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mcaplace"


def layout_path() -> Path:
    """The Foxglove layout (tools/foxglove/mcaplace.json)."""
    return _first(_PACKAGE / "layouts", _CHECKOUT / "tools" / "foxglove") / "mcaplace.json"
