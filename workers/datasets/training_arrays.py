"""Training arrays of one episode at its selected frames: observations and actions.

Given the source frame indices k_0 <= k_1 <= ... <= k_{N-1} that frame selection picked,
output frame j observes the robot at source frame k_j, and its action is what was commanded
from there up to the next selected frame k_{j+1} (the last output frame holds still):

    absolute action  target pose at k_j (position, orientation) and the gripper command at
                     k_j: the opening last commanded (`commanded_gripper`), or, for an
                     episode whose commands carry no gripper, the opening measured at k_{j+1}
    delta action     the per-frame commanded deltas of frames k_j .. k_{j+1} - 1 summed:
                     positions and gripper as sums of per-frame differences, orientations as
                     the composition of the per-frame relative rotations (a rotation vector
                     in the hand's frame), so deltas of skipped frames are never lost.

The gripper command is not the opening the gripper reaches: free fingers settle at
1.2 c - 0.2 for a command c (the servo squeezes past closed, `World._gripper_ctrl`), and on
an object they stall at its width while the command is 0. A policy trained on openings and
executed as commands therefore closes its gripper step by step in free space and barely
squeezes what it holds, so the command is what the action records.

Pure numpy; arrays are float32 as stored, arm-major (left then right) when flattened.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_fleet.episode_reader import EpisodeData
from sim_fleet.robot.ik import quat_multiply

F32 = NDArray[np.float32]

# Column name -> width of a row, for a robot with n joints (qpos width filled in by caller).
POSE_COLUMNS = {
    "observation.ee_pos": 6,
    "observation.ee_quat": 8,
    "observation.gripper": 2,
    "action.target_pos": 6,
    "action.target_quat": 8,
    "action.gripper": 2,
    "action.delta_pos": 6,
    "action.delta_rotvec": 6,
    "action.delta_gripper": 2,
}


def resum_deltas(per_frame: ArrayLike, indices: ArrayLike) -> NDArray[np.float64]:
    """(N, D) sums of per-frame deltas between consecutive selected frames.

    per_frame: (T - 1, D) delta from frame i to i + 1; indices: (N,) nondecreasing selected
    frames. Row j sums frames k_j .. k_{j+1} - 1 (zero for the last row and for repeats).
    """
    delta = np.asarray(per_frame, dtype=np.float64)
    k = np.asarray(indices)
    cumulative = np.concatenate([np.zeros((1, delta.shape[1])), np.cumsum(delta, axis=0)])
    following = np.append(k[1:], k[-1])
    summed: NDArray[np.float64] = cumulative[following] - cumulative[k]
    return summed


def relative_rotvec(q_from: ArrayLike, q_to: ArrayLike) -> NDArray[np.float64]:
    """(..., 3) rotation vector [rad] of conj(q_from) q_to: q_to seen from q_from's frame."""
    a = np.asarray(q_from, dtype=np.float64)
    b = np.asarray(q_to, dtype=np.float64)
    conj = a * np.array([1.0, -1.0, -1.0, -1.0])
    rel = quat_multiply(conj, b)
    rel /= np.linalg.norm(rel, axis=-1, keepdims=True)
    # q and -q are one rotation; w >= 0 picks the short way round.
    rel = np.where(rel[..., :1] < 0, -rel, rel)
    vec = rel[..., 1:]
    sin_half = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, rel[..., :1])
    scale = np.divide(angle, sin_half, out=np.full_like(sin_half, 2.0), where=sin_half > 1e-12)
    rotvec: NDArray[np.float64] = vec * scale
    return rotvec


