"""The one exception type that users see: a bad input or a refused output, reported in one line."""

from __future__ import annotations

import os


class McaplaceError(Exception):
    """A problem with an input or output that the user can fix; the CLI prints it and exits with 2."""

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like an interrupt: temporary outputs are removed, workers ended, exit 128 + signal."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"signal {signum}")
