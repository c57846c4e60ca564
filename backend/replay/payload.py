"""What a replay carries: an episode read from its file, cut to what the player draws.

``replay_payload`` turns ``EpisodeData`` (``sim_fleet.episode_reader``) into the header
and arrays of the wire format (``backend.replay.wire``). Times are the file's episode
time in [s] (``t_s``: simulation time since the episode's reset, the clock of every event
and marker); positions in [m] in the world frame; quaternions (w, x, y, z). Pure: no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim_fleet.episode_reader import EpisodeData

# Arrays of the payload, each with a leading frame axis T.
ARRAY_NAMES = (
    "t_s",
    "qpos",
    "object_pos",
    "object_quat",
    "target_pos",
    "target_quat",
    "gripper",
    "target_clamped",
)


@dataclass(frozen=True)
class CameraTrack:
    """One recorded camera: its name, image format and frame times (N,) in [s]."""

    name: str
    format: str
    t_s: Sequence[float]


def frame_rate_hz(t_s: np.ndarray) -> float:
    """Recording rate in [Hz] from frame times (T,) in [s]: the inverse of the median
    frame period, 0 for fewer than two frames."""
    if t_s.shape[0] < 2:
        return 0.0
    period = float(np.median(np.diff(t_s)))
    return round(1.0 / period, 3) if period > 0 else 0.0


def _tutor_id(metadata: Mapping[str, str]) -> int | None:
    raw = metadata.get("tutor", "")
    return int(raw) if raw.isdigit() else None


def markers(episode: EpisodeData, subtasks: Sequence[str]) -> dict[str, list[dict[str, Any]]]:
    """The subtask markers of the file by source: ``tutor`` (pressed while recording) and
    ``sim`` (detected by the simulator), each ``{index, name, t_s}`` in time order.

    A tutor's marker keeps the index it was recorded with (its ordinal); a detected one
    gets its subtask's index in ``subtasks`` (the task's list), else its ordinal.
    """
    out: dict[str, list[dict[str, Any]]] = {"tutor": [], "sim": []}
    for event in episode.subtask_markers:
        source = "sim" if event.data.get("source") == "sim" else "tutor"
        name = event.data.get("name")
        if source == "sim" and name in subtasks:
            index = subtasks.index(name)
        else:
            index = int(event.data.get("index", len(out[source])))
        out[source].append({"index": index, "name": name, "t_s": event.t_s})
    return out


def replay_payload(
    episode: EpisodeData,
    *,
    subtasks: Sequence[str] = (),
    cameras: Sequence[CameraTrack] = (),
    blind: bool = False,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The header and arrays of one episode's replay.

    Args:
        episode: the episode as read from its file.
        subtasks: the task's subtask names, in order (indexes the detected markers).
        cameras: the recorded cameras and their frame times.
        blind: leave out the tutor and the outcome (``tutor_id`` and ``outcome`` are null,
            outcome events dropped), for comparisons judged without knowing either.

    Returns:
        (header, arrays): the header's fields are episode_id, task, robot_id, mode,
        started_at, recovered, blind, tutor_id, outcome, fps, frame_count, duration_s,
        start_s and end_s (times of the first and last frame), joint_names, object_names,
        events ``[{t_s, kind, data}]``, markers ``{tutor, sim}`` and cameras
        ``[{name, format, t_s}]``; the arrays are ``ARRAY_NAMES``: t_s (T,), qpos (T, n),
        object_pos (T, m, 3), object_quat (T, m, 4), target_pos (T, 2, 3), target_quat
        (T, 2, 4), gripper (T, 2) in [0, 1] and target_clamped (T, 2) as 0/1.
    """
    meta = episode.metadata
    t_s = episode.t_s
    events = [
        {"t_s": e.t_s, "kind": e.kind, "data": e.data}
        for e in episode.events
        if not (blind and e.kind == "outcome")
    ]
    header: dict[str, Any] = {
        "episode_id": episode.episode_id,
        "task": meta.get("task", ""),
        "robot_id": meta.get("robot", ""),
        "mode": meta.get("mode", ""),
        "started_at": meta.get("started_at", ""),
        "recovered": episode.recovered,
        "blind": blind,
        "tutor_id": None if blind else _tutor_id(meta),
        "outcome": None if blind else episode.outcome,
        "fps": frame_rate_hz(t_s),
        "frame_count": episode.frame_count,
        "duration_s": episode.duration_s,
        "start_s": float(t_s[0]) if episode.frame_count else 0.0,
        "end_s": float(t_s[-1]) if episode.frame_count else 0.0,
        "joint_names": list(episode.joint_names),
        "object_names": list(episode.object_names),
        "events": events,
        "markers": markers(episode, subtasks),
        "cameras": [
            {"name": c.name, "format": c.format, "t_s": [float(t) for t in c.t_s]} for c in cameras
        ],
    }
    arrays = {
        "t_s": t_s,
        "qpos": episode.qpos,
        "object_pos": episode.object_pos,
        "object_quat": episode.object_quat,
        "target_pos": episode.target_pos,
        "target_quat": episode.target_quat,
        "gripper": episode.gripper,
        "target_clamped": episode.target_clamped.astype(np.float32),
    }
    return header, arrays