@dataclass(frozen=True, eq=False)
class EpisodeArrays:
    """The recorded arrays a dataset is made of, float32 as stored (see `EpisodeData`).

    qpos: (T, n); ee_pos, target_pos: (T, 2, 3) [m]; ee_quat, target_quat: (T, 2, 4);
    gripper: (T, 2) opening in [0, 1]; object_pos: (T, m, 3) [m], object_quat: (T, m, 4)
    (w, x, y, z), the task's m objects in the file's ``object_names`` order.
    """

    qpos: F32
    ee_pos: F32
    ee_quat: F32
    gripper: F32
    target_pos: F32
    target_quat: F32
    object_pos: F32
    object_quat: F32
    gripper_command: F32 | None = None

    @classmethod
    def of(
        cls,
        episode: EpisodeData,
        window: slice = slice(None),
        objects: Sequence[int] | None = None,
    ) -> EpisodeArrays:
        """The arrays of `episode`'s frames in `window`; `objects` picks and orders the
        object rows (indexes into ``episode.object_names``; None: all, as recorded)."""
        rows = slice(None) if objects is None else list(objects)
        recorded = [f.name for f in fields(cls) if f.name != "gripper_command"]
        arrays = {name: getattr(episode, name)[window] for name in recorded}
        arrays["object_pos"] = arrays["object_pos"][:, rows]
        arrays["object_quat"] = arrays["object_quat"][:, rows]
        command = commanded_gripper(episode)
        return cls(
            **{name: np.ascontiguousarray(v, dtype=np.float32) for name, v in arrays.items()},
            gripper_command=None
            if command is None
            else np.ascontiguousarray(command[window], dtype=np.float32),
        )

    @property
    def nbytes(self) -> int:
        arrays = (getattr(self, f.name) for f in fields(self))
        return sum(a.nbytes for a in arrays if a is not None)


def commanded_gripper(episode: EpisodeData) -> NDArray[np.float64] | None:
    """(T, 2) gripper opening command in force at each frame, in [0, 1]; None when no
    recorded command carries a ``gripper`` (the opening is then all there is).

    A command recorded at t_s is in force from the frame at t_s on (the frame's controller
    target already holds it, as ``target_pos`` does); before the first one the gripper is
    commanded open (1), as a robot is reset.
    """
    times, values = [], []
    for command in episode.commands:
        gripper = command.payload.get("gripper")
        if gripper is not None:
            times.append(command.t_s)
            values.append(np.asarray(gripper, dtype=np.float64).reshape(2))
    if not values:
        return None
    t_s = np.asarray(episode.t_s, dtype=np.float64)
    # Commands are in time order; the last one at or before each frame applies.
    last = np.searchsorted(np.asarray(times), t_s + 1e-9, side="right") - 1
    table = np.vstack([np.ones((1, 2)), np.clip(np.asarray(values), 0.0, 1.0)])
    commanded: NDArray[np.float64] = table[last + 1]
    return commanded


def training_arrays(episode: EpisodeArrays, indices: ArrayLike) -> dict[str, F32]:
    """Observation and action arrays of `episode` at the selected `indices`, each (N, width).

    Columns: observation.qpos (n joints), observation.object_pos (3m) and
    observation.object_quat (4m), object-major, and the `POSE_COLUMNS`. Deltas are summed in
    float64.
    """
    k = np.asarray(indices)
    n = k.shape[0]
    following = np.append(k[1:], k[-1])
    target_pos = episode.target_pos.reshape(-1, 6).astype(np.float64)
    gripper = episode.gripper
    if episode.gripper_command is None:
        gripper_action = gripper[following]
    else:
        gripper_action = episode.gripper_command[k]
    columns = {
        "observation.qpos": episode.qpos[k],
        "observation.ee_pos": episode.ee_pos[k].reshape(n, 6),
        "observation.ee_quat": episode.ee_quat[k].reshape(n, 8),
        "observation.gripper": gripper[k],
        "observation.object_pos": episode.object_pos[k].reshape(n, -1),
        "observation.object_quat": episode.object_quat[k].reshape(n, -1),
        "action.target_pos": target_pos[k],
        "action.target_quat": episode.target_quat[k].reshape(n, 8),
        "action.gripper": gripper_action,
        "action.delta_pos": resum_deltas(np.diff(target_pos, axis=0), k),
        "action.delta_rotvec": relative_rotvec(
            episode.target_quat[k], episode.target_quat[following]
        ).reshape(n, 6),
        "action.delta_gripper": resum_deltas(np.diff(gripper.astype(np.float64), axis=0), k),
    }
    return {name: np.ascontiguousarray(v, dtype=np.float32) for name, v in columns.items()}
