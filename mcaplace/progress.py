"""Progress bars on a terminal only, and a process-wide quiet switch (`--quiet`)."""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
from typing import Iterable, Iterator, TypeVar

from tqdm import tqdm

T = TypeVar("T")
# The package's logger, which holds the handler and the level: every module logs to a child of it
# (`logging.getLogger(__name__)`), so that a user can quiet one part, e.g. `mcaplace.io.reader`.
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


# The Foxglove SDK's own lines (a client that sent a bad message or went away: `live`'s viewers, not its
# run) reach Python's logging under `foxglove`; without a handler Python printed them bare on stderr.
SDK_LOGGER = logging.getLogger("foxglove")


def set_quiet(quiet: bool) -> None:
    global _quiet
    _quiet = quiet
    for log, prefix in ((logger, "mcaplace: %(levelname)s: "), (SDK_LOGGER, "mcaplace: %(levelname)s: foxglove: ")):
        if not any(isinstance(h, _StderrHandler) for h in log.handlers):
            handler = _StderrHandler()
            handler.setFormatter(logging.Formatter(prefix + "%(message)s"))
            log.addHandler(handler)
            log.propagate = False
    logger.setLevel(logging.WARNING if quiet else logging.INFO)
    SDK_LOGGER.setLevel(logging.CRITICAL if quiet else logging.WARNING)  # quiet: the viewers' troubles unsaid


def _disabled() -> bool:
    return _quiet or not sys.stderr.isatty()


def progress(iterable: Iterable[T], desc: str, total: int | None = None, unit: str = "frame") -> Iterator[T]:
    """Wrap an iterable in a tqdm bar on stderr when it is a terminal and we are not quiet."""
    return iter(tqdm(iterable, desc=desc, total=total, unit=unit, disable=_disabled(), leave=False, file=sys.stderr))


@contextlib.contextmanager
def work_bar(desc: str, total: float, unit: str, refresh: float = 0.5):
    """A bar weighted by the work (e.g. training frames) rather than by items, redrawn every `refresh`
    seconds so that its clock and rate keep moving while one long item runs. Yields the tqdm bar."""
    bar = tqdm(total=total, desc=desc, unit=unit, unit_scale=True, disable=_disabled(), leave=False,
               file=sys.stderr, mininterval=refresh)
    stop = threading.Event()

    def tick():
        while not stop.wait(refresh):
            bar.refresh()

    ticker = threading.Thread(target=tick, daemon=True) if not bar.disable else None
    if ticker:
        ticker.start()
    try:
        yield bar
    finally:
        stop.set()
        if ticker:
            ticker.join()
        bar.close()
