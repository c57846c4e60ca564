"""Observation and action features: layout, rotations, chunks, and train/live agreement."""

from __future__ import annotations

import numpy as np
import pytest

from sim_fleet.robot.ik import quat_normalize
from tests.workers.train.support import frame_batch, recorded_frames
from workers.datasets.synthetic import OBJECT_NAMES as RECORDED_OBJECTS
from workers.datasets.training_view import TrainingFrames
from workers.train.features import (
    FeatureError,
    FeatureLayout,
    action_anchor,
    actions_from_columns,
    build_layout,
    chunk_rows,
    decode_actions,
    episode_end_rows,
    object_rows,
    observation_from_columns,
    observation_from_frames,
    quat_to_rot6,
    rot6_to_quat,
)


def test_rot6_round_trips_quaternions_of_either_sign() -> None:
    rng = np.random.default_rng(0)
    q = quat_normalize(rng.normal(size=(50, 4)))
    assert np.allclose(quat_to_rot6(q), quat_to_rot6(-q))
    back = rot6_to_quat(quat_to_rot6(q))
    assert np.allclose(np.abs(np.sum(back * q, axis=-1)), 1.0, atol=1e-9)
    # A perturbed 6-D rotation still decodes to a unit quaternion near the original.
    noisy = rot6_to_quat(quat_to_rot6(q) + 0.01 * rng.normal(size=(50, 6)))
    assert np.allclose(np.linalg.norm(noisy, axis=-1), 1.0)
    assert np.all(np.abs(np.sum(noisy * q, axis=-1)) > 0.99)


def test_layout_widths_follow_the_dataset(recorded: TrainingFrames) -> None:
    layout = build_layout(recorded, horizon=16, use_subtask=True)
    n, m = recorded.columns["observation.qpos"].shape[1], len(recorded.object_names)
    assert layout.obs_dim == n + 6 + 12 + 2 + 9 * m + len(recorded.tasks) + layout.subtask_count
    assert layout.subtask_count == len(recorded.subtasks) + 1
    assert FeatureLayout.from_dict(layout.to_dict()) == layout
    obs = observation_from_columns(layout, recorded.columns)
    actions = actions_from_columns(layout, recorded.columns)
    assert obs.shape == (recorded.frame_count, layout.obs_dim) and obs.dtype == np.float32
    assert actions.shape == (recorded.frame_count, 20)
    # Normalized dims are centred on the dataset: qpos, ee_pos and object_pos means ~ 0.
    assert np.abs(obs[:, : n + 6].mean(axis=0)).max() < 1e-3


def test_actions_decode_back_to_the_dataset_targets(recorded: TrainingFrames) -> None:
    layout = build_layout(recorded, horizon=16, use_subtask=False)
    pos, quat, gripper = decode_actions(layout, actions_from_columns(layout, recorded.columns))
    n = recorded.frame_count
    assert np.allclose(pos.reshape(n, 6), recorded.columns["action.target_pos"], atol=1e-5)
    target = recorded.columns["action.target_quat"].reshape(n, 2, 4)
    assert np.allclose(np.abs(np.sum(quat * target, axis=-1)), 1.0, atol=1e-5)
    assert np.allclose(gripper, recorded.columns["action.gripper"], atol=1e-5)


def test_relative_chunks_decode_back_to_the_dataset_targets(recorded: TrainingFrames) -> None:
    """A relative layout's chunks are taken from the hands at the observed frame; adding the
    live hands back (as `act` does) gives the recorded world-frame targets."""
    layout = build_layout(recorded, horizon=8, use_subtask=False, relative=True)
    assert FeatureLayout.from_dict(layout.to_dict()) == layout
    n, m = recorded.frame_count, len(recorded.object_names)
    assert layout.obs_dim == build_layout(recorded, 8, False).obs_dim + 6 * m
    ee = recorded.columns["observation.ee_pos"].reshape(n, 2, 3)
    anchor = action_anchor(layout, ee)
    rows = np.arange(0, n, 7)
    chunk, _ = chunk_rows(
        rows, episode_end_rows(recorded.episode_index, recorded.episode_starts), 8
    )
    relative = actions_from_columns(layout, recorded.columns)[chunk] - anchor[rows][:, None]
    pos, _, _ = decode_actions(layout, relative + action_anchor(layout, ee[rows])[:, None])
    target = recorded.columns["action.target_pos"].reshape(n, 2, 3)[chunk]
    assert np.allclose(pos, target, atol=1e-5)
    # Moving the hands and objects together leaves what the policy sees of objects alone.
    obs = observation_from_columns(layout, recorded.columns)
    moved = dict(recorded.columns)
    shift = np.array([0.03, -0.02, 0.0])
    moved["observation.ee_pos"] = (ee + shift).reshape(n, 6)
    objects = recorded.columns["observation.object_pos"].reshape(n, m, 3)
    moved["observation.object_pos"] = (objects + shift).reshape(n, 3 * m)
    start = sum(width for name, width in layout.segments[:6])
    rel = slice(start, start + 6 * m)
    assert layout.segments[6] == ("object_rel", 6 * m)
    assert np.allclose(observation_from_columns(layout, moved)[:, rel], obs[:, rel], atol=1e-5)


