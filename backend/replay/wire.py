"""The replay payload on the wire: a small JSON header and one blob of float32 arrays.

Layout (all integers little-endian)::

    b"DFRP"  u32 header length H  header (UTF-8 JSON, H bytes)  padding to 8  blob

The header's ``arrays`` lists each array as ``{"name", "dtype": "float32", "shape",
"offset"}``, ``offset`` in bytes from the start of the blob; the arrays are C-ordered
(row-major) and 8-byte aligned, so a browser reads each as a ``Float32Array`` view of the
response buffer with no copy, and frame ``k`` of ``qpos`` is the slice ``[k*n, (k+1)*n)``.
Everything else (events, markers, cameras, episode facts) is in the header.

Why this and not JSON: a 60 s episode (3000 frames) is 0.9 MB of float32 here, 155 kB
gzipped; the same numbers as JSON lists are 4.4 MB (410 kB gzipped) to parse, and
base64 inside JSON is 1.2 MB (180 kB gzipped) plus a decoding pass. Pure functions, no I/O.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Any

import numpy as np
import orjson

MAGIC = b"DFRP"
FORMAT = "dfactory.replay/1"
_PREFIX = struct.Struct("<4sI")
_ALIGN = 8


class PayloadError(ValueError):
    """Bytes that are not a replay payload (wrong magic, cut short, bad header)."""


def _pad(n: int) -> int:
    return (-n) % _ALIGN


def encode_payload(header: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """The payload bytes of ``header`` (JSON-serializable) and ``arrays``.

    Each array is stored as little-endian float32; ``header["arrays"]`` is set to their
    layout and ``header["format"]`` to ``FORMAT``.
    """
    layout: list[dict[str, Any]] = []
    parts: list[bytes] = []
    offset = 0
    for name, array in arrays.items():
        data = np.ascontiguousarray(array, dtype="<f4").tobytes()
        layout.append(
            {"name": name, "dtype": "float32", "shape": list(array.shape), "offset": offset}
        )
        parts.append(data + b"\0" * _pad(len(data)))
        offset += len(parts[-1])
    body = orjson.dumps({**header, "format": FORMAT, "arrays": layout})
    start = _PREFIX.size + len(body)
    return _PREFIX.pack(MAGIC, len(body)) + body + b" " * _pad(start) + b"".join(parts)


def decode_payload(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The header and the arrays (float32, read-only views of ``data``) of a payload.

    Raises:
        PayloadError: if ``data`` is not a payload of this format.
    """
    if len(data) < _PREFIX.size:
        raise PayloadError("replay payload is cut short")
    magic, length = _PREFIX.unpack_from(data, 0)
    if magic != MAGIC:
        raise PayloadError(f"not a replay payload: magic {magic!r}, expected {MAGIC!r}")
    end = _PREFIX.size + length
    try:
        header: dict[str, Any] = orjson.loads(data[_PREFIX.size : end])
    except orjson.JSONDecodeError as error:
        raise PayloadError(f"replay payload header is not JSON: {error}") from error
    if header.get("format") != FORMAT:
        raise PayloadError(f"replay payload format {header.get('format')!r}, expected {FORMAT!r}")
    blob = memoryview(data)[end + _pad(end) :]
    arrays: dict[str, np.ndarray] = {}
    for entry in header["arrays"]:
        shape = tuple(entry["shape"])
        count = int(np.prod(shape)) if shape else 1
        if entry["offset"] + 4 * count > len(blob):
            raise PayloadError(f"replay payload array {entry['name']!r} is cut short")
        flat = np.frombuffer(blob, dtype="<f4", count=count, offset=entry["offset"])
        arrays[entry["name"]] = flat.reshape(shape)
    return header, arrays
