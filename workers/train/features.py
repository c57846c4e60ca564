"""Observation and action arrays of a policy, from dataset columns or from live frames.

Observation (one row per frame, D wide), in this order:

    qpos              (n)   joint positions [rad] ([m] for gripper joints), normalized; only
                            with `FeatureLayout.joints`
    ee_pos            (6)   both grasp points [m], arm-major, normalized
    ee_rot6           (12)  both hand orientations as 6-D rotations (left as is)
    gripper           (2)   openings in [0, 1], normalized
    object_pos        (3m)  the dataset's objects [m] in `object_names` order, normalized;
                            only with `FeatureLayout.absolute_objects`
    object_rot6       (6m)  their orientations as 6-D rotations (left as is)
    object_rel        (6m)  with `FeatureLayout.relative`: each object's position from each
                            hand, object-major then arm, / `REL_SCALE_M`, clipped to
                            ±`REL_CLIP` (objects parked off the table saturate)
    task              (T)   one-hot of the task index in `tasks`
    subtask           (S)   one-hot of the subtask index (count of completed subtasks),
                            only with `PolicyConfig.use_subtask`

Action, per step of a chunk, per arm (left then right): target position (3) [m], normalized;
target orientation as a 6-D rotation (6); gripper opening command (1), normalized: 20 wide.
With `FeatureLayout.relative` the positions of a chunk are taken from the hands at the
observed frame (``target - ee_pos``, in the same normalized units, `action_anchor`): the
chunk then means "move this way", the same wherever the object lies, which is what lets a
hundred demonstrations cover the table.

A 6-D rotation is the first two columns of the rotation matrix (Zhou et al. 2019), read row
by row: continuous, unlike quaternions (q and -q) or Euler angles. Decoding re-orthogonalizes
with Gram-Schmidt. Normalization is (x - mean) / std with the dataset's ``stats.json``; dims
with std < `MIN_STD` keep std 1 so a constant column does not blow up.

Training (`observation_from_columns`) and execution (`observation_from_frames`) share
`assemble_observation`, so a policy sees the same numbers in both. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sim_fleet.frames import FrameBatch
from sim_fleet.robot.ik import mat_to_quat, quat_to_mat

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

ACTION_PER_ARM = 10
ACTION_DIM = 2 * ACTION_PER_ARM
MIN_STD = 1e-4
REL_SCALE_M = 0.1
REL_CLIP = 5.0
# Dataset columns the features read; each must have stats in stats.json.
OBS_COLUMNS = (
    "observation.qpos",
    "observation.ee_pos",
    "observation.ee_quat",
    "observation.gripper",
    "observation.object_pos",
    "observation.object_quat",
)
ACTION_COLUMNS = ("action.target_pos", "action.target_quat", "action.gripper")


class FeatureError(ValueError):
    """The dataset lacks a column or statistic the features need (named in the message)."""


class TrainingFramesLike(Protocol):
    """What the trainer reads of a dataset (`workers.datasets.training_view.TrainingFrames`).

    columns: column name -> (N, d) or (N,) array; episode_index: (N,) episode of each row;
    episode_ids: (E,); episode_starts: (E + 1,) first row of each episode, then N;
    frame_period_s: time between dataset frames [s]; stats: column -> {"mean": [...],
    "std": [...], ...}; tasks: task names `task_index` refers to; object_names: the objects
    of ``observation.object_pos`` in order; subtasks: the subtask names `subtask_index`
    counts; R: (E,) episode returns (NaN: none), or None; intervention: (N,) True on the
    frames a supervisor drove, or None (none); episode_modes: (E,) teleop, policy or
    supervised, or None (all teleop).
    """

    @property
    def columns(self) -> Mapping[str, np.ndarray]: ...
    @property
    def episode_index(self) -> np.ndarray: ...
    @property
    def episode_ids(self) -> Sequence[str]: ...
    @property
    def episode_starts(self) -> np.ndarray: ...
    @property
    def frame_period_s(self) -> float: ...
    @property
    def stats(self) -> Mapping[str, Any]: ...
    @property
    def manifest(self) -> Mapping[str, Any]: ...
    @property
    def tasks(self) -> Sequence[str]: ...
    @property
    def object_names(self) -> Sequence[str]: ...
    @property
    def subtasks(self) -> Sequence[str]: ...
    @property
    def R(self) -> np.ndarray | None: ...
    @property
    def intervention(self) -> np.ndarray | None: ...
    @property
    def episode_modes(self) -> Sequence[str] | None: ...


# ---------------------------------------------------------------------------- rotations


def quat_to_rot6(quat: np.ndarray) -> F64:
    """(..., 4) quaternions (w, x, y, z) to (..., 6) rotations: first two matrix columns."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    mat = quat_to_mat(q)
    rot6: F64 = mat[..., :, :2].reshape(*q.shape[:-1], 6)
    return rot6


