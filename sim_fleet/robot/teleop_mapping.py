"""Relative operator-to-robot pose mapping with a clutch (DY-Teleop §III-B, eqs. III.1-III.10).

The operator's hand (the "master", frame m) moves the robot's gripper one-to-one in distance,
relative to where both were when the mapping began, so neither has to start at a matching
pose. A clutch lets the operator re-centre: while it is pressed the robot target stays put and
the hand may move freely; on release the mapping resumes from the new hand pose without a jump.

Frames (poses are 4x4 homogeneous transforms; `T_a_b` is frame b expressed in frame a, the
paper's ^aT_b; positions in [m]):
    m   operator (master) world frame; hand poses are given in it.
    w   robot world frame; targets are returned in it.
    mi  the hand at the start of the mapping; yi the gripper at that moment.
    u   the hand at the last clutch release (starts as mi); d the hand at the last clutch press.
    r   the operator reference frame: the rotation of mi, so that "right" for the operator
        stays "right" however the hand was turned at the start (eqs. III.3-III.5).

Per control tick (eqs. III.8-III.10):
    T_mi_mc = T_mi_u · T_u_m · T_m_mc                 relative hand motion since the start
    T_r_mc  = T_r_m · T_mi_mc · T_m_r                 the same motion in the reference frame
    target  = (R_w_m · T_r_mc · R_m_w) applied to T_w_yi
On clutch release (eqs. III.6, III.7): T_mi_u ← T_mi_u · T_u_m · T_m_d, then T_m_u ← T_m_mc.

One deliberate difference from eq. III.10: the paper left-multiplies T_w_yi, which turns the
gripper's position about the robot world origin when the hand turns. Here the rotation is
applied about the gripper's own grasp point and the translation is added in the world frame,
which is what "the gripper turns like my hand" means on a robot whose origin is its base.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sim_fleet.robot import ik


def pose_matrix(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform from a (3,) position in [m] and a (4,) quaternion."""
    transform = np.eye(4)
    transform[:3, :3] = ik.quat_to_mat(np.asarray(quat, dtype=float))
    transform[:3, 3] = pos
    return transform


def pose_parts(transform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3,) position in [m] and (4,) unit quaternion of a (4, 4) transform."""
    return transform[:3, 3].copy(), ik.mat_to_quat(transform[:3, :3])


def invert(transform: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform (T_a_b -> T_b_a)."""
    rot_t = transform[:3, :3].T
    inverse = np.eye(4)
    inverse[:3, :3] = rot_t
    inverse[:3, 3] = -rot_t @ transform[:3, 3]
    return inverse


def rotation_only(transform: np.ndarray) -> np.ndarray:
    """(4, 4) transform with the rotation of `transform` and no translation."""
    pure = np.eye(4)
    pure[:3, :3] = transform[:3, :3]
    return pure


@dataclass(frozen=True, slots=True)
class TeleopState:
    """The mapping state of one arm.

    Attributes:
        R_w_m: (4, 4) pure rotation from the operator world frame to the robot world frame.
        T_m_mi: (4, 4) hand pose when the mapping began.
        T_w_yi: (4, 4) gripper pose when the mapping began.
        T_mi_u: (4, 4) hand motion accumulated up to the last clutch release, in frame mi.
        T_m_u: (4, 4) hand pose at the last clutch release.
        T_m_d: (4, 4) hand pose at the last clutch press (meaningful while clutched).
        clutched: True while the clutch is pressed and the robot target is held.
        held_target: (4, 4) robot target frozen at the clutch press.
    """

    R_w_m: np.ndarray
    T_m_mi: np.ndarray
    T_w_yi: np.ndarray
    T_mi_u: np.ndarray
    T_m_u: np.ndarray
    T_m_d: np.ndarray
    clutched: bool
    held_target: np.ndarray


def begin(
    hand_pose: np.ndarray, gripper_pose: np.ndarray, R_w_m: np.ndarray | None = None
) -> TeleopState:
    """Start mapping: the current hand pose now corresponds to the current gripper pose.

    Args:
        hand_pose: (4, 4) hand pose T_m_mi in the operator world frame.
        gripper_pose: (4, 4) gripper pose T_w_yi in the robot world frame.
        R_w_m: (3, 3) or (4, 4) rotation from operator world to robot world axes; identity
            when the operator's axes match the robot's (x forward, y left, z up).
    """
    rotation = np.eye(4)
    if R_w_m is not None:
        rotation[:3, :3] = np.asarray(R_w_m)[:3, :3]
    return TeleopState(
        R_w_m=rotation,
        T_m_mi=hand_pose.copy(),
        T_w_yi=gripper_pose.copy(),
        T_mi_u=np.eye(4),
        T_m_u=hand_pose.copy(),
        T_m_d=hand_pose.copy(),
        clutched=False,
        held_target=gripper_pose.copy(),
    )


def _relative_motion(state: TeleopState, hand_pose: np.ndarray) -> np.ndarray:
    """T_r_mc of eqs. III.8-III.9: hand motion since the start, clutch periods excluded."""
    T_mi_mc = state.T_mi_u @ invert(state.T_m_u) @ hand_pose
    T_m_r = rotation_only(state.T_m_mi)  # r has the orientation of mi
    return T_m_r @ T_mi_mc @ invert(T_m_r)


def robot_target(state: TeleopState, hand_pose: np.ndarray) -> np.ndarray:
    """(4, 4) gripper target T_w_yc for the current hand pose T_m_mc (eq. III.10).

    While clutched, the target held at the clutch press is returned.
    """
    if state.clutched:
        return state.held_target.copy()
    motion_m = _relative_motion(state, hand_pose)
    motion_w = state.R_w_m @ motion_m @ invert(state.R_w_m)
    target = np.eye(4)
    target[:3, :3] = motion_w[:3, :3] @ state.T_w_yi[:3, :3]
    target[:3, 3] = state.T_w_yi[:3, 3] + motion_w[:3, 3]
    return target


def clutch_down(state: TeleopState, hand_pose: np.ndarray) -> TeleopState:
    """Press the clutch: the robot target freezes and the hand may move freely."""
    if state.clutched:
        return state
    return replace(
        state,
        T_m_d=hand_pose.copy(),
        clutched=True,
        held_target=robot_target(state, hand_pose),
    )


def clutch_up(state: TeleopState, hand_pose: np.ndarray) -> TeleopState:
    """Release the clutch (eqs. III.6-III.7): mapping resumes from here, with no jump."""
    if not state.clutched:
        return state
    T_mi_u = state.T_mi_u @ invert(state.T_m_u) @ state.T_m_d
    return replace(state, T_mi_u=T_mi_u, T_m_u=hand_pose.copy(), clutched=False)
