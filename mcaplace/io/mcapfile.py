"""One MCAP file's records: channels, messages in log-time order, metadata, attachments (`McapFile`, what a
Recording holds).

Any MCAP file is accepted. A file whose summary is missing (truncated while recording) is read linearly up
to the damage, with a warning saying how much was read; damage inside an indexed file is an error.
"""

from __future__ import annotations

import heapq
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from mcaplace.errors import McaplaceError
from mcaplace.io.chunks import ChunkError, ChunkLimitError, check_claim, chunk_records

logger = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
_REORDER_WINDOW = 4096  # messages held back to restore log-time order when reading without an index


@dataclass
class ChannelInfo:
    id: int
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    message_count: int | None
    metadata: dict


class McapFile:
    """One MCAP file's records (what a Recording holds): channels, messages in log-time order, metadata,
    attachments. Every method may raise McaplaceError."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise McaplaceError(self.path, "no such file")
        if self.path.is_dir():
            raise McaplaceError(self.path, "is a folder, not an MCAP file")
        self.size = self.path.stat().st_size
        self._file = open(self.path, "rb")
        if self._file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            self._file.close()
            raise McaplaceError(self.path, "not an MCAP file (bad magic bytes)")
        self._file.seek(0)
        # No record can be larger than the file: bounds what a corrupt length field can make us allocate.
        self._limit = max(self.size, 1024)
        self.summary = None
        self.truncated: str | None = None
        try:
            self._seeking = SeekingReader(self._file, record_size_limit=self._limit)
            self.summary = self._seeking.get_summary()
        except Exception:  # noqa: BLE001 - any failure here means the end of the file is damaged
            self.summary = None
        self.indexed = self.summary is not None and len(self.summary.chunk_indexes) > 0
        if self.summary is not None and self.indexed:
            # A chunk is decompressed whole: one that claims more than a recording's chunks ever hold is a
            # bomb (32 KB of zstd can claim a gigabyte), refused before it is read.
            try:  # from the index, before any work: the same check as each chunk's when it is read
                check_claim(max(c.uncompressed_size for c in self.summary.chunk_indexes))
            except ChunkLimitError as exc:
                self._file.close()
                raise McaplaceError(self.path, str(exc)) from None
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] | None = None
        self._linear_attachments: list[Attachment] | None = None
        self._linear_metadata: list[Metadata] | None = None
        if self.summary is not None:
            self._schemas = dict(self.summary.schemas)
            self._channels = dict(self.summary.channels)
            if self.summary.statistics is not None:
                self._counts = dict(self.summary.statistics.channel_message_counts)
        if self.summary is None or not self._channels:
            try:
                self._scan()
            except BaseException:  # a bomb or a signal while scanning: the file is not left open
                self._file.close()
                raise

    # -- context manager -------------------------------------------------------------------------------
    def close(self) -> None:
        self._file.close()

    # -- linear reading (no index) ---------------------------------------------------------------------
    def _linear_records(self) -> Iterator:
        """Every record from the start, stopping at the first damage with a warning (once). Schemas and
        channels are learnt on the way."""
        self._file.seek(0)
        # Chunks are read here, within limits and one record at a time (mcaplace.io.chunks), not by the library.
        reader = StreamReader(self._file, record_size_limit=self._limit, emit_chunks=True)
        messages = 0
        try:
            for outer in reader.records:
                for record in chunk_records(outer) if isinstance(outer, Chunk) else (outer,):
                    if isinstance(record, Message):
                        messages += 1
                    elif isinstance(record, Schema):
                        self._schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self._channels[record.id] = record
                    yield record
        except ChunkLimitError as exc:  # not damage: a file made to exhaust memory
            raise McaplaceError(self.path, str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - damaged bytes: keep what was read
            position = self._file.tell()
            note = (f"damaged or truncated at about byte {position} of {self.size}; "
                    f"read {messages} messages before it ({type(exc).__name__})")
            if self.truncated is None:
                logger.warning("%s: %s", self.path, note)
            self.truncated = note

    def _scan(self) -> None:
        """Without a usable summary: learn channels, counts, attachments and metadata in one pass."""
        counts: dict[int, int] = {}
        attachments, metadata = [], []
        for record in self._linear_records():
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            elif isinstance(record, Attachment):
                attachments.append(record)
            elif isinstance(record, Metadata):
                metadata.append(record)
        self._counts = counts
        self._linear_attachments, self._linear_metadata = attachments, metadata

    # -- channels --------------------------------------------------------------------------------------
    def channels(self) -> list[ChannelInfo]:
        out = []
        for cid, ch in sorted(self._channels.items()):
            schema = self._schemas.get(ch.schema_id)
            out.append(ChannelInfo(cid, ch.topic, schema.name if schema else "", schema.encoding if schema else "",
                                   ch.message_encoding, None if self._counts is None else self._counts.get(cid, 0),
                                   dict(ch.metadata)))
        return out

    def channel_records(self) -> list[tuple[Schema | None, Channel]]:
        """Each channel's record and its schema's, as a player re-publishes them before their messages."""
        return [(self._schemas.get(ch.schema_id), ch) for _, ch in sorted(self._channels.items())]

    # -- messages --------------------------------------------------------------------------------------
    def iter_messages(self, topics: list[str] | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) in log-time order."""
        wanted = None if topics is None else set(topics)
        if self.indexed:
            count = 0
            try:
                for item in self._indexed_messages(wanted):
                    count += 1
                    yield item
            except McaplaceError:
                raise
            except ChunkError as exc:
                raise McaplaceError(self.path, f"{exc} (after {count} messages)") from None
            except Exception as exc:  # noqa: BLE001
                raise McaplaceError(self.path, f"corrupt data after {count} messages ({type(exc).__name__}: {exc})") from None
            # Fewer messages than the index counts (a chunk left out by a damaged index): the index's
            # own statistics tell.
            if self._counts is not None:
                expected = sum(n for cid, n in self._counts.items() if cid in self._channels and
                               (wanted is None or self._channels[cid].topic in wanted))
                if count < expected:
                    raise McaplaceError(self.path, f"damaged: {count} of the {expected} messages its index lists "
                                                   "could be read (a chunk cannot be decoded)")
            return
        heap: list = []
        order = 0
        for record in self._linear_records():
            if isinstance(record, Message):
                channel = self._channels.get(record.channel_id)
                if channel is None or (wanted is not None and channel.topic not in wanted):
                    continue
                heapq.heappush(heap, (record.log_time, order, record))
                order += 1
                if len(heap) > _REORDER_WINDOW:
                    yield self._item(heapq.heappop(heap)[2])
        while heap:
            yield self._item(heapq.heappop(heap)[2])

    def _indexed_messages(self, wanted: set[str] | None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Messages in log-time order through the chunk index, as the library's SeekingReader merges them
        (chunks opened in order of their first message time; ties in file order), each chunk read by
        mcaplace.io.chunks."""
        ids = None if wanted is None else {cid for cid, c in self._channels.items() if c.topic in wanted}
        chunk_indexes = self.summary.chunk_indexes if self.summary is not None else []
        heap: list[tuple[int, int, int, int, Any]] = [(ci.message_start_time, 0, ci.chunk_start_offset, 0, ci) for ci in chunk_indexes
                if ids is None or not ci.message_index_offsets or ids & ci.message_index_offsets.keys()]
        heapq.heapify(heap)
        while heap:
            _, kind, offset, _, item = heapq.heappop(heap)
            if kind == 1:
                yield self._item(item)
                continue
            self._file.seek(item.chunk_start_offset + 1 + 8)  # past the record's opcode and length
            chunk = Chunk.read(ReadDataStream(self._file))
            for i, record in enumerate(chunk_records(chunk)):
                if isinstance(record, Message) and record.channel_id in self._channels and (
                        ids is None or record.channel_id in ids):
                    heapq.heappush(heap, (record.log_time, 1, offset, i, record))

    def _item(self, message: Message):
        channel = self._channels[message.channel_id]
        return self._schemas.get(channel.schema_id), channel, message

    # -- metadata and attachments ----------------------------------------------------------------------
    def metadata(self) -> dict[str, dict[str, str]]:
        if self._linear_metadata is not None:
            records = self._linear_metadata
        else:
            try:
                records = list(self._seeking.iter_metadata())
            except Exception as exc:  # noqa: BLE001
                raise McaplaceError(self.path, f"cannot read metadata ({type(exc).__name__}: {exc})") from None
        return {m.name: dict(m.metadata) for m in records}

    def attachments(self) -> list[Attachment]:
        if self._linear_attachments is not None:
            return list(self._linear_attachments)
        try:
            return list(self._seeking.iter_attachments())
        except Exception as exc:  # noqa: BLE001
            raise McaplaceError(self.path, f"cannot read attachments ({type(exc).__name__}: {exc})") from None

    def header(self) -> tuple[str, str]:
        """(library, profile) of the file's header."""
        try:
            h = self._seeking.get_header()
            return h.library, h.profile
        except Exception:  # noqa: BLE001 - a damaged header still lets the rest be listed
            return "", ""

    def time_range(self) -> tuple[int, int] | None:
        if self.summary is not None and self.summary.statistics is not None and self.summary.statistics.message_count:
            return self.summary.statistics.message_start_time, self.summary.statistics.message_end_time
        times = [m.log_time for _, _, m in self.iter_messages()]
        return (min(times), max(times)) if times else None
