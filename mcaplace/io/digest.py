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
    """Of a file, or of a bag folder's MCAP splits (names and bytes, in name order)."""
    h = hashlib.blake2b(digest_size=16)
    path = Path(path)
    if path.is_dir():
        for p in sorted(path.glob("*.mcap")):
            h.update(p.name.encode() + b"\0")
            feed(h, p)
    else:
        feed(h, path)
    return h.hexdigest()
