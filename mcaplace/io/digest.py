"""Content hashes of files, read in blocks: what names caches and tells recordings apart."""

from __future__ import annotations

import hashlib
from pathlib import Path


def feed(h, path: Path) -> None:
    """Add a file's bytes to the hash object `h`."""
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


def content_hash(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    feed(h, path)
    return h.hexdigest()
