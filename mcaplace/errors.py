"""The one exception type that users see: a bad input or a refused output, reported in one line."""

from __future__ import annotations

import os


class McaplaceError(Exception):
    """A problem with an input or output that the user can fix; the CLI prints it and exits with 2."""

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(one_line(f"{self.path}: {problem}" if self.path else problem))


def one_line(text: str) -> str:
    """Control characters (a newline in a file name) shown escaped, so that an error stays one line."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in str(text))


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like an interrupt: temporary outputs are removed, workers ended, exit 128 + signal."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"signal {signum}")
