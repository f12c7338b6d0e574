"""Arrays to and from bytes: .npz written deterministically, read with allow_pickle=False."""

from __future__ import annotations

import io
import math
import tokenize
import zipfile

import numpy as np

MAX_MEMBERS = 4096
# How many times its compressed bytes a member may expand to. mcaplace stores its archives uncompressed;
# numpy's savez_compressed of real numbers shrinks them by a few times at most, while a member of zeros
# deflates a thousandfold: a small file that would decompress to gigabytes is refused before it is.
MAX_EXPANSION = 64
NPY_HEADER = 4096  # room for an .npy member's header


def npy_bytes(dtype: str, shape) -> int:
    """The most an .npy member of `dtype` and `shape` holds, its header included."""
    return math.prod(int(n) for n in shape) * np.dtype(dtype).itemsize + NPY_HEADER


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An .npz archive whose bytes depend only on the arrays (fixed member times, sorted names)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def _member_header(zf: zipfile.ZipFile, member: zipfile.ZipInfo) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from a member's .npy header, checked against the bytes the member really holds,
    before any array is read: a header may claim any size."""
    with zf.open(member) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"member {member.filename}: unsupported .npy version {version}")
        header = f.tell()
    if dtype.hasobject:
        raise ValueError(f"member {member.filename}: object arrays are refused")
    claimed = math.prod(shape) * dtype.itemsize
    if claimed != member.file_size - header:
        raise ValueError(f"member {member.filename}: its header says {dtype}{list(shape)} ({claimed} bytes) "
                         f"but it holds {member.file_size - header} bytes")
    return tuple(int(n) for n in shape), dtype


def read_npz(data: bytes, max_bytes: int, declared: dict | None = None) -> dict[str, np.ndarray]:
    """Arrays of an .npz; never unpickles. Refuses archives that would expand past `max_bytes`, members whose
    header does not fit their size, and, with `declared` ({name: {"dtype", "shape"}}), any member whose
    name, dtype or shape differs from its declaration, all before reading an array."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = zf.infolist()
            if len(members) > MAX_MEMBERS:
                raise ValueError(f"archive of {len(members)} members (at most {MAX_MEMBERS})")
            # From the archive's directory alone, before a byte is decompressed: each member's name, what
            # it would expand to, whether it is declared; then their total.
            for m in members:
                if not m.filename.endswith(".npy"):
                    raise ValueError(f"member {m.filename} is not an .npy array")
                if m.compress_type != zipfile.ZIP_STORED and m.file_size > MAX_EXPANSION * m.compress_size + NPY_HEADER:
                    raise ValueError(f"member {m.filename} would expand {m.file_size // max(m.compress_size, 1)} "
                                     f"times its {m.compress_size} bytes (at most {MAX_EXPANSION})")
                if declared is not None and not isinstance(declared.get(m.filename[:-4]), dict):
                    raise ValueError(f"arrays do not match the description: {m.filename[:-4]} is not declared")
            if sum(m.file_size for m in members) > max_bytes:
                raise ValueError(f"archive would expand to {sum(m.file_size for m in members)} bytes "
                                 f"(at most {max_bytes})")
            for m in members:
                name = m.filename[:-4]
                want = declared.get(name) if declared is not None else None
                shape, dtype = _member_header(zf, m)
                if want is not None:
                    if want.get("dtype") != str(dtype) or want.get("shape") != list(shape):
                        raise ValueError(f"array {name} is {dtype}{list(shape)}, "
                                         f"declared {want.get('dtype')}{want.get('shape')}")
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, TypeError, SyntaxError,
            tokenize.TokenError, RecursionError, NotImplementedError) as exc:
        # numpy parses an .npy header with ast and, for old headers, tokenize: damage raises their errors;
        # zipfile says NotImplementedError for a compression method a damaged member names.
        raise ValueError(f"unreadable array archive ({type(exc).__name__}: {str(exc)[:200]})") from None
