"""Datasets for the policy tests: a real recorded one and a small learnable one.

`recorded_dataset` goes the whole way a user's data goes: synthetic demonstrations written
by the real recorder, the dataset builder, `load_training_frames`. `toy_frames` builds a
`TrainingFrames` in memory whose chunks are a smooth function of the observation, with the
workcell's joint count and objects, so a tiny network can fit it in seconds and its
policies can act on a real `World`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim_fleet.frames import FrameBatch, RobotFrame
from sim_fleet.robot import model
from workers.datasets.stats import column_stats
from workers.datasets.synthetic import motion_frames, record_synthetic_episodes
from workers.datasets.training_view import TrainingFrames, load_training_frames
from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
from workers.vn import VNParams
from workers.vn_synthetic import mixed_style_demonstrations

TOY_TASK = "pick_place"
TOY_OBJECTS = ("cube",)


def recorded_dataset(root: Path, n_episodes: int = 6, seed: int = 0) -> TrainingFrames:
    """Record ``n_episodes`` demonstrations under ``root`` and build their VN dataset."""
    files = record_synthetic_episodes(root / "episodes", n_episodes, seed=seed)
    out = root / "dataset"
    out.mkdir()
    build_vn_dataset(
        [EpisodeSource(f.episode_id, f.path) for f in files],
        VNParams(rate_hz=10.0),
        out,
        name="recorded",
        task="synthetic",
        dataset_id="d-recorded",
    )
    return load_training_frames(out)


def recorded_frames(n_episodes: int, seed: int = 0) -> list[list[RobotFrame]]:
    """The frames `recorded_dataset` recorded, episode by episode (same seed, same frames)."""
    return [motion_frames(m) for m in mixed_style_demonstrations(n_episodes, seed=seed)]


def frame_batch(frames: list[RobotFrame]) -> FrameBatch:
    """Stack frames into a batch, as `World.frame_batch` does for robots."""
    return FrameBatch(
        t_s=np.array([f.t_s for f in frames]),
        **{
            name: np.stack([getattr(f, name) for f in frames])
            for name in (
                "qpos",
                "qvel",
                "ee_pos",
                "ee_quat",
                "gripper",
                "target_pos",
                "target_quat",
                "object_pos",
                "object_quat",
                "clamped",
            )
        },
    )


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
    z = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], axis=-1)


def toy_frames(
    n_episodes: int = 6, length: int = 30, seed: int = 0, with_rewards: bool = False
) -> TrainingFrames:
    """Episodes where both hands sweep an arc set by the cube's position.

    The phase t / T is joint 0, so the next H targets follow from the observation alone.
    Rewards (when asked): r_t = quality_e / T with quality_e = e (episode e's index).
    """
    rng = np.random.default_rng(seed)
    n_joints = len(model.joint_names())
    rows: dict[str, list[np.ndarray]] = {}
    for e in range(n_episodes):
        cube = np.array([0.5, 0.0, 0.78]) + rng.uniform(-0.1, 0.1, 3) * [1, 1, 0]
        phase = np.arange(length) / length
        arc = np.stack([np.cos(np.pi * phase), np.sin(np.pi * phase), phase], axis=1)
        ee = np.stack([cube + 0.15 * arc * [1, 1, 0.5], cube + 0.15 * arc * [-1, 1, 0.5]], 1)
        quat = _yaw_quat(np.stack([phase, -phase], axis=1))
        target_next = np.minimum(np.arange(length) + 1, length - 1)
        gripper = np.stack([1 - phase, phase], axis=1)
        qpos = np.zeros((length, n_joints))
        qpos[:, 0] = phase
        qpos[:, 1:4] = cube
        columns = {
            "observation.qpos": qpos,
            "observation.ee_pos": ee.reshape(length, 6),
            "observation.ee_quat": quat.reshape(length, 8),
            "observation.gripper": gripper,
            "observation.object_pos": np.tile(cube, (length, 1)),
            "observation.object_quat": np.tile([1.0, 0, 0, 0], (length, 1)),
            "action.target_pos": ee[target_next].reshape(length, 6),
            "action.target_quat": quat[target_next].reshape(length, 8),
            "action.gripper": gripper[target_next],
            "task_index": np.zeros((length, 1)),
            "subtask_index": (phase[:, None] * 3).astype(int).astype(float),
        }
        if with_rewards:
            columns["reward"] = np.full((length, 1), e / length)
        for name, value in columns.items():
            rows.setdefault(name, []).append(np.asarray(value, dtype=np.float32))
    columns = {name: np.concatenate(parts) for name, parts in rows.items()}
    starts = np.arange(n_episodes + 1, dtype=np.int64) * length
    episode_index = np.repeat(np.arange(n_episodes, dtype=np.int64), length)
    return TrainingFrames(
        columns=columns,
        episode_index=episode_index,
        frame_index=np.tile(np.arange(length, dtype=np.int64), n_episodes),
        source_frame=np.tile(np.arange(length, dtype=np.int64), n_episodes),
        episode_ids=[f"toy-{e}" for e in range(n_episodes)],
        episode_starts=starts,
        frame_period_s=0.1,
        stats={name: column_stats(block) for name, block in columns.items()},
        manifest={"dataset_id": "d-toy", "name": "toy", "task": TOY_TASK},
        tasks=[TOY_TASK],
        object_names=list(TOY_OBJECTS),
        subtasks=["pick", "place"],
        R=np.arange(n_episodes, dtype=np.float64) if with_rewards else None,
    )
