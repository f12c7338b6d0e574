"""The `mcaplace` command's first lines: a signal that comes while the command line loads (before it can
clean anything up, and with nothing written yet) ends it quietly with 128 + the signal, not a Python
traceback; then mcaplace.cli takes over (its own handlers clean up). The C module `_signal` is used so
that no Python code (the `signal` module imports `enum`) runs before the handlers are set."""

import _signal
import os


def _quiet(signum, frame):
    os._exit(128 + signum)


def run() -> None:
    for sig in (_signal.SIGINT, _signal.SIGTERM, _signal.SIGHUP):
        _signal.signal(sig, _quiet)
    from mcaplace.cli import entry

    entry()
