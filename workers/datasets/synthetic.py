"""Episode files recorded from synthetic demonstrations, for the tests and `dfactory bench vn`.

`workers.vn_synthetic` gives the end-effector paths and gripper closures of mixed-style
operators; this module turns each into full `RobotFrame`s (joints, orientations, commanded
targets, objects) and writes them with the real `EpisodeRecorder`, so the files are the same
kind the fleet writes and the dataset job reads them through the same reader.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sim_fleet.frames import RobotFrame
from sim_fleet.recording import EpisodeRecorder, RecordedFile
from workers.vn import EpisodeMotion
from workers.vn_synthetic import mixed_style_demonstrations

JOINT_NAMES = (
    *(f"{arm}_joint{i}" for arm in ("left", "right") for i in range(1, 7)),
    "left_finger",
    "right_finger",
)
OBJECT_NAMES = ("left_cube", "right_cube")
# The commanded target leads the measured pose by a few control ticks.
TARGET_LEAD_FRAMES = 3


def _yaw_quats(yaw_rad: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) of rotations by `yaw_rad` about the world z axis."""
    half = 0.5 * yaw_rad
    return np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], -1)


def motion_frames(motion: EpisodeMotion) -> list[RobotFrame]:
    """One `RobotFrame` per sample of `motion`.

    Joints are a smooth function of the end-effector position, each hand turns about z with
    its sideways position, the target is the pose `TARGET_LEAD_FRAMES` ahead, and the gripper
    opening is 1 - closure (frames store 1 = open).
    """
    n = motion.t_s.shape[0]
    pos = motion.ee_pos
    yaw = 2.0 * pos[:, :, 1]
    quat = _yaw_quats(yaw)
    lead = np.minimum(np.arange(n) + TARGET_LEAD_FRAMES, n - 1)
    opening = 1.0 - motion.gripper
    arm_joints = np.concatenate([pos, np.sin(3.0 * pos)], axis=2).reshape(n, 12)
    qpos = np.concatenate([arm_joints, 0.04 * opening], axis=1)
    qvel = np.gradient(qpos, motion.t_s, axis=0)
    objects = np.stack([pos[0, 0] - [0.0, 0.0, 0.05], pos[0, 1] - [0.0, 0.0, 0.05]])
    object_quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(OBJECT_NAMES), 1))
    return [
        RobotFrame(
            t_s=float(motion.t_s[i]),
            qpos=qpos[i],
            qvel=qvel[i],
            ee_pos=pos[i],
            ee_quat=quat[i],
            gripper=opening[i],
            target_pos=pos[lead[i]],
            target_quat=quat[lead[i]],
            object_pos=objects,
            object_quat=object_quat,
        )
        for i in range(n)
    ]


def record_motion(
    episodes_dir: Path,
    episode_id: str,
    motion: EpisodeMotion,
    started_at: dt.datetime,
    task: str = "synthetic_pick_place",
    *,
    mode: str = "teleop",
    interventions: Sequence[tuple[float, float]] = (),
) -> RecordedFile:
    """Record `motion` as a finished episode file under `episodes_dir`; returns the file.

    mode: the file's ``mode`` metadata (teleop, or policy for an episode a policy drove).
    interventions: (start_s, end_s) spans [s] a supervisor drove, written as the shard
        writes a takeover and its hand-back: ``intervention`` events with phase ``start``
        and ``end`` at the first frame at or after each time.
    """
    metadata = {"robot": "synthetic", "task": task, "seed": 0, "tutor": "", "mode": mode}
    recorder = EpisodeRecorder.open(
        episodes_dir, episode_id, metadata, JOINT_NAMES, OBJECT_NAMES, started_at
    )
    events = sorted(
        [(start_s, "start") for start_s, _ in interventions]
        + [(end_s, "end") for _, end_s in interventions]
    )
    for frame in motion_frames(motion):
        while events and events[0][0] <= frame.t_s:
            _, phase = events.pop(0)
            body = {"phase": phase, "t_s": frame.t_s, "session": "synthetic-supervisor"}
            if phase == "start":
                body.update(supervisor_id=None, reason="synthetic", alarm_id=None)
            else:
                body.update(action="resume", outcome=None)
            recorder.write_event(frame.t_s, "intervention", body)
        recorder.write_frame(frame)
    return recorder.finish("success")


def record_synthetic_episodes(
    episodes_dir: Path,
    n_episodes: int,
    seed: int = 0,
    rate_hz: float = 50.0,
    started_at: dt.datetime | None = None,
) -> list[RecordedFile]:
    """Record `n_episodes` mixed-style demonstrations, one minute apart from `started_at`.

    Episode ids are `synthetic-{seed}-{k:05d}`; files land under `episodes_dir/yyyy/mm/dd/`.
    """
    start = started_at or dt.datetime(2025, 1, 1, tzinfo=dt.UTC)
    motions = mixed_style_demonstrations(n_episodes, seed=seed, rate_hz=rate_hz)
    return [
        record_motion(episodes_dir, f"synthetic-{seed}-{k:05d}", m, start + dt.timedelta(minutes=k))
        for k, m in enumerate(motions)
    ]
