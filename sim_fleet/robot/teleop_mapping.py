"""Relative operator-to-robot pose mapping with a clutch (DY-Teleop §III-B, eqs. III.1-III.10).

The operator's hand (the "master", frame m) moves the robot's gripper one-to-one in distance,
relative to where both were when the mapping began, so neither has to start at a matching
pose. A clutch lets the operator re-centre: while it is pressed the robot target stays put and
the hand may move freely; on release the mapping resumes from the new hand pose without a jump.

Frames (poses are 4x4 homogeneous transforms; `T_a_b` is frame b expressed in frame a, the
paper's ^aT_b; positions in [m]):
    m   operator (master) world frame; hand poses are given in it.
    w   robot world frame; targets are returned in it. R_w_m rotates m axes into w axes.
    mi  the hand when the mapping began; yi the gripper at that moment.
    u   the hand at the last clutch release (starts as mi); d the hand at the last press.
    r   the operator reference frame, which has the orientation of mi (eqs. III.3-III.5).

Without clutching, eqs. III.3-III.4 give the hand motion in the reference frame,
T_r_mc = T_r_m · T_mi_m · T_m_mc · T_m_r, which works out to a rotation R_mc R_mi^T about the
hand and a translation p_mc - p_mi along the operator's own axes: moving the hand to the right
moves the gripper to the right however the hand was turned at the start. Eq. III.5 then maps
that motion into robot axes and applies it to the gripper's initial pose.

The clutch (eqs. III.6-III.8) leaves out the motion between a press (d) and a release (u):
motion before the press is folded into an accumulated offset, and later motion is measured
from the hand pose at the release.

Two deliberate differences from the paper, both invisible without clutching and rotation:
  * Eq. III.10 left-multiplies T_w_yi, which would swing the gripper about the robot base when
    the hand turns; here the rotation turns the gripper about its own grasp point.
  * Eqs. III.6-III.8 chain the clutch segments in the hand's body frame, so a hand turned while
    clutched would turn every later translation; here the segments are accumulated in the
    reference frame r, so "right" stays "right" after re-centring.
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


@dataclass(frozen=True, slots=True)
class TeleopState:
    """The mapping state of one arm.

    Attributes:
        R_w_m: (3, 3) rotation from operator world axes to robot world axes.
        T_w_yi: (4, 4) gripper pose when the mapping began.
        T_m_u: (4, 4) hand pose at the last clutch release (the start counts as one).
        offset_pos: (3,) hand translation accumulated before the last press, in [m], m axes.
        offset_rot: (3, 3) hand rotation accumulated before the last press, m axes.
        clutched: True while the clutch is pressed and the robot target is held.
        held_target: (4, 4) robot target frozen at the clutch press.
    """

    R_w_m: np.ndarray
    T_w_yi: np.ndarray
    T_m_u: np.ndarray
    offset_pos: np.ndarray
    offset_rot: np.ndarray
    clutched: bool
    held_target: np.ndarray


def begin(
    hand_pose: np.ndarray, gripper_pose: np.ndarray, R_w_m: np.ndarray | None = None
) -> TeleopState:
    """Start mapping: the current hand pose T_m_mi now corresponds to the gripper pose T_w_yi.

    Args:
        hand_pose: (4, 4) hand pose in the operator world frame.
        gripper_pose: (4, 4) gripper pose in the robot world frame.
        R_w_m: (3, 3) rotation from operator world axes to robot world axes; identity when
            the operator's axes match the robot's (x forward, y left, z up).
    """
    return TeleopState(
        R_w_m=np.eye(3) if R_w_m is None else np.asarray(R_w_m, dtype=float)[:3, :3],
        T_w_yi=gripper_pose.copy(),
        T_m_u=hand_pose.copy(),
        offset_pos=np.zeros(3),
        offset_rot=np.eye(3),
        clutched=False,
        held_target=gripper_pose.copy(),
    )


def hand_motion(state: TeleopState, hand_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hand motion since the mapping began, clutch periods left out (eqs. III.8-III.9).

    Args:
        state: the mapping state.
        hand_pose: (4, 4) current hand pose T_m_mc.

    Returns:
        ((3,) translation in [m] along the operator's axes, (3, 3) rotation about the hand).
    """
    translation = state.offset_pos + hand_pose[:3, 3] - state.T_m_u[:3, 3]
    rotation = hand_pose[:3, :3] @ state.T_m_u[:3, :3].T @ state.offset_rot
    return translation, rotation


def robot_target(state: TeleopState, hand_pose: np.ndarray) -> np.ndarray:
    """(4, 4) gripper target T_w_yc for the current hand pose T_m_mc (eq. III.10).

    The gripper moves by the hand's translation, turned into robot axes, and turns by the
    hand's rotation about its own grasp point. While clutched, the target held at the press
    is returned.
    """
    if state.clutched:
        return state.held_target.copy()
    translation, rotation = hand_motion(state, hand_pose)
    R_w_m = state.R_w_m
    target = np.eye(4)
    target[:3, :3] = R_w_m @ rotation @ R_w_m.T @ state.T_w_yi[:3, :3]
    target[:3, 3] = state.T_w_yi[:3, 3] + R_w_m @ translation
    return target


def clutch_down(state: TeleopState, hand_pose: np.ndarray) -> TeleopState:
    """Press the clutch at hand pose T_m_d: the robot target freezes, the hand moves freely."""
    if state.clutched:
        return state
    translation, rotation = hand_motion(state, hand_pose)
    return replace(
        state,
        offset_pos=translation,
        offset_rot=rotation,
        clutched=True,
        held_target=robot_target(state, hand_pose),
    )


def clutch_up(state: TeleopState, hand_pose: np.ndarray) -> TeleopState:
    """Release the clutch (eqs. III.6-III.7): T_m_u becomes the current hand pose, so the
    mapping resumes from here with no jump."""
    if not state.clutched:
        return state
    return replace(state, T_m_u=hand_pose.copy(), clutched=False)
