"""Reads a recorded episode file into numpy arrays.

``read_episode`` is what the API (summary stats), the velocity-normalization job and the
labeling replay use. It walks the file's records in order (no index needed, so recovered
files read the same way) and decodes each per-frame channel in one vectorized batch
(``FrameCodec.decode``), which reads a 60 s episode (3000 frames) in tens of milliseconds.

Arrays use the conventions of ``sim_fleet.frames``: world frame, metres, radians, seconds,
arm 0 left and 1 right, quaternions (w, x, y, z). Numbers are stored as float32, so values
read back agree with what was recorded to about 7 significant digits.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.opcode import Opcode

from sim_fleet.recording import channels as ch
from sim_fleet.recording.frame_codec import FrameCodec
from sim_fleet.recording.mcap_scan import read_channel, read_chunk, read_metadata, scan_records

__all__ = ["EpisodeData", "RecordedCommand", "RecordedEvent", "read_episode"]


@dataclass(frozen=True, slots=True)
class RecordedCommand:
    """A command as applied: simulation time ``t_s`` [s], sender ``seq`` and ``session``,
    shard-clock ``arrival_time_s`` [s] and the command ``payload``."""

    t_s: float
    seq: int
    session: str
    arrival_time_s: float
    payload: dict[str, Any]


@dataclass(frozen=True, slots=True)
class RecordedEvent:
    """A task event at simulation time ``t_s`` [s]: ``kind`` is subtask, outcome,
    intervention or mode; ``data`` is what the recorder was given."""

    t_s: float
    kind: str
    data: dict[str, Any]


@dataclass(slots=True)
class EpisodeData:
    """One episode, frame-aligned. T frames, n joints, m objects.

    Attributes:
        episode_id: the episode's id.
        metadata: the ``episode`` metadata record (robot, task, seed, tutor, mode, model
            and code version, started_at, ...), all values strings.
        end: the ``episode_end`` record (outcome, ended_at, frame_count, duration_s), or {}.
        recovery: the ``recovery`` record if the file was recovered from a partial, else None.
        joint_names: (n,) names of the ``qpos`` columns.
        object_names: (m,) names of the object rows.
        t_s: (T,) simulation time since reset in [s].
        qpos, qvel: (T, n) joint positions [rad or m] and velocities [rad/s or m/s].
        ee_pos, ee_quat: (T, 2, 3) end-effector positions [m], (T, 2, 4) orientations.
        target_pos, target_quat: (T, 2, 3) commanded targets [m], (T, 2, 4) orientations.
        gripper: (T, 2) gripper opening in [0, 1].
        target_clamped: (T, 2) True where the target was clamped to the workspace.
        object_pos, object_quat: (T, m, 3) object positions [m], (T, m, 4) orientations.
        commands: applied commands in time order.
        events: task events in time order.
    """

    episode_id: str
    metadata: dict[str, str]
    end: dict[str, str]
    recovery: dict[str, str] | None
    joint_names: tuple[str, ...]
    object_names: tuple[str, ...]
    t_s: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    target_pos: np.ndarray
    target_quat: np.ndarray
    gripper: np.ndarray
    target_clamped: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    commands: list[RecordedCommand] = field(default_factory=list)
    events: list[RecordedEvent] = field(default_factory=list)

    @property
    def frame_count(self) -> int:
        """Number of frames T."""
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        """Time between the first and the last frame in [s]."""
        return float(self.t_s[-1] - self.t_s[0]) if self.frame_count else 0.0

    @property
    def recovered(self) -> bool:
        """True if the file was rebuilt from a partial left by a killed process."""
        return self.recovery is not None

    @property
    def outcome(self) -> str | None:
        """The episode's outcome (success, failure, ...), or None if it has none."""
        if self.end.get("outcome"):
            return self.end["outcome"]
        outcomes = [e for e in self.events if e.kind == "outcome"]
        return str(outcomes[-1].data.get("outcome")) if outcomes else None

    @property
    def subtask_markers(self) -> list[RecordedEvent]:
        """The subtask marker events, in time order."""
        return [e for e in self.events if e.kind == "subtask"]

    def events_of(self, kind: str) -> list[RecordedEvent]:
        """Events of one kind (subtask, outcome, intervention, mode), in time order."""
        return [e for e in self.events if e.kind == kind]

    @property
    def intervention(self) -> np.ndarray:
        """(T,) True on the frames a supervisor drove: from each intervention's ``start``
        event to its ``end`` (or the episode's end), as LeRobot's ``intervention`` feature."""
        flags = np.zeros(self.frame_count, dtype=bool)
        start: float | None = None
        for event in self.events_of("intervention"):
            if event.data.get("phase") == "start":
                start = event.t_s if start is None else start
            elif start is not None:
                flags |= (self.t_s >= start) & (self.t_s < event.t_s)
                start = None
        if start is not None:
            flags |= self.t_s >= start
        return flags


