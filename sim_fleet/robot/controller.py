"""Per-robot control state for a fleet: targets, modes, deadman, and IK into joint commands.

`FleetController` keeps the state of K robots in (K, 2, ...) arrays so that one tick of IK for
every arm of a shard is a handful of numpy calls. It never touches the simulator: the world
hands it measured joints, end-effector poses and Jacobians, and applies the joint commands it
returns.

Each arm is in one of two modes. In pose mode the arm follows an end-effector pose target
(clamped to the arm's workspace box) through damped-least-squares IK. In joint mode it follows
joint targets directly (for policies). Both respect joint limits and joint speed limits. If no
command arrives for `deadman_s`, the robot holds: each arm's target becomes its current pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from sim_fleet.robot import ik, model, workcell
from sim_fleet.robot.commands import RobotCommand, TargetBatch

_Z_MIN = workcell.TABLE_TOP_Z + 0.012  # the finger tips just touch the table


class ArmMode(IntEnum):
    """How an arm is commanded."""

    POSE = 0
    JOINT = 1


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Settings of the fleet controller.

    Attributes:
        control_hz: control rate in [Hz].
        deadman_s: hold the arms when no command arrived for this long, in [s].
        ik_damping: DLS damping λ.
        ik_iterations: Gauss-Newton iterations per tick.
        workspace_lower: (2, 3) lower corner of each arm's workspace box in [m].
        workspace_upper: (2, 3) upper corner of each arm's workspace box in [m].
    """

    control_hz: float = 50.0
    deadman_s: float = 0.2
    ik_damping: float = 0.03
    ik_iterations: int = 1
    workspace_lower: tuple[tuple[float, float, float], ...] = field(
        default=((0.22, -0.30, _Z_MIN), (0.22, -0.60, _Z_MIN))
    )
    workspace_upper: tuple[tuple[float, float, float], ...] = field(
        default=((0.85, 0.60, 1.35), (0.85, 0.30, 1.35))
    )

    def __post_init__(self) -> None:
        if not self.control_hz > 0:
            raise ValueError(f"control_hz must be positive, got {self.control_hz}")
        if not self.deadman_s > 0:
            raise ValueError(f"deadman_s must be positive, got {self.deadman_s}")
        if self.ik_iterations < 1:
            raise ValueError(f"ik_iterations must be at least 1, got {self.ik_iterations}")
        lower, upper = np.asarray(self.workspace_lower), np.asarray(self.workspace_upper)
        if lower.shape != (2, 3) or upper.shape != (2, 3) or np.any(lower >= upper):
            raise ValueError(
                f"workspace boxes must be (2, 3) with lower < upper, got {lower} and {upper}"
            )


