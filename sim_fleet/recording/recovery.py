"""Turns partial episode files left by a killed process into valid, finished MCAP files.

A partial file holds the header, the ``episode`` metadata and every chunk closed before the
process died; the last chunk may be cut short. Recovery keeps every record up to the last
complete chunk, drops the truncated tail, and writes a finished file with the metadata
preserved, a ``recovery`` metadata record as the marker, and an ``episode_end`` record. The
new file is written beside the partial, fsynced and renamed into place before the partial is
removed, so a crash during recovery loses nothing.
"""

from __future__ import annotations

import datetime as dt
import fcntl
import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Channel, Schema

from sim_fleet.recording import channels as ch
from sim_fleet.recording.mcap_scan import (
    RawRecord,
    read_channel,
    read_chunk,
    read_message,
    read_metadata,
    read_schema,
    scan_records,
)
from sim_fleet.recording.mcap_writer import ChunkedMcapWriter
from sim_fleet.recording.storage import PARTIAL_SUFFIX, fsync_directory

_RECOVERING_SUFFIX = ".recovering"


@dataclass(frozen=True, slots=True)
class RecoveredEpisode:
    """An episode rebuilt from a partial file.

    Attributes:
        episode_id: the episode's id (from its metadata, else the file name).
        path: absolute path of the new ``.mcap`` file.
        relpath: path relative to the episodes directory, with ``/`` separators.
        bytes: file size in [bytes].
        sha256: hex SHA-256 of the file.
        frame_count: complete robot frames kept.
        message_count: messages kept on all channels.
        duration_s: time between the first and the last kept frame in [s].
        outcome: the outcome, if the process got as far as recording one.
        metadata: the ``episode`` metadata record (robot, task, seed, ...), {} if it was lost.
        dropped_bytes: bytes of the partial after the last complete chunk, not recovered.
    """

    episode_id: str
    path: Path
    relpath: str
    bytes: int
    sha256: str
    frame_count: int
    message_count: int
    duration_s: float
    outcome: str | None
    metadata: dict[str, str]
    dropped_bytes: int


@dataclass
class _Salvage:
    """What survives of a partial file."""

    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    # (channel id, sequence, log time [ns], publish time [ns], data)
    messages: list[tuple[int, int, int, int, bytes]] = field(default_factory=list)
    kept_bytes: int = 0


def recover_partials(episodes_dir: str | os.PathLike[str]) -> list[RecoveredEpisode]:
    """Recovers every orphaned ``*.mcap.partial`` under ``episodes_dir``.

    Partial files still locked by a live recorder are left alone, as are partials whose
    finished file already exists. Returns the recovered episodes, oldest path first.
    """
    root = Path(episodes_dir)
    recovered = []
    for partial in sorted(root.rglob(f"*.mcap{PARTIAL_SUFFIX}")):
        episode = recover_partial(partial, root)
        if episode is not None:
            recovered.append(episode)
    return recovered