def test_a_layout_without_joints_or_world_object_positions_ignores_them(
    recorded: TrainingFrames,
) -> None:
    """The default policy observes the hands and the objects from the hands, not the joints
    nor where the objects lie in the world: changing those changes nothing it sees."""
    layout = build_layout(recorded, 8, False, relative=True, joints=False, absolute_objects=False)
    assert FeatureLayout.from_dict(layout.to_dict()) == layout
    n, m = recorded.frame_count, len(recorded.object_names)
    full = build_layout(recorded, 8, False, relative=True)
    assert layout.obs_dim == full.obs_dim - layout.joint_count - 3 * m
    names = [name for name, _ in layout.segments]
    assert "qpos" not in names and "object_pos" not in names and "object_rel" in names
    obs = observation_from_columns(layout, recorded.columns)
    assert obs.shape == (n, layout.obs_dim) and np.all(np.isfinite(obs))
    moved = dict(recorded.columns)
    moved["observation.qpos"] = recorded.columns["observation.qpos"] + 0.1
    assert np.array_equal(observation_from_columns(layout, moved), obs)
    assert not np.array_equal(
        observation_from_columns(full, moved), observation_from_columns(full, recorded.columns)
    )


def test_training_and_live_observations_agree(recorded: TrainingFrames) -> None:
    """The same robot state gives the same observation from the dataset and from frames."""
    layout = build_layout(recorded, horizon=16, use_subtask=True)
    episodes = recorded_frames(len(recorded.episode_ids))
    from_dataset = observation_from_columns(layout, recorded.columns)
    for e in (0, len(episodes) - 1):
        rows = recorded.episode_rows(e)
        live = frame_batch([episodes[e][k] for k in recorded.source_frame[rows]])
        # The world holds the objects in another order, with an extra one.
        world_names = ("extra", *reversed(RECORDED_OBJECTS))
        live.object_pos = np.concatenate(
            [np.zeros_like(live.object_pos[:, :1]), live.object_pos[:, ::-1]], axis=1
        )
        live.object_quat = np.concatenate(
            [np.ones_like(live.object_quat[:, :1]), live.object_quat[:, ::-1]], axis=1
        )
        task = recorded.columns["task_index"][rows, 0].astype(int)
        subtask = recorded.columns["subtask_index"][rows, 0].astype(int)
        obs = observation_from_frames(layout, live, task, object_rows(layout, world_names), subtask)
        np.testing.assert_allclose(obs, from_dataset[rows], atol=1e-4)


def test_the_sign_of_a_quaternion_changes_nothing(recorded: TrainingFrames) -> None:
    layout = build_layout(recorded, horizon=16, use_subtask=False)
    flipped = dict(recorded.columns)
    flipped["observation.ee_quat"] = -recorded.columns["observation.ee_quat"]
    np.testing.assert_allclose(
        observation_from_columns(layout, flipped),
        observation_from_columns(layout, recorded.columns),
    )


def test_chunks_pad_with_the_last_frame_of_the_episode() -> None:
    starts = np.array([0, 5, 8])
    ends = episode_end_rows(np.array([0] * 5 + [1] * 3), starts)
    rows, pad = chunk_rows(np.array([0, 3, 6]), ends, horizon=4)
    assert rows.tolist() == [[0, 1, 2, 3], [3, 4, 4, 4], [6, 7, 7, 7]]
    assert pad.tolist() == [[False] * 4, [False, False, True, True], [False, False, True, True]]


def test_missing_columns_and_objects_are_named(recorded: TrainingFrames) -> None:
    layout = build_layout(recorded, horizon=16, use_subtask=False)
    with pytest.raises(FeatureError, match="left_cube"):
        object_rows(layout, ("cube", "right_cube"))
    with pytest.raises(FeatureError, match="unknown task"):
        layout.task_index(["handover"])
    columns = {k: v for k, v in recorded.columns.items() if k != "observation.object_pos"}
    stripped = TrainingFrames(**{**recorded.__dict__, "columns": columns})
    with pytest.raises(FeatureError, match=r"observation\.object_pos"):
        build_layout(stripped, horizon=16, use_subtask=False)
