"""The per-tick snapshot of one robot, shared by the simulator, the recorder and the bus.

Arrays use the world frame, metres, radians and seconds. Arm index 0 is the left arm,
1 the right arm. Quaternions are (w, x, y, z), MuJoCo's order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ARMS = ("left", "right")


@dataclass(slots=True)
class RobotFrame:
    """State of one robot at one control tick.

    Attributes:
        t_s: simulation time since the episode's reset in [s].
        qpos: (n_joints,) robot joint positions in [rad] (gripper joints in [m]).
        qvel: (n_joints,) robot joint velocities in [rad/s] ([m/s] for gripper joints).
        ee_pos: (2, 3) end-effector (grasp point) positions in [m].
        ee_quat: (2, 4) end-effector orientations.
        gripper: (2,) gripper opening in [0, 1] (0 closed, 1 fully open).
        target_pos: (2, 3) commanded end-effector targets in [m] (after the workspace clamp).
        target_quat: (2, 4) commanded end-effector orientations.
        object_pos: (n_objects, 3) object positions in [m].
        object_quat: (n_objects, 4) object orientations.
        clamped: (2,) True where the arm's target was clamped to the workspace this tick.
    """

    t_s: float
    qpos: np.ndarray
    qvel: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    gripper: np.ndarray
    target_pos: np.ndarray
    target_quat: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    clamped: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))


@dataclass(slots=True)
class FrameBatch:
    """`RobotFrame`s of n robots at one tick: the same fields with a leading robot axis.

    Attributes:
        t_s: (n,) simulation times in [s]; every other field is (n, ...) of its
            `RobotFrame` shape.
    """

    t_s: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    gripper: np.ndarray
    target_pos: np.ndarray
    target_quat: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    clamped: np.ndarray

    def frame(self, row: int) -> RobotFrame:
        """Row ``row`` as a `RobotFrame` whose arrays are views into this batch."""
        return RobotFrame(
            float(self.t_s[row]),
            self.qpos[row],
            self.qvel[row],
            self.ee_pos[row],
            self.ee_quat[row],
            self.gripper[row],
            self.target_pos[row],
            self.target_quat[row],
            self.object_pos[row],
            self.object_quat[row],
            self.clamped[row],
        )
