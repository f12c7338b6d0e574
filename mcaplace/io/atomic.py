"""Outputs appear complete or not at all: write to a temporary file beside the destination, then rename.

While an output is being written, `public(path)` names any path inside it by where it will be once
renamed, so that logs and the metadata recorded in files never show a temporary name.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from mcaplace.errors import McaplaceError

_PENDING: dict[str, Path] = {}  # absolute temporary path -> the final path it is renamed to


def public(path: str | os.PathLike) -> Path:
    """`path` as a user will find it: inside a pending temporary output, its place after the rename."""
    path = Path(path)
    absolute = os.path.abspath(path)
    for tmp, final in sorted(_PENDING.items(), key=lambda kv: -len(kv[0])):  # innermost first
        if absolute == tmp or absolute.startswith(tmp + os.sep):
            return public(final / os.path.relpath(absolute, tmp)) if absolute != tmp else public(final)
    return path


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def is_inside(inner: str | os.PathLike, outer: str | os.PathLike) -> bool:
    """Whether `inner` is `outer` or lies in it, links followed."""
    inner, outer = os.path.realpath(inner), os.path.realpath(outer)
    return inner == outer or inner.startswith(outer.rstrip(os.sep) + os.sep)


def check_output(path: str | os.PathLike, overwrite: bool, inputs: Iterable[str | os.PathLike | None] = (),
                 directory: bool = False) -> Path:
    """Refuse early (before any work) an output that exists (without `overwrite`), whose folder does not,
    that is one of the `inputs` (the same file, a hard link or a symlink to it), that would replace a folder
    holding an input or lie inside an input folder, that is a device or a pipe, or (for one-file outputs)
    that is a folder."""
    path = Path(path)
    shown = public(path)
    for source in (Path(i) for i in inputs if i is not None):
        if path.exists() and (_same(path, source) or (path.is_dir() and is_inside(source, path))):
            what = "is" if _same(path, source) else "holds"
            raise McaplaceError(shown, f"the output {what} the input {public(source)}: choose another output")
        if source.is_dir() and is_inside(path, source):
            # Written into a folder being read (an image folder, a bag): the next read would meet it.
            raise McaplaceError(shown, f"the output is inside the input folder {public(source)}: choose another output")
    if path.is_symlink() and not path.exists():  # said now, not after the work as "written meanwhile"
        raise McaplaceError(shown, "is a symlink to nothing (dangling): remove it or choose another output")
    if path.exists() and not (path.is_file() or path.is_dir()):
        raise McaplaceError(shown, "exists and is neither a regular file nor a folder (a device, a pipe?): "
                                   "choose another output")
    if not directory and path.is_dir():
        raise McaplaceError(shown, "is a folder: name the output file (e.g. out.mcap)")
    if directory and path.exists() and not path.is_dir():
        raise McaplaceError(shown, "exists and is not a folder")
    if path.exists() and not overwrite:
        raise McaplaceError(shown, "output exists (pass --overwrite to replace it)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise McaplaceError(shown, f"output folder {public(parent)} does not exist")
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _land_new(tmp: Path, path: Path, directory: bool) -> None:
    """Rename tmp to path, which was free when the work began; if another process has written it meanwhile
    (two runs into one folder), refuse as for any existing output and leave that one as it is."""
    try:
        if directory:
            os.rename(tmp, path)  # fails on a non-empty folder
        else:
            os.link(tmp, path)  # fails on any existing file, unlike a rename
            tmp.unlink()
    except FileExistsError:
        raise McaplaceError(public(path), "output exists (written meanwhile by another process; pass --overwrite "
                                          "to replace it)") from None
    except OSError as exc:
        if not directory and exc.errno in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP):
            if path.exists():  # a file system without hard links: check, then rename (a narrow race)
                raise McaplaceError(public(path), "output exists (written meanwhile by another process)") from None
            os.replace(tmp, path)
            return
        if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            raise
        raise McaplaceError(public(path), "output exists (written meanwhile by another process; pass --overwrite "
                                          "to replace it)") from None


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, overwrite: bool = False, directory: bool = False,
                  inputs: Iterable[str | os.PathLike | None] = ()) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it into place, on failure remove it.

    The temporary name starts with a dot so that a crash (SIGKILL) leaves at worst a hidden stray file,
    never a partial file at the destination, and an older output there stays intact until the rename.
    """
    path = check_output(path, overwrite, inputs, directory)
    parent = path.parent if str(path.parent) else Path(".")
    if directory:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    else:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
        os.close(fd)
        tmp = Path(name)
    # mkstemp/mkdtemp make private files; an output gets the permissions any new file would get.
    os.chmod(tmp, (0o777 if directory else 0o666) & ~_umask())
    key = os.path.abspath(tmp)
    _PENDING[key] = path
    try:
        yield tmp
        if directory and path.is_dir() and overwrite:
            # A directory cannot be replaced atomically over a non-empty one: move the old one aside first.
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=parent))
            os.replace(path, old / "x")
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        elif overwrite:
            os.replace(tmp, path)
        else:
            _land_new(tmp, path, directory)
    except BaseException as exc:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT) and not exc.filename:
            # A write that fills the disk names no file: the output it was for is the one to name.
            raise McaplaceError(public(path), f"{exc.strerror or exc} while writing it (nothing was left "
                                              "behind: free space, or write elsewhere)") from None
        raise
    finally:
        _PENDING.pop(key, None)
