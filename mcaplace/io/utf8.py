"""Strings as MCAP, protobuf and Arrow hold them: UTF-8."""

from __future__ import annotations


def text(s: str) -> str:
    """`s` as MCAP's UTF-8 strings hold it. Under an ASCII locale (LANG=C) Python gives a non-ASCII file name
    as surrogate escapes of its bytes: those bytes, read as UTF-8 (the name itself, where it is UTF-8)."""
    try:
        s.encode("utf-8")
        return s
    except UnicodeEncodeError:
        return s.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
