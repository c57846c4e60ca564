"""A chunked MCAP writer with a fast message path.

The ``mcap`` library's ``Writer`` costs about 7 µs per message in pure Python, which is more
than a fleet shard can spend (5000 frames/s on one core, three messages per frame). This
writer keeps the library's record classes for everything that happens once per chunk or once
per file (header, schemas, channels, chunk and metadata indexes, statistics, summary, footer)
and replaces only the per-message path with one ``struct`` pack, kept in a list of pieces
joined when the chunk closes (a growing ``bytearray`` copies itself on every reallocation).
Many frames' records can be built at once with numpy (``message_header`` and
``fill_message_headers``) and appended with ``add_message_records``.
The files it writes are ordinary indexed MCAP files: ``mcap.reader.make_reader`` and Foxglove
read them.

Chunk boundaries are chosen by the caller (``close_chunk_if_due``), so all messages of one
robot frame always land in the same chunk and crash recovery never keeps half a frame.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "dfactory-recorder/1"

# opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_PREFIX = struct.Struct("<BQHIQQ")
_pack_message_prefix = _MESSAGE_PREFIX.pack
_MESSAGE_OPCODE = int(Opcode.MESSAGE)
_MESSAGE_FIELDS_LEN = 2 + 4 + 8 + 8
_RECORD_PREFIX = struct.Struct("<BQ")
# message start time, message end time, uncompressed size, uncompressed CRC
CHUNK_FIELDS = struct.Struct("<QQQI")
_MESSAGE_INDEX_PREFIX = struct.Struct("<BQHI")
_ZSTD = b"zstd"
# Where the per-message fields lie in a message record's header, in [bytes].
_LENGTH_AT, _SEQUENCE_AT, _LOG_TIME_AT = 1, 11, 15


def message_header(channel_id: int) -> bytes:
    """The header of a message record on ``channel_id``, with its length, sequence and
    times left 0 for `fill_message_headers`."""
    return _pack_message_prefix(_MESSAGE_OPCODE, 0, channel_id, 0, 0, 0)


def fill_message_headers(
    records: np.ndarray,
    starts: Sequence[int],
    sizes: Sequence[int],
    log_times: np.ndarray,
    sequences: np.ndarray,
) -> None:
    """Fills in the headers of G rows of message records at once: the bytes
    ``ChunkedMcapWriter.add_message`` appends for each message in turn.

    Args:
        records: (G, W) uint8 rows of records, each header from `message_header` and
            followed by its message; changed in place.
        starts: where each record of a row starts, in [bytes].
        sizes: the length of each record's message in [bytes].
        log_times: (G,) log time (and publish time) of each row's messages in [ns].
        sequences: (G,) sequence number of each row's messages.
    """
    count, width = records.shape
    for start, size in zip(starts, sizes, strict=True):
        length = np.ndarray(
            (count,), dtype="<u8", buffer=records, offset=start + _LENGTH_AT, strides=(width,)
        )
        length[:] = _MESSAGE_FIELDS_LEN + size
        sequence = np.ndarray(
            (count,), dtype="<u4", buffer=records, offset=start + _SEQUENCE_AT, strides=(width,)
        )
        sequence[:] = sequences
        # Log time and publish time lie side by side.
        times = np.ndarray(
            (count, 2),
            dtype="<u8",
            buffer=records,
            offset=start + _LOG_TIME_AT,
            strides=(width, 8),
        )
        times[:] = log_times[:, None]


@dataclass(slots=True)
class _OpenChunk:
    """Records of the chunk being built, uncompressed, plus its message index."""

    # The records' bytes in order, joined once when the chunk closes: appending to one
    # growing bytearray costs more (its reallocations copy it again and again).
    records: list[bytes | memoryview] = field(default_factory=list)
    size: int = 0  # total length of ``records`` in [bytes]
    # Flat [channel id, log time, offset, channel id, log time, offset, ...]: one list
    # extend per message is the cheapest index to keep in Python.
    index: list[int] = field(default_factory=list)

    @property
    def message_count(self) -> int:
        return len(self.index) // 3


class ChunkedMcapWriter:
    """Writes an indexed, zstd-chunked MCAP file to a binary stream.

    Args:
        stream: an open binary file; the writer never closes it.
        chunk_size: uncompressed chunk size in [bytes] above which ``close_chunk_if_due``
            closes the chunk.
        zstd_level: zstd compression level for chunks (1 is fastest).

    After each chunk the stream is flushed to the OS, so a killed process leaves every
    closed chunk on disk.
    """

    def __init__(self, stream: BinaryIO, chunk_size: int = 1 << 20, zstd_level: int = 1) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=zstd_level, write_checksum=True)
        self._sha256 = hashlib.sha256()
        self._position = 0
        self._chunk = _OpenChunk()
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_message_counts: dict[int, int] = {}
        self._message_start_time = -1
        self._message_end_time = 0
        self.finished = False

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the stream so far."""
        return self._position

    @property
    def sha256_hex(self) -> str:
        """SHA-256 of every byte written so far (the whole file once finished)."""
        return self._sha256.hexdigest()

    @property
    def message_count(self) -> int:
        """Messages added so far, in closed chunks and the open one."""
        return sum(self._channel_message_counts.values()) + self._chunk.message_count

    def start(self, profile: str = "") -> None:
        """Writes the magic and the header record."""
        builder = RecordBuilder()
        Header(profile=profile, library=LIBRARY).write(builder)
        self._write(MAGIC + builder.end())

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Adds a schema to the open chunk and the summary; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._append_to_chunk(schema)
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Adds a channel to the open chunk and the summary; returns its id (1, 2, ...)."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._append_to_chunk(channel)
        return channel.id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Appends one message to the open chunk. Times in [ns]; this is the hot path."""
        chunk = self._chunk
        chunk.index.extend((channel_id, log_time, chunk.size))
        chunk.records.append(
            _pack_message_prefix(
                _MESSAGE_OPCODE,
                _MESSAGE_FIELDS_LEN + len(data),
                channel_id,
                sequence,
                log_time,
                publish_time,
            )
        )
        chunk.records.append(data)
        chunk.size += _MESSAGE_PREFIX.size + len(data)

    def add_message_records(
        self,
        records: bytes | memoryview,
        channel_ids: Sequence[int],
        log_time: int,
        offsets: Sequence[int],
    ) -> None:
        """Appends message records (see `fill_message_headers`) to the open chunk: the same
        bytes and index as ``add_message`` of each message in turn. ``offsets`` [bytes] are
        where each record starts in ``records``; times in [ns]."""
        chunk = self._chunk
        base = chunk.size
        if len(channel_ids) == 3:  # a robot frame's three messages, unrolled: the hot path
            (c0, c1, c2), (o0, o1, o2) = channel_ids, offsets
            chunk.index += (
                c0,
                log_time,
                base + o0,
                c1,
                log_time,
                base + o1,
                c2,
                log_time,
                base + o2,
            )
        else:
            for channel_id, offset in zip(channel_ids, offsets, strict=True):
                chunk.index += (channel_id, log_time, base + offset)
        chunk.records.append(records)
        chunk.size += len(records)

    def close_chunk_if_due(self, now_ns: int, max_age_ns: int) -> bool:
        """Closes the open chunk once it holds more than ``chunk_size`` bytes or its first
        message is more than ``max_age_ns`` older than ``now_ns`` (both in [ns]).

        Returns True if it closed the chunk."""
        chunk = self._chunk
        if chunk.size > self._chunk_size or (chunk.index and now_ns - chunk.index[1] > max_age_ns):
            self.close_chunk()
            return True
        return False

    def close_chunk(self) -> None:
        """Compresses and writes the open chunk and its message indexes, then flushes.

        A chunk without messages is kept open, so schemas and channels registered up front
        travel with the first messages.
        """
        chunk = self._chunk
        if not chunk.index:
            return
        index = np.asarray(chunk.index, dtype=np.uint64).reshape(-1, 3)
        start_time = int(index[:, 1].min())
        end_time = int(index[:, 1].max())
        raw = b"".join(chunk.records)
        compressed = self._compressor.compress(raw)
        body_len = CHUNK_FIELDS.size + 4 + len(_ZSTD) + 8 + len(compressed)
        chunk_start = self._position
        # The chunk CRC is left 0 (allowed by MCAP): the zstd frame carries its own
        # checksum, which is cheaper to compute than a CRC-32 over the raw records.
        self._write(
            _RECORD_PREFIX.pack(Opcode.CHUNK, body_len)
            + CHUNK_FIELDS.pack(start_time, end_time, len(raw), 0)
            + struct.pack("<I", len(_ZSTD))
            + _ZSTD
            + struct.pack("<Q", len(compressed))
        )
        self._write(compressed)
        chunk_length = self._position - chunk_start

        index_start = self._position
        index_offsets: dict[int, int] = {}
        index_records: list[bytes] = []
        index_len = 0
        for channel_id in dict.fromkeys(index[:, 0].tolist()):
            rows = index[index[:, 0] == channel_id, 1:]
            # Readers binary-search message indexes, so entries go in log-time order.
            rows = rows[np.argsort(rows[:, 0], kind="stable")]
            entries = rows.astype("<u8").tobytes()
            record = (
                _MESSAGE_INDEX_PREFIX.pack(
                    Opcode.MESSAGE_INDEX, 2 + 4 + len(entries), channel_id, len(entries)
                )
                + entries
            )
            index_offsets[channel_id] = index_start + index_len
            index_records.append(record)
            index_len += len(record)
            counts = self._channel_message_counts
            counts[channel_id] = counts.get(channel_id, 0) + len(rows)
        self._write(b"".join(index_records))

        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start_time,
                message_end_time=end_time,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=index_len,
                compression=_ZSTD.decode(),
                compressed_size=len(compressed),
                uncompressed_size=len(raw),
            )
        )
        if self._message_start_time < 0 or start_time < self._message_start_time:
            self._message_start_time = start_time
        self._message_end_time = max(self._message_end_time, end_time)
        self._chunk = _OpenChunk()
        self._stream.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Writes a metadata record (outside any chunk) and flushes it to the OS."""
        builder = RecordBuilder()
        Metadata(name=name, metadata=data).write(builder)
        record = builder.end()
        self._metadata_indexes.append(
            MetadataIndex(offset=self._position, length=len(record), name=name)
        )
        self._write(record)
        self._stream.flush()

    def finish(self) -> None:
        """Closes the last chunk and writes the data end, summary, footer and closing magic."""
        if self.finished:
            return
        if self._chunk.message_count == 0:
            # Schemas and channels without a message after them still belong in the file;
            # MCAP allows them in the data section outside chunks.
            self._flush_records_outside_chunk()
        self.close_chunk()
        builder = RecordBuilder()
        DataEnd(data_section_crc=0).write(builder)
        self._write(builder.end())

        summary_start = self._position
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []
        groups: list[tuple[Opcode, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        for opcode, records in groups:
            if not records:
                continue
            group_start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=summary.count - group_start,
                )
            )
        summary_offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        summary_bytes = summary.end()
        footer_fields = struct.pack(
            "<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start
        )
        summary_crc = zlib.crc32(footer_fields, zlib.crc32(summary_bytes))
        builder = RecordBuilder()
        Footer(
            summary_start=summary_start,
            summary_offset_start=summary_offset_start,
            summary_crc=summary_crc,
        ).write(builder)
        self._write(summary_bytes + builder.end() + MAGIC)
        self._stream.flush()
        self.finished = True

    def _statistics(self) -> Statistics:
        return Statistics(
            message_count=sum(self._channel_message_counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=max(self._message_start_time, 0),
            message_end_time=self._message_end_time,
            channel_message_counts=dict(sorted(self._channel_message_counts.items())),
        )

    def _append_to_chunk(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        record = builder.end()
        self._chunk.records.append(record)
        self._chunk.size += len(record)

    def _flush_records_outside_chunk(self) -> None:
        if self._chunk.records:
            self._write(b"".join(self._chunk.records))
        self._chunk = _OpenChunk()

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._sha256.update(data)
        self._position += len(data)
