"""A tolerant reader of MCAP records, for recovery and the fast episode reader.

``scan_records`` walks the top level of a possibly truncated file and stops at the first
record that is cut short; ``read_chunk`` decompresses a chunk and splits it into schemas,
channels and messages with ``struct`` (the ``mcap`` library's record classes parse the rare
schema, channel and metadata records).
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Metadata, Schema

from sim_fleet.recording.mcap_writer import CHUNK_FIELDS, MAGIC

_RECORD_PREFIX = struct.Struct("<BQ")
# channel id, sequence, log time, publish time
_MESSAGE_FIELDS = struct.Struct("<HIQQ")


@dataclass(frozen=True, slots=True)
class RawRecord:
    """One top-level record: its opcode and body (without the 9-byte opcode/length prefix)."""

    opcode: int
    body: memoryview
    offset: int


def scan_records(data: bytes | memoryview) -> Iterator[RawRecord]:
    """Yields the top-level records of an MCAP file in order, stopping at the first one cut
    off by the end of ``data`` or at the footer.

    Raises:
        ValueError: if ``data`` does not start with the MCAP magic.
    """
    view = memoryview(data)
    if bytes(view[: len(MAGIC)]) != MAGIC:
        raise ValueError("not an MCAP file: the MCAP magic is missing")
    position = len(MAGIC)
    end = len(view)
    while position + _RECORD_PREFIX.size <= end:
        opcode, length = _RECORD_PREFIX.unpack_from(view, position)
        body_start = position + _RECORD_PREFIX.size
        if body_start + length > end:
            return
        yield RawRecord(opcode, view[body_start : body_start + length], position)
        if opcode == Opcode.FOOTER:
            return
        position = body_start + length


@dataclass(frozen=True, slots=True)
class ChunkRecords:
    """The decompressed, CRC-checked records inside one chunk."""

    schemas: list[Schema]
    channels: list[Channel]
    # (channel id, sequence, log time [ns], publish time [ns], data)
    messages: list[tuple[int, int, int, int, bytes]]


def read_chunk(body: memoryview) -> ChunkRecords:
    """Decompresses a chunk record body and splits it into schemas, channels and messages.

    Raises:
        ValueError: if the chunk is cut short, uses an unknown compression, or fails its CRC.
    """
    _start, _end, size, crc = CHUNK_FIELDS.unpack_from(body, 0)
    position = CHUNK_FIELDS.size
    (name_len,) = struct.unpack_from("<I", body, position)
    compression = bytes(body[position + 4 : position + 4 + name_len]).decode()
    position += 4 + name_len
    (data_len,) = struct.unpack_from("<Q", body, position)
    position += 8
    if position + data_len > len(body):
        raise ValueError("chunk is cut short")
    compressed = body[position : position + data_len]
    try:
        if compression == "zstd":
            raw = zstandard.ZstdDecompressor().decompress(compressed, max_output_size=size)
        elif compression == "":
            raw = bytes(compressed)
        else:
            raise ValueError(f"unsupported chunk compression {compression!r}; expected zstd")
    except zstandard.ZstdError as error:
        raise ValueError(f"chunk does not decompress: {error}") from error
    if crc and zlib.crc32(raw) != crc:
        raise ValueError("chunk CRC mismatch")
    return _split_chunk(raw)


def _split_chunk(raw: bytes) -> ChunkRecords:
    schemas: list[Schema] = []
    channels: list[Channel] = []
    messages: list[tuple[int, int, int, int, bytes]] = []
    unpack_prefix = _RECORD_PREFIX.unpack_from
    unpack_message = _MESSAGE_FIELDS.unpack_from
    view = memoryview(raw)
    position = 0
    end = len(raw)
    while position < end:
        opcode, length = unpack_prefix(raw, position)
        body_start = position + _RECORD_PREFIX.size
        position = body_start + length
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = unpack_message(raw, body_start)
            messages.append(
                (channel_id, sequence, log_time, publish_time, raw[body_start + 22 : position])
            )
        elif opcode == Opcode.SCHEMA:
            schemas.append(read_schema(view[body_start:position]))
        elif opcode == Opcode.CHANNEL:
            channels.append(read_channel(view[body_start:position]))
    return ChunkRecords(schemas, channels, messages)


def _stream(body: memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(body)))


def read_metadata(body: memoryview) -> Metadata:
    """Parses a metadata record body."""
    metadata: Metadata = Metadata.read(_stream(body))
    return metadata


def read_schema(body: memoryview) -> Schema:
    """Parses a schema record body."""
    schema: Schema = Schema.read(_stream(body))
    return schema


def read_channel(body: memoryview) -> Channel:
    """Parses a channel record body."""
    channel: Channel = Channel.read(_stream(body))
    return channel


def read_message(body: memoryview) -> tuple[int, int, int, int, bytes]:
    """Parses a message record body: (channel id, sequence, log time, publish time, data)."""
    channel_id, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(body, 0)
    return channel_id, sequence, log_time, publish_time, bytes(body[_MESSAGE_FIELDS.size :])