def rot6_to_mat(rot6: np.ndarray) -> F64:
    """(..., 6) rotations to (..., 3, 3) rotation matrices (Gram-Schmidt on the columns)."""
    r = np.asarray(rot6, dtype=np.float64).reshape(*np.shape(rot6)[:-1], 3, 2)
    a, b = r[..., 0], r[..., 1]
    x = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-9)
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-9)
    z = np.cross(x, y)
    mat: F64 = np.stack([x, y, z], axis=-1)
    return mat


def rot6_to_quat(rot6: np.ndarray) -> F64:
    """(..., 6) rotations to (..., 4) unit quaternions with w >= 0."""
    quat: F64 = mat_to_quat(rot6_to_mat(rot6))
    return quat


# ---------------------------------------------------------------------------- layout


@dataclass(frozen=True)
class FeatureLayout:
    """Widths and normalization of a policy's observation and action (saved with it).

    joint_count: n; object_names: m objects in dataset order; tasks: one-hot order;
    subtask_count: S one-hot width (0 when unused); horizon: H; frame_period_s: the dataset's
    frame period [s]; obs_mean, obs_std: (D,); action_mean, action_std: (20,) per step;
    relative: object positions from the hands in the observation, chunk positions from the
    hands (`action_anchor`); False in layouts saved before it existed.
    joints, absolute_objects: whether the observation has the joint positions and the
    objects' world positions; True in layouts saved before they existed.
    """

    joint_count: int
    object_names: tuple[str, ...]
    tasks: tuple[str, ...]
    subtask_count: int
    horizon: int
    frame_period_s: float
    obs_mean: tuple[float, ...]
    obs_std: tuple[float, ...]
    action_mean: tuple[float, ...]
    action_std: tuple[float, ...]
    relative: bool = False
    joints: bool = True
    absolute_objects: bool = True

    @property
    def segments(self) -> list[tuple[str, int]]:
        """(name, width) of the observation's parts, in order."""
        m = len(self.object_names)
        parts = [("qpos", self.joint_count)] if self.joints else []
        parts += [("ee_pos", 6), ("ee_rot6", 12), ("gripper", 2)]
        if self.absolute_objects:
            parts.append(("object_pos", 3 * m))
        parts.append(("object_rot6", 6 * m))
        if self.relative:
            parts.append(("object_rel", 6 * m))
        parts.append(("task", len(self.tasks)))
        if self.subtask_count:
            parts.append(("subtask", self.subtask_count))
        return parts

    @property
    def obs_dim(self) -> int:
        return sum(width for _, width in self.segments)

    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    def task_index(self, names: Sequence[str]) -> NDArray[np.int64]:
        """(n,) indices of task names; raises FeatureError for a task the policy never saw."""
        try:
            return np.array([self.tasks.index(name) for name in names], dtype=np.int64)
        except ValueError:
            unknown = sorted(set(names) - set(self.tasks))
            raise FeatureError(
                f"unknown task(s) {unknown}; this policy knows {list(self.tasks)}"
            ) from None

    def to_dict(self) -> dict[str, Any]:
        return {
            "joint_count": self.joint_count,
            "object_names": list(self.object_names),
            "tasks": list(self.tasks),
            "subtask_count": self.subtask_count,
            "horizon": self.horizon,
            "frame_period_s": self.frame_period_s,
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "segments": [[name, width] for name, width in self.segments],
            "obs_mean": list(self.obs_mean),
            "obs_std": list(self.obs_std),
            "action_mean": list(self.action_mean),
            "action_std": list(self.action_std),
            "relative": self.relative,
            "joints": self.joints,
            "absolute_objects": self.absolute_objects,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FeatureLayout:
        derived = {"obs_dim", "action_dim", "segments"}
        layout = cls(
            **{
                key: tuple(value) if isinstance(value, list) else value
                for key, value in data.items()
                if key not in derived
            }
        )
        if len(layout.obs_mean) != layout.obs_dim or len(layout.action_mean) != ACTION_DIM:
            raise FeatureError("feature layout: normalization widths do not match the layout")
        return layout


def _stat(stats: Mapping[str, Any], column: str, key: str, width: int) -> F64:
    entry = stats.get(column)
    if entry is None and isinstance(stats.get("columns"), Mapping):
        entry = stats["columns"].get(column)
    if not isinstance(entry, Mapping) or key not in entry:
        raise FeatureError(f"stats.json has no {key!r} for column {column!r}")
    # A dimension without finite values has null statistics: centre 0, scale 1.
    fill = 1.0 if key == "std" else 0.0
    raw = np.atleast_1d(np.asarray(entry[key], dtype=object))
    values = np.array([fill if v is None else float(v) for v in raw], dtype=np.float64)
    if values.shape != (width,):
        raise FeatureError(
            f"stats.json {column!r} {key!r} has {values.shape[0]} values, expected {width}"
        )
    return values


def _mean_std(stats: Mapping[str, Any], column: str, width: int) -> tuple[F64, F64]:
    std = _stat(stats, column, "std", width)
    return _stat(stats, column, "mean", width), np.where(std < MIN_STD, 1.0, std)


def build_layout(
    frames: TrainingFramesLike,
    horizon: int,
    use_subtask: bool,
    subtask_count: int | None = None,
    relative: bool = False,
    joints: bool = True,
    absolute_objects: bool = True,
) -> FeatureLayout:
    """The layout of a dataset's features, normalized with its stats.

    subtask_count defaults to 1 + the number of subtasks (or the largest ``subtask_index``
    when larger); joints / absolute_objects keep the qpos / object_pos parts (see
    `FeatureLayout`). Raises FeatureError for a missing column or statistic.
    """
    for column in OBS_COLUMNS + ACTION_COLUMNS + ("task_index",):
        if column not in frames.columns:
            raise FeatureError(f"the dataset has no column {column!r}; rebuild it")
    n = _width(frames.columns["observation.qpos"])
    m = len(frames.object_names)
    tasks = tuple(frames.tasks)
    if use_subtask and subtask_count is None:
        subtask_count = _default_subtask_count(frames)
    count = subtask_count if use_subtask and subtask_count else 0
    zero, one = np.zeros, np.ones
    qpos_mean, qpos_std = _mean_std(frames.stats, "observation.qpos", n)
    ee_mean, ee_std = _mean_std(frames.stats, "observation.ee_pos", 6)
    grip_mean, grip_std = _mean_std(frames.stats, "observation.gripper", 2)
    obj_mean, obj_std = _mean_std(frames.stats, "observation.object_pos", 3 * m)
    width_rest = 6 * m * (2 if relative else 1) + len(tasks) + count
    if not joints:
        qpos_mean, qpos_std = zero(0), one(0)
    if not absolute_objects:
        obj_mean, obj_std = zero(0), one(0)
    obs_mean = np.concatenate([qpos_mean, ee_mean, zero(12), grip_mean, obj_mean, zero(width_rest)])
    obs_std = np.concatenate([qpos_std, ee_std, one(12), grip_std, obj_std, one(width_rest)])
    pos_mean, pos_std = _mean_std(frames.stats, "action.target_pos", 6)
    g_mean, g_std = _mean_std(frames.stats, "action.gripper", 2)
    action_mean = np.concatenate(
        [np.concatenate([pos_mean[3 * a : 3 * a + 3], zero(6), g_mean[a : a + 1]]) for a in (0, 1)]
    )
    action_std = np.concatenate(
        [np.concatenate([pos_std[3 * a : 3 * a + 3], one(6), g_std[a : a + 1]]) for a in (0, 1)]
    )
    return FeatureLayout(
        joint_count=n,
        object_names=tuple(frames.object_names),
        tasks=tasks,
        subtask_count=count,
        horizon=horizon,
        frame_period_s=float(frames.frame_period_s),
        obs_mean=tuple(obs_mean.tolist()),
        obs_std=tuple(obs_std.tolist()),
        action_mean=tuple(action_mean.tolist()),
        action_std=tuple(action_std.tolist()),
        relative=relative,
        joints=joints,
        absolute_objects=absolute_objects,
    )


def _width(column: np.ndarray) -> int:
    return 1 if column.ndim == 1 else int(column.shape[1])


def _default_subtask_count(frames: TrainingFramesLike) -> int:
    largest = len(frames.subtasks)
    if "subtask_index" in frames.columns and frames.columns["subtask_index"].size:
        largest = max(largest, int(np.max(frames.columns["subtask_index"])))
    return largest + 1


# ---------------------------------------------------------------------------- observations


def _one_hot(index: np.ndarray, width: int) -> F64:
    clipped = np.clip(np.asarray(index, dtype=np.int64).reshape(-1), 0, width - 1)
    out: F64 = np.zeros((clipped.shape[0], width))
    out[np.arange(clipped.shape[0]), clipped] = 1.0
    return out


def assemble_observation(
    layout: FeatureLayout,
    *,
    qpos: np.ndarray,
    ee_pos: np.ndarray,
    ee_quat: np.ndarray,
    gripper: np.ndarray,
    object_pos: np.ndarray,
    object_quat: np.ndarray,
    task_index: np.ndarray,
    subtask_index: np.ndarray | None,
) -> F32:
    """(N, D) normalized observations.

    qpos (N, n); ee_pos (N, 2, 3) [m]; ee_quat (N, 2, 4); gripper (N, 2); object_pos
    (N, m, 3) [m]; object_quat (N, m, 4), objects in `layout.object_names` order;
    task_index, subtask_index (N,) ints (subtask ignored unless the layout has it).
    """
    n_rows = np.shape(qpos)[0]
    parts = [np.asarray(qpos, dtype=np.float64).reshape(n_rows, -1)] if layout.joints else []
    parts += [
        np.asarray(ee_pos, dtype=np.float64).reshape(n_rows, 6),
        quat_to_rot6(np.asarray(ee_quat).reshape(n_rows, 2, 4)).reshape(n_rows, 12),
        np.asarray(gripper, dtype=np.float64).reshape(n_rows, 2),
    ]
    if layout.absolute_objects:
        parts.append(np.asarray(object_pos, dtype=np.float64).reshape(n_rows, -1))
    parts.append(quat_to_rot6(np.asarray(object_quat).reshape(n_rows, -1, 4)).reshape(n_rows, -1))
    if layout.relative:
        objects = np.asarray(object_pos, dtype=np.float64).reshape(n_rows, -1, 1, 3)
        hands = np.asarray(ee_pos, dtype=np.float64).reshape(n_rows, 1, 2, 3)
        rel = np.clip((objects - hands) / REL_SCALE_M, -REL_CLIP, REL_CLIP)
        parts.append(rel.reshape(n_rows, -1))
    parts.append(_one_hot(task_index, len(layout.tasks)))
    if layout.subtask_count:
        if subtask_index is None:
            raise FeatureError("this policy observes the subtask index; none was given")
        parts.append(_one_hot(subtask_index, layout.subtask_count))
    raw = np.concatenate(parts, axis=1)
    if raw.shape[1] != layout.obs_dim:
        raise FeatureError(
            f"observation has {raw.shape[1]} values, the policy expects {layout.obs_dim} "
            f"(joints {layout.joint_count}, objects {list(layout.object_names)})"
        )
    normalized = (raw - np.asarray(layout.obs_mean)) / np.asarray(layout.obs_std)
    return normalized.astype(np.float32)


def observation_from_columns(layout: FeatureLayout, columns: Mapping[str, np.ndarray]) -> F32:
    """(N, D) observations of dataset rows (columns as in frames.parquet)."""
    qpos = columns["observation.qpos"]
    n = qpos.shape[0]
    subtask = columns.get("subtask_index")
    return assemble_observation(
        layout,
        qpos=qpos,
        ee_pos=columns["observation.ee_pos"].reshape(n, 2, 3),
        ee_quat=columns["observation.ee_quat"].reshape(n, 2, 4),
        gripper=columns["observation.gripper"],
        object_pos=columns["observation.object_pos"].reshape(n, -1, 3),
        object_quat=columns["observation.object_quat"].reshape(n, -1, 4),
        task_index=columns["task_index"],
        subtask_index=None if subtask is None else subtask,
    )


def object_rows(layout: FeatureLayout, world_object_names: Sequence[str]) -> NDArray[np.intp]:
    """Rows of a frame's object arrays that hold the layout's objects, in layout order."""
    missing = [name for name in layout.object_names if name not in world_object_names]
    if missing:
        raise FeatureError(
            f"the frames have no object(s) {missing}; they hold {world_object_names}"
        )
    return np.array([list(world_object_names).index(n) for n in layout.object_names], np.intp)


def observation_from_frames(
    layout: FeatureLayout,
    frames: FrameBatch,
    task_index: np.ndarray,
    rows: NDArray[np.intp],
    subtask_index: np.ndarray | None = None,
) -> F32:
    """(n, D) observations of n live robots; rows from `object_rows` for the world's objects."""
    return assemble_observation(
        layout,
        qpos=frames.qpos,
        ee_pos=frames.ee_pos,
        ee_quat=frames.ee_quat,
        gripper=frames.gripper,
        object_pos=frames.object_pos[:, rows],
        object_quat=frames.object_quat[:, rows],
        task_index=task_index,
        subtask_index=subtask_index,
    )


# ---------------------------------------------------------------------------- actions


def actions_from_columns(layout: FeatureLayout, columns: Mapping[str, np.ndarray]) -> F32:
    """(N, 20) normalized per-frame actions: per arm target pos, 6-D rot, gripper."""
    n = columns["action.target_pos"].shape[0]
    pos = columns["action.target_pos"].reshape(n, 2, 3).astype(np.float64)
    rot6 = quat_to_rot6(columns["action.target_quat"].reshape(n, 2, 4))
    grip = columns["action.gripper"].reshape(n, 2, 1).astype(np.float64)
    raw = np.concatenate([pos, rot6, grip], axis=2).reshape(n, ACTION_DIM)
    normalized = (raw - np.asarray(layout.action_mean)) / np.asarray(layout.action_std)
    return normalized.astype(np.float32)


def action_anchor(layout: FeatureLayout, ee_pos: np.ndarray) -> F32:
    """(N, 20) what a relative layout's chunk positions are measured from: the hands
    ``ee_pos`` (N, 2, 3) [m] in normalized action units (0 elsewhere; all 0 when the layout
    is absolute). Training subtracts it from every step of a chunk, `act` adds it back."""
    n = np.shape(ee_pos)[0]
    anchor = np.zeros((n, 2, ACTION_PER_ARM))
    if layout.relative:
        mean = np.asarray(layout.action_mean).reshape(2, ACTION_PER_ARM)[:, 0:3]
        std = np.asarray(layout.action_std).reshape(2, ACTION_PER_ARM)[:, 0:3]
        anchor[:, :, 0:3] = (np.asarray(ee_pos, dtype=np.float64).reshape(n, 2, 3) - mean) / std
    return anchor.reshape(n, ACTION_DIM).astype(np.float32)


def decode_actions(layout: FeatureLayout, actions: np.ndarray) -> tuple[F64, F64, F64]:
    """Normalized (..., 20) actions to pos (..., 2, 3) [m], quat (..., 2, 4), gripper (..., 2).

    Orientations are re-orthogonalized; gripper commands are clipped to [0, 1].
    """
    raw = np.asarray(actions, dtype=np.float64) * np.asarray(layout.action_std) + np.asarray(
        layout.action_mean
    )
    per_arm = raw.reshape(*raw.shape[:-1], 2, ACTION_PER_ARM)
    pos: F64 = per_arm[..., 0:3]
    quat = rot6_to_quat(per_arm[..., 3:9])
    gripper: F64 = np.clip(per_arm[..., 9], 0.0, 1.0)
    return pos, quat, gripper


def episode_end_rows(episode_index: np.ndarray, episode_starts: np.ndarray) -> NDArray[np.int64]:
    """(N,) one past the last row of each row's episode."""
    starts = np.asarray(episode_starts, dtype=np.int64)
    ends: NDArray[np.int64] = starts[1:][np.asarray(episode_index, dtype=np.int64)]
    return ends


def chunk_rows(
    rows: np.ndarray, end_rows: np.ndarray, horizon: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Rows of the H frames from each of `rows` on, and where they run past the episode.

    rows: (B,) dataset rows; end_rows: (N,) from `episode_end_rows`. Returns (B, H) rows,
    padded with the episode's last row, and the (B, H) pad mask (LeRobot's action_is_pad).
    """
    r = np.asarray(rows, dtype=np.int64)
    wanted = r[:, None] + np.arange(horizon, dtype=np.int64)[None, :]
    last = np.asarray(end_rows, dtype=np.int64)[r][:, None] - 1
    pad: NDArray[np.bool_] = wanted > last
    return np.minimum(wanted, last), pad
