"""MCAP chunks, decompressed within limits and read one record at a time.

The `mcap` library decompresses a chunk to the size the chunk claims (lz4 to whatever the data expands
to), reads an unknown compression as uncompressed bytes, and turns the whole chunk into a list of records
before the first is used: 32 KB of zstd can so become a gigabyte of tiny records. Here a chunk is refused,
with the limit named, when it claims or expands to more than MAX_CHUNK_BYTES or holds more than
MAX_CHUNK_RECORDS records, and its records are parsed lazily.
"""

from __future__ import annotations

import io
import zlib
from typing import Iterator

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema

MAX_CHUNK_BYTES = 1 << 28    # 256 MiB uncompressed: writers use 1-8 MiB chunks (ROS 2: 1 MiB by default)
MAX_CHUNK_RECORDS = 1 << 20  # a 4 MiB chunk of 1 kHz IMU messages holds about 30,000


class ChunkError(ValueError):
    """A damaged chunk (its size or CRC does not match, an unknown compression); the message says which."""


class ChunkLimitError(ChunkError):
    """A chunk beyond the limits (a decompression bomb); the message names the limit."""


def check_claim(uncompressed_size: int) -> None:
    """A chunk that claims more than a recording's chunk may hold is a bomb, refused before it is read."""
    if uncompressed_size > MAX_CHUNK_BYTES:
        raise ChunkLimitError(f"a chunk claims {uncompressed_size} bytes uncompressed, more than the "
                              f"{MAX_CHUNK_BYTES} a recording's chunk may hold")


def chunk_bytes(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed, never more than MAX_CHUNK_BYTES, checked against its CRC."""
    check_claim(chunk.uncompressed_size)
    if chunk.compression == "":
        data = bytes(chunk.data)
    elif chunk.compression == "zstd":
        import zstandard

        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as reader:
            data = _bounded(reader.read, "zstd")
    elif chunk.compression == "lz4":
        data = _bounded(_lz4_reader(chunk.data), "lz4")
    else:
        raise ChunkError(f"a chunk names an unknown compression {chunk.compression[:32]!r}")
    if len(data) != chunk.uncompressed_size:
        raise ChunkError(f"a chunk holds {len(data)} bytes uncompressed, not the {chunk.uncompressed_size} it claims")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ChunkError("a chunk's CRC does not match its contents")
    return data


def _lz4_reader(data: bytes):
    import lz4.frame

    decompressor, pending = lz4.frame.LZ4FrameDecompressor(), [data]

    def read(n: int) -> bytes:  # the compressed bytes are given once; later calls drain what is buffered
        if decompressor.eof:
            return b""
        return decompressor.decompress(pending.pop() if pending else b"", max_length=n)
    return read


def _bounded(read, name: str) -> bytes:
    parts: list[bytes] = []
    total = 0
    while True:
        part = read(min(1 << 22, MAX_CHUNK_BYTES + 1 - total))
        if not part:
            return b"".join(parts)
        parts.append(part)
        total += len(part)
        if total > MAX_CHUNK_BYTES:
            raise ChunkLimitError(f"the {name} data of a chunk expands to more than the {MAX_CHUNK_BYTES} bytes a "
                                  f"recording's chunk may hold")


def chunk_records(chunk: Chunk) -> Iterator[Channel | Schema | Message]:
    """The schemas, channels and messages of a chunk, one at a time (other records skipped)."""
    data = chunk_bytes(chunk)
    stream = ReadDataStream(io.BytesIO(data))
    end, count = len(data), 0
    while stream.count < end:
        count += 1
        if count > MAX_CHUNK_RECORDS:
            raise ChunkLimitError(f"a chunk holds more than the {MAX_CHUNK_RECORDS} records a recording's chunk may hold")
        opcode, length = stream.read1(), stream.read8()
        if length > end - stream.count:
            raise ChunkError("a record runs past the end of its chunk")
        if opcode == Opcode.MESSAGE:
            yield Message.read(stream, length)
        elif opcode == Opcode.CHANNEL:
            yield Channel.read(stream)
        elif opcode == Opcode.SCHEMA:
            yield Schema.read(stream)
        else:
            stream.read(length)
