"""Camera frames of an episode file: the compressed images on ``/camera/{name}``.

The fleet records each enabled camera as ``foxglove.CompressedImage`` JSON messages (the
image base64 in ``data``; see ``sim_fleet.cameras``). ``read_camera_frames`` collects the
colour cameras' images in time order; depth (``/camera/{name}/depth``) and raw
(``/camera/{name}/raw``) channels are left out, the replay shows what a person looks at.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field

import orjson
from mcap.opcode import Opcode

from sim_fleet.recording.mcap_scan import read_channel, read_chunk, read_metadata, scan_records

_PREFIX = "/camera/"


@dataclass
class CameraFrames:
    """One camera's recorded images.

    Attributes:
        name: the camera (``head_cam``, ``left_wrist_cam``, ...).
        format: image format of the frames (jpeg, png, ...).
        t_s: (N,) frame times in [s] of episode time, ascending.
        images: (N,) the encoded images.
    """

    name: str
    format: str
    t_s: list[float] = field(default_factory=list)
    images: list[bytes] = field(default_factory=list)


def _camera_name(topic: str) -> str | None:
    if not topic.startswith(_PREFIX):
        return None
    name = topic.removeprefix(_PREFIX)
    return name if name and "/" not in name else None


def has_camera_channels(data: bytes) -> bool:
    """Whether the file's summary lists a colour camera channel; True when the file has no
    summary (recovered from a partial), so its chunks must be read to know."""
    summary = False
    for record in scan_records(data):
        if record.opcode == Opcode.DATA_END:
            summary = True
        elif summary and record.opcode == Opcode.CHANNEL:
            if _camera_name(read_channel(record.body).topic) is not None:
                return True
        elif record.opcode == Opcode.FOOTER:
            return False
    return not summary


def read_camera_frames(data: bytes) -> list[CameraFrames]:
    """The colour cameras of an episode file, by name, with their frames in time order.

    Args:
        data: the whole MCAP file.

    Raises:
        ValueError: if ``data`` is not an MCAP file or a chunk is damaged.
    """
    start_ns = 0
    topics: dict[int, str] = {}
    found: dict[str, CameraFrames] = {}
    raw: dict[str, list[tuple[int, bytes]]] = {}
    for record in scan_records(data):
        if record.opcode == Opcode.METADATA:
            parsed = read_metadata(record.body)
            if parsed.name == "episode":
                start_ns = int(parsed.metadata.get("started_at_ns", "0"))
        elif record.opcode == Opcode.CHUNK:
            chunk = read_chunk(record.body)
            for channel in chunk.channels:
                topics[channel.id] = channel.topic
            for channel_id, _seq, log_time, _pub, payload in chunk.messages:
                name = _camera_name(topics.get(channel_id, ""))
                if name is not None:
                    raw.setdefault(name, []).append((log_time, payload))
    for name, messages in sorted(raw.items()):
        messages.sort(key=lambda m: m[0])
        decoded = orjson.loads(b"[" + b",".join(m for _, m in messages) + b"]")
        frames = found[name] = CameraFrames(name, str(decoded[0].get("format", "jpeg")))
        for (log_time, _), message in zip(messages, decoded, strict=True):
            frames.t_s.append((log_time - start_ns) / 1e9)
            frames.images.append(base64.b64decode(message["data"]))
    return list(found.values())
