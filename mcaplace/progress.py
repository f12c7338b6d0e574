"""Progress bars on a terminal only, and a process-wide quiet switch (`--quiet`)."""

from __future__ import annotations

import logging
import sys
from typing import Iterable, Iterator, TypeVar

from tqdm import tqdm

T = TypeVar("T")
logger = logging.getLogger("mcaplace")
_quiet = False


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever sys.stderr is at the time (so that redirection and test capture see it)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


def set_quiet(quiet: bool) -> None:
    global _quiet
    _quiet = quiet
    if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("mcaplace: %(levelname)s: %(message)s"))
        logger.addHandler(handler)
        logger.propagate = False
    logger.setLevel(logging.WARNING if quiet else logging.INFO)


def progress(iterable: Iterable[T], desc: str, total: int | None = None, unit: str = "frame") -> Iterator[T]:
    """Wrap an iterable in a tqdm bar on stderr when it is a terminal and we are not quiet."""
    disable = _quiet or not sys.stderr.isatty()
    return iter(tqdm(iterable, desc=desc, total=total, unit=unit, disable=disable, leave=False, file=sys.stderr))