class FleetController:
    """Control state of `n_robots` two-armed robots.

    Attributes (K robots, 2 arms, 6 joints):
        target_pos: (K, 2, 3) pose targets in [m] after the workspace clamp.
        target_quat: (K, 2, 4) orientation targets.
        clamped: (K, 2) True where the current target was clamped to the workspace.
        joint_target: (K, 2, 6) joint-mode targets in [rad].
        mode: (K, 2) ArmMode per arm.
        q_cmd: (K, 2, 6) joint commands sent to the servos in [rad].
        gripper_cmd: (K, 2) gripper opening commands in [0, 1].
        last_command_s: (K,) robot time of the last command in [s].
        holding: (K,) True while the deadman holds the robot.
        residual: (K, 2, 6) IK error predicted after the last update ([m] and [rad]).
    """

    def __init__(self, n_robots: int, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        k = self.n_robots = n_robots
        self.period_s = 1.0 / self.config.control_hz
        ranges = np.asarray(model.ARM_JOINT_RANGES)
        self.joint_lower = np.broadcast_to(ranges[:, 0], (2, 6)).copy()
        self.joint_upper = np.broadcast_to(ranges[:, 1], (2, 6)).copy()
        self.max_step = np.broadcast_to(
            np.asarray(model.ARM_JOINT_SPEED_LIMITS) * self.period_s, (2, 6)
        ).copy()
        self.workspace_lower = np.asarray(self.config.workspace_lower, dtype=float)
        self.workspace_upper = np.asarray(self.config.workspace_upper, dtype=float)
        self.target_pos = np.zeros((k, 2, 3))
        self.target_quat = np.tile([1.0, 0.0, 0.0, 0.0], (k, 2, 1))
        self.clamped = np.zeros((k, 2), dtype=bool)
        self.joint_target = np.zeros((k, 2, 6))
        self.mode = np.zeros((k, 2), dtype=np.int8)
        self.q_cmd = np.zeros((k, 2, 6))
        self.gripper_cmd = np.ones((k, 2))
        self.last_command_s = np.full(k, -np.inf)
        self.holding = np.ones(k, dtype=bool)
        self.residual = np.zeros((k, 2, 6))

    def reset_robot(
        self,
        i: int,
        q_meas: np.ndarray,
        ee_pos: np.ndarray,
        ee_quat: np.ndarray,
        gripper: np.ndarray,
    ) -> None:
        """Start robot i holding its current pose.

        Args:
            i: robot index.
            q_meas: (2, 6) measured arm joints in [rad].
            ee_pos: (2, 3) measured end-effector positions in [m].
            ee_quat: (2, 4) measured end-effector orientations.
            gripper: (2,) gripper opening commands in [0, 1].
        """
        self.q_cmd[i] = q_meas
        self.joint_target[i] = q_meas
        self.target_pos[i] = ee_pos
        self.target_quat[i] = ee_quat
        self.clamped[i] = False
        self.mode[i] = ArmMode.POSE
        self.gripper_cmd[i] = gripper
        self.last_command_s[i] = -np.inf
        self.holding[i] = True
        self.residual[i] = 0.0

    def apply(self, i: int, command: RobotCommand, t_s: float) -> None:
        """Take a validated command for robot i, received at robot time t_s in [s].

        Pose targets outside the workspace box are clamped and flagged in `clamped`.
        """
        # Index with a slice when both arms are addressed: the common case stays cheap.
        arms: slice | np.ndarray = slice(None) if command.active is None else command.active
        if command.joints is not None:
            joints = np.minimum(np.maximum(command.joints, self.joint_lower), self.joint_upper)
            self.joint_target[i, arms] = joints[arms]
            self.mode[i, arms] = ArmMode.JOINT
            self.clamped[i, arms] = False
        if command.pos is not None:
            # The two ufuncs of np.clip without its wrapper's cost (a command is finite).
            pos = np.minimum(np.maximum(command.pos, self.workspace_lower), self.workspace_upper)
            self.target_pos[i, arms] = pos[arms]
            self.clamped[i, arms] = (pos != command.pos).any(axis=1)[arms]
        if command.quat is not None:
            self.target_quat[i, arms] = command.quat[arms]
        if command.pos is not None or command.quat is not None:
            self.mode[i, arms] = ArmMode.POSE
        if command.gripper is not None:
            self.gripper_cmd[i] = command.gripper
        self.last_command_s[i] = t_s
        self.holding[i] = False

    def apply_targets(self, rows: np.ndarray, batch: TargetBatch, t_s: np.ndarray) -> None:
        """Take validated targets for the robots ``rows``, as `apply` takes each of them.

        Args:
            rows: (m,) distinct robot indexes, one per command of `batch`.
            batch: the commands' pose and gripper targets, both arms each.
            t_s: (m,) robot times the commands were received at in [s].
        """
        if batch.pos is not None:
            pos = np.minimum(np.maximum(batch.pos, self.workspace_lower), self.workspace_upper)
            self.target_pos[rows] = pos
            self.clamped[rows] = (pos != batch.pos).any(axis=2)
        if batch.quat is not None:
            self.target_quat[rows] = batch.quat
        if batch.pos is not None or batch.quat is not None:
            self.mode[rows] = ArmMode.POSE
        if batch.gripper is not None:
            self.gripper_cmd[rows] = batch.gripper
        self.last_command_s[rows] = t_s
        self.holding[rows] = False

    def hold(
        self, robots: np.ndarray, q_meas: np.ndarray, ee_pos: np.ndarray, ee_quat: np.ndarray
    ) -> None:
        """Make the selected robots hold their measured pose (grippers keep their command).

        Args:
            robots: (K,) bool mask of robots to hold.
            q_meas: (K, 2, 6) measured arm joints in [rad].
            ee_pos: (K, 2, 3) measured end-effector positions in [m].
            ee_quat: (K, 2, 4) measured end-effector orientations.
        """
        self.q_cmd[robots] = q_meas[robots]
        self.target_pos[robots] = ee_pos[robots]
        self.target_quat[robots] = ee_quat[robots]
        self.clamped[robots] = False
        self.mode[robots] = ArmMode.POSE
        self.holding[robots] = True

    def update(
        self,
        t_s: np.ndarray,
        q_meas: np.ndarray,
        ee_pos: np.ndarray,
        ee_quat: np.ndarray,
        jac: np.ndarray,
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """One control tick for every robot, or for the robots ``rows`` only.

        Args:
            t_s: (K,) robot times in [s].
            q_meas: (K, 2, 6) measured arm joints in [rad].
            ee_pos: (K, 2, 3) measured end-effector positions in [m].
            ee_quat: (K, 2, 4) measured end-effector orientations.
            jac: (K, 2, 6, 6) end-effector Jacobians at q_meas.
            rows: (n,) indexes of the robots to update, or None for all; then every other
                argument has n rows instead of K (their commands stay as they were: a robot
                whose physics rests needs none).

        Returns:
            (K, 2, 6) joint commands in [rad] (also stored in `q_cmd`).
        """
        pick: slice | np.ndarray = slice(None) if rows is None else rows
        # The slack absorbs rounding of tick times, so silence of exactly deadman_s holds.
        silence_s = t_s - self.last_command_s[pick]
        expired = ~self.holding[pick] & (silence_s >= self.config.deadman_s - 1e-9)
        if np.any(expired):
            held = np.zeros(self.n_robots, dtype=bool)
            held[np.arange(self.n_robots)[pick][expired]] = True
            self.hold(held, *(self._full(x, pick) for x in (q_meas, ee_pos, ee_quat)))
        q_cmd = self.q_cmd[pick]
        q_pose, residual = ik.ik_joint_update(
            q_cmd,
            q_meas,
            jac,
            ee_pos,
            ee_quat,
            self.target_pos[pick],
            self.target_quat[pick],
            self.joint_lower,
            self.joint_upper,
            self.max_step,
            damping=self.config.ik_damping,
            iterations=self.config.ik_iterations,
        )
        joint_mode = self.mode[pick] == ArmMode.JOINT
        if np.any(joint_mode):
            step = ik.limit_joint_step(self.joint_target[pick] - q_cmd, self.max_step)
            q_pose[joint_mode] = q_cmd[joint_mode] + step[joint_mode]
            # A joint-mode arm reports its current pose as its target, so a later command
            # that sets only an orientation or only a position starts from where the arm is.
            target_pos, target_quat = self.target_pos[pick], self.target_quat[pick]
            target_pos[joint_mode] = ee_pos[joint_mode]
            target_quat[joint_mode] = ee_quat[joint_mode]
            self.target_pos[pick], self.target_quat[pick] = target_pos, target_quat
        if rows is None:
            self.q_cmd, self.residual = q_pose, residual
        else:
            self.q_cmd[rows], self.residual[rows] = q_pose, residual
        return self.q_cmd

    def _full(self, values: np.ndarray, pick: slice | np.ndarray) -> np.ndarray:
        """(K, ...) from the rows ``pick`` of (n, ...) ``values``; the other rows zero."""
        if isinstance(pick, slice):
            return values
        full = np.zeros((self.n_robots, *values.shape[1:]))
        full[pick] = values
        return full