def recover_partial(partial: Path, episodes_dir: Path) -> RecoveredEpisode | None:
    """Recovers one partial file; None if it is still being written or already finished."""
    final = partial.with_name(partial.name.removesuffix(PARTIAL_SUFFIX))
    with open(partial, "rb") as source:
        try:
            fcntl.flock(source.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return None  # a live recorder holds it
        if final.exists():
            return None
        data = source.read()
        ended_at = dt.datetime.fromtimestamp(os.fstat(source.fileno()).st_mtime, dt.UTC)
        salvage = _salvage(data)
        temp = final.with_name(final.name + _RECOVERING_SUFFIX)
        with open(temp, "wb") as target:
            writer = ChunkedMcapWriter(target)
            summary = _write_recovered(writer, salvage, partial.name, len(data), ended_at)
            target.flush()
            os.fsync(target.fileno())
        os.rename(temp, final)
        fsync_directory(final.parent)
        partial.unlink()
        fsync_directory(final.parent)
    episode = dict(next((m for name, m in salvage.metadata if name == ch.EPISODE_METADATA), {}))
    return RecoveredEpisode(
        episode_id=episode.get("episode_id") or final.name.removesuffix(".mcap"),
        path=final.resolve(),
        relpath=final.relative_to(episodes_dir).as_posix(),
        bytes=writer.bytes_written,
        sha256=writer.sha256_hex,
        frame_count=summary.frame_count,
        message_count=summary.message_count,
        duration_s=summary.duration_s,
        outcome=summary.outcome,
        metadata=episode,
        dropped_bytes=len(data) - salvage.kept_bytes,
    )


def _salvage(data: bytes) -> _Salvage:
    """Everything up to the first incomplete or corrupt record."""
    salvage = _Salvage()
    try:
        records = list(scan_records(data))
    except ValueError:
        return salvage  # not even the magic made it to disk
    salvage.kept_bytes = min(len(data), 8)
    for record in records:
        if not _keep(record, salvage):
            break
        salvage.kept_bytes = record.offset + 9 + len(record.body)
    return salvage


def _keep(record: RawRecord, salvage: _Salvage) -> bool:
    """Adds one record's content to ``salvage``; False where the usable data ends."""
    if record.opcode == Opcode.CHUNK:
        try:
            chunk = read_chunk(record.body)
        except ValueError:
            return False  # the truncated or torn trailing chunk
        salvage.schemas.update((s.id, s) for s in chunk.schemas)
        salvage.channels.update((c.id, c) for c in chunk.channels)
        salvage.messages.extend(chunk.messages)
    elif record.opcode == Opcode.METADATA:
        metadata = read_metadata(record.body)
        salvage.metadata.append((metadata.name, metadata.metadata))
    elif record.opcode == Opcode.SCHEMA:
        schema = read_schema(record.body)
        salvage.schemas[schema.id] = schema
    elif record.opcode == Opcode.CHANNEL:
        channel = read_channel(record.body)
        salvage.channels[channel.id] = channel
    elif record.opcode == Opcode.MESSAGE:
        salvage.messages.append(read_message(record.body))
    elif record.opcode in (Opcode.DATA_END, Opcode.FOOTER):
        return False  # the data section is complete; the summary is rebuilt anyway
    return True


@dataclass(frozen=True, slots=True)
class _Summary:
    message_count: int
    frame_count: int
    duration_s: float
    outcome: str | None


def _write_recovered(
    writer: ChunkedMcapWriter,
    salvage: _Salvage,
    source_name: str,
    source_bytes: int,
    ended_at: dt.datetime,
) -> _Summary:
    writer.start()
    end = next((m for name, m in salvage.metadata if name == ch.EPISODE_END_METADATA), {})
    for name, metadata in salvage.metadata:
        if name != ch.EPISODE_END_METADATA:
            writer.add_metadata(name, metadata)

    schema_ids = {
        old: writer.register_schema(s.name, s.encoding, s.data)
        for old, s in sorted(salvage.schemas.items())
    }
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    for old, channel in sorted(salvage.channels.items()):
        channel_ids[old] = writer.register_channel(
            channel.topic,
            channel.message_encoding,
            schema_ids.get(channel.schema_id, 0),
            channel.metadata,
        )
        topics[old] = channel.topic
    frame_times: dict[str, list[int]] = {topic: [] for topic in ch.FRAME_TOPICS}
    kept = 0
    for channel_id, sequence, log_time, publish_time, payload in salvage.messages:
        new_id = channel_ids.get(channel_id)
        if new_id is None:
            continue  # its channel record was lost with a dropped chunk
        writer.add_message(new_id, log_time, payload, publish_time, sequence)
        writer.close_chunk_if_due(log_time, max_age_ns=1 << 62)
        kept += 1
        times = frame_times.get(topics[channel_id])
        if times is not None:
            times.append(log_time)

    joint_times = frame_times[ch.JOINT_STATES_TOPIC]
    frame_count = min(len(times) for times in frame_times.values())
    duration_s = (joint_times[frame_count - 1] - joint_times[0]) / 1e9 if frame_count else 0.0
    outcome = end.get("outcome") or None
    writer.add_metadata(
        ch.RECOVERY_METADATA,
        {
            "recovered_at": dt.datetime.now(dt.UTC).isoformat(),
            "source": source_name,
            "source_bytes": str(source_bytes),
            "dropped_bytes": str(source_bytes - salvage.kept_bytes),
            "kept_messages": str(kept),
        },
    )
    writer.add_metadata(
        ch.EPISODE_END_METADATA,
        {
            "outcome": outcome or "",
            "ended_at": end.get("ended_at") or ended_at.isoformat(),
            "frame_count": str(frame_count),
            "duration_s": repr(duration_s),
            "recovered": "true",
        },
    )
    writer.finish()
    return _Summary(kept, frame_count, duration_s, outcome)
