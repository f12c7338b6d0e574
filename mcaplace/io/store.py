"""Where a batch's inputs and outputs live: a local path, or any fsspec URL (`s3://bucket/prefix`, `gs://`,
`az://`, ...; S3 needs the `s3` extra, s3fs). A location is a string; the functions here read, write and
test it the same way whatever it is, so that workers that share no file system can share a bucket.

Writes are whole or absent: a local file is written beside its final name and renamed; an object is one
PUT (an object store shows an object only once it is complete); a folder of objects is complete when its
marker (`COMPLETE`, written last) is there. Credentials and endpoints come from the store's own
configuration (for S3: the AWS environment variables or profile, `FSSPEC_S3_ENDPOINT_URL` for another
endpoint), never from mcaplace.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import tempfile
from pathlib import Path

from mcaplace.errors import McaplaceError, one_line
from mcaplace.io.digest import feed

COMPLETE = "_COMPLETE"  # the last object of a folder written to object storage


def is_url(location) -> bool:
    """True for a URL of a store other than the local file system (s3://bucket/key, gs://..., ...): a
    batch's inputs, outputs and the files its options name may live there."""
    text = str(location)
    return "://" in text and not text.startswith("file://")


def _refusals(fn):
    """A store's own errors on a URL (no or wrong credentials, an endpoint that does not answer, a bucket that
    does not exist) as bad input naming the location, not an internal error."""
    @functools.wraps(fn)
    def wrapped(location, *args, **kwargs):
        if not is_url(location):
            return fn(location, *args, **kwargs)
        try:
            return fn(location, *args, **kwargs)
        except McaplaceError:
            raise
        except FileNotFoundError:
            raise McaplaceError(location, "no such object (or its bucket does not exist)") from None
        except Exception as exc:  # noqa: BLE001 - botocore, aiohttp, gcsfs... each its own error types
            raise McaplaceError(location, f"object storage refused or did not answer ({type(exc).__name__}: "
                                          f"{one_line(exc)}): check the credentials, the endpoint and the bucket") from None
    return wrapped


def _fs(location: str):
    try:
        import fsspec
    except ModuleNotFoundError:  # a dependency of dask, so present wherever batch runs
        raise McaplaceError(location, "reading URLs needs fsspec (pip install fsspec)") from None
    try:
        return fsspec.core.url_to_fs(location)
    except (ImportError, ValueError) as exc:
        extra = " (pip install s3fs)" if str(location).startswith("s3://") else ""
        raise McaplaceError(location, f"cannot open this store: {exc}{extra}") from None


def join(base: str, *parts: str) -> str:
    if is_url(base):
        return "/".join([str(base).rstrip("/"), *(p.strip("/") for p in parts)])
    return str(Path(base, *parts))


def name(location: str) -> str:
    return str(location).rstrip("/").rsplit("/", 1)[-1] if is_url(location) else Path(location).name


@_refusals
def exists(location: str) -> bool:
    if not is_url(location):
        return Path(location).exists()
    fs, path = _fs(location)
    return fs.exists(path)


@_refusals
def is_dir(location: str) -> bool:
    if not is_url(location):
        return Path(location).is_dir()
    fs, path = _fs(location)
    return fs.isdir(path)


@_refusals
def finished(location: str) -> bool:
    """Whether an output is complete (a folder on object storage: its marker is there)."""
    if not is_url(location):
        return Path(location).exists()
    fs, path = _fs(location)
    return fs.exists(path) and (not fs.isdir(path) or fs.exists(f"{path}/{COMPLETE}"))


@_refusals
def read_text(location: str) -> str:
    if not is_url(location):
        return Path(location).read_text()
    fs, path = _fs(location)
    return fs.cat_file(path).decode()


@_refusals
def write_text(location: str, text: str) -> None:
    if not is_url(location):
        tmp = Path(f"{location}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, location)
        return
    fs, path = _fs(location)
    fs.pipe_file(path, text.encode())


@_refusals
def remove(location: str) -> None:
    if not is_url(location):
        p = Path(location)
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        elif p.exists() or p.is_symlink():
            p.unlink(missing_ok=True)
        return
    fs, path = _fs(location)
    if fs.exists(path):
        fs.rm(path, recursive=True)


@_refusals
def glob(pattern: str) -> list[str]:
    fs, path = _fs(pattern)
    protocol = pattern.split("://", 1)[0]
    return sorted(f"{protocol}://{p}" for p in fs.glob(path))


@_refusals
def fingerprint(location: str) -> str:
    """A content hash of a file or a folder's files (names and bytes, in name order): an object store's
    own checksum where it keeps one (S3's ETag), else the bytes read."""
    h = hashlib.blake2b(digest_size=12)
    if not is_url(location):
        local = Path(location)
        if local.is_dir():
            for p in sorted(local.rglob("*")):
                if p.is_file():
                    h.update(str(p.relative_to(local)).encode() + b"\0")
                    feed(h, p)
        elif local.is_file():
            feed(h, local)
        else:
            h.update(b"missing:" + str(local).encode())
        return h.hexdigest()
    fs, path = _fs(location)
    files = sorted(fs.find(path)) if fs.isdir(path) else [path] if fs.exists(path) else []
    if not files:
        h.update(b"missing:" + location.encode())
    for f in files:
        if f.rsplit("/", 1)[-1] == COMPLETE:
            continue
        info = fs.info(f)
        h.update(f[len(path):].encode() + b"\0")
        tag = info.get("ETag") or info.get("etag") or info.get("md5Hash") or info.get("checksum")
        if tag:
            h.update(f"{tag}:{info.get('size')}".encode())
        else:
            with fs.open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
    return h.hexdigest()


@_refusals
def local_copy(location: str, cache: Path) -> Path:
    """A local path holding the input at `location`: itself when local, else a copy in `cache` (fetched
    once per content: a worker reads each input once, whatever the tasks that need it)."""
    if not is_url(location):
        return Path(location)
    key = fingerprint(location)
    target = Path(cache) / key / name(location)
    if target.exists():
        return target
    fs, path = _fs(location)
    if not fs.exists(path):
        raise McaplaceError(location, "no such file or object")
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(dir=target.parent))
    got = partial / name(location)
    if fs.isdir(path):
        fs.get(path.rstrip("/") + "/", str(got), recursive=True)
        (got / COMPLETE).unlink(missing_ok=True)
    else:
        fs.get_file(path, str(got))
    try:
        os.replace(got, target)
    except OSError:  # another task of this worker fetched it first
        pass
    shutil.rmtree(partial, ignore_errors=True)
    return target


def publish(local: Path, location: str) -> None:
    """Put a finished local output (a file or a folder) at `location`, whole: a file as one PUT, a folder's
    files and then its marker. A local location is the output itself: nothing to do."""
    if not is_url(location):
        return
    fs, path = _fs(location)
    if local.is_dir():
        for f in sorted(p for p in local.rglob("*") if p.is_file()):
            fs.put_file(str(f), f"{path}/{f.relative_to(local).as_posix()}")
        fs.pipe_file(f"{path}/{COMPLETE}", b"")
    else:
        fs.put_file(str(local), path)