def read_episode(path: str | os.PathLike[str]) -> EpisodeData:
    """Reads an episode file written by ``EpisodeRecorder`` (finished or recovered).

    Raises:
        ValueError: if the file is not an MCAP file or its frame messages do not have the
            layout its metadata describes.
    """
    data = Path(path).read_bytes()
    metadata: dict[str, dict[str, str]] = {}
    topics: dict[int, str] = {}
    by_topic: dict[str, list[tuple[int, bytes]]] = {}
    for record in scan_records(data):
        if record.opcode == Opcode.METADATA:
            parsed = read_metadata(record.body)
            metadata[parsed.name] = parsed.metadata
        elif record.opcode == Opcode.CHANNEL:
            channel = read_channel(record.body)
            topics[channel.id] = channel.topic
        elif record.opcode == Opcode.CHUNK:
            chunk = read_chunk(record.body)
            for channel in chunk.channels:
                topics[channel.id] = channel.topic
            for channel_id, _seq, log_time, _pub, payload in chunk.messages:
                by_topic.setdefault(topics[channel_id], []).append((log_time, payload))
    # A file recovered from a partial that never got its metadata to disk has none; it
    # then has no frames either, and reads as an empty episode.
    episode = metadata.get(ch.EPISODE_METADATA, {})
    start_ns = int(episode.get("started_at_ns", "0"))
    joint_names = tuple(orjson.loads(episode.get("joint_names", "[]")))
    object_names = tuple(orjson.loads(episode.get("object_names", "[]")))
    frames = _decode_frames(by_topic, start_ns, joint_names, object_names)
    commands = [
        RecordedCommand(
            t_s=float(m["t_s"]),
            seq=int(m["seq"]),
            session=str(m["session"]),
            arrival_time_s=float(m["arrival_time_s"]),
            payload=m["payload"],
        )
        for m in _load_all(by_topic.get(ch.COMMANDS_TOPIC, []))
    ]
    events: list[RecordedEvent] = []
    for topic in ch.EVENT_TOPICS.values():
        events += [
            RecordedEvent(t_s=float(m["t_s"]), kind=str(m["kind"]), data=m["data"])
            for m in _load_all(by_topic.get(topic, []))
        ]
    events.sort(key=lambda e: e.t_s)
    commands.sort(key=lambda c: c.t_s)
    return EpisodeData(
        episode_id=episode.get("episode_id", Path(path).name.removesuffix(".mcap")),
        metadata=episode,
        end=metadata.get(ch.EPISODE_END_METADATA, {}),
        recovery=metadata.get(ch.RECOVERY_METADATA),
        joint_names=joint_names,
        object_names=object_names,
        commands=commands,
        events=events,
        **frames,
    )


def _load_all(messages: Sequence[tuple[int, bytes]]) -> list[Any]:
    """Decodes many JSON messages with one parser call."""
    if not messages:
        return []
    loaded: list[Any] = orjson.loads(b"[" + b",".join(m for _, m in messages) + b"]")
    return loaded


def _decode_frames(
    by_topic: dict[str, list[tuple[int, bytes]]],
    start_ns: int,
    joint_names: tuple[str, ...],
    object_names: tuple[str, ...],
) -> dict[str, np.ndarray]:
    tf = by_topic.get(ch.TF_TOPIC, [])
    joints = by_topic.get(ch.JOINT_STATES_TOPIC, [])
    arm = by_topic.get(ch.ARM_STATUS_TOPIC, [])
    # The recorder keeps a frame's three messages in one chunk, so the counts agree; the
    # minimum guards against files cut elsewhere.
    count = min(len(tf), len(joints), len(arm))
    log_times = np.fromiter((t for t, _ in joints[:count]), dtype=np.int64, count=count)
    arrays = FrameCodec(joint_names, object_names).decode(
        [m for _, m in tf[:count]], [m for _, m in joints[:count]], [m for _, m in arm[:count]]
    )
    return {"t_s": (log_times - start_ns) / 1e9, **arrays}
