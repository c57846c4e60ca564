"""K simulated Sonny robots sharing one MjModel, stepped together at the control rate.

`World` owns the model, the robots' physics in one `mujoco.batch.Batch` (one MjData per robot,
stepped in C: a group of robots is one call, with no Python per robot) and the batched
`FleetController`. A control tick (`step`) runs IK for every arm in one batch, writes the servo
commands and advances each robot by one control period of physics substeps. Between ticks each
robot is kept with its position and velocity stages computed (as `mj_step1` leaves them), so
poses and Jacobians read at a tick boundary match `qpos`; the batch hands them over as
(K, ...) arrays.
A robot the caller leaves resting for a tick (``step_in_groups(..., resting=…)``) holds its
state exactly, its physics not advanced; only its clock moves on by the control period.

Commands from outside go through `apply_command`, which validates them first (see
`sim_fleet.robot.commands`). Pure simulation: no I/O besides compiling the model.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator, Mapping, Sequence
from collections.abc import Set as AbstractSet
from typing import Any

import mujoco
import numpy as np
from mujoco import batch as mj_batch

from sim_fleet.frames import ARMS, FrameBatch, RobotFrame
from sim_fleet.robot import ik, model, workcell
from sim_fleet.robot.commands import (
    RobotCommand,
    TargetBatch,
    parse_command,
    validate_command,
)
from sim_fleet.robot.controller import ControllerConfig, FleetController
from sim_fleet.tasks import Task, get_task

_UP = np.array([1.0, 0.0, 0.0, 0.0])


def _arm_index(arm: int | str) -> int:
    if isinstance(arm, str):
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; valid arms are {list(ARMS)}")
        return ARMS.index(arm)
    if arm not in (0, 1):
        raise ValueError(f"arm index must be 0 (left) or 1 (right), got {arm}")
    return arm


class World:
    """K robots in one shared model.

    Args:
        n_robots: number of robots K.
        control_hz: control rate in [Hz]; the physics timestep must divide its period.
        config: controller settings (its control_hz is replaced by `control_hz`).
        timestep_s: physics timestep in [s].

    Attributes:
        model: the shared MjModel.
        controller: the batched control state.
        joint_names: names of the robot joints in RobotFrame.qpos order.
        object_names: names of the graspable objects in RobotFrame.object_pos order.
        camera_names: the model's cameras (head and both wrists), for renderers.
        substeps: physics steps per control tick.
        tasks: the task each robot was last reset for (None when reset without one).
    """

    def __init__(
        self,
        n_robots: int,
        control_hz: float = 50.0,
        config: ControllerConfig | None = None,
        timestep_s: float = model.TIMESTEP_S,
    ) -> None:
        if n_robots < 1:
            raise ValueError(f"n_robots must be at least 1, got {n_robots}")
        period_s = 1.0 / control_hz
        self.substeps = round(period_s / timestep_s)
        if self.substeps < 1 or abs(self.substeps * timestep_s - period_s) > 1e-9:
            raise ValueError(
                f"control period {period_s} s is not a whole number of {timestep_s} s steps"
            )
        self.config = dataclasses.replace(config or ControllerConfig(), control_hz=control_hz)
        self.n_robots = n_robots
        self.control_hz = control_hz
        self.model = model.build_model(timestep_s)
        # Every robot's physics in one C batch: a step of many robots is one call, with no
        # Python per robot, and the fields a tick reads come back as (K, ...) arrays. The
        # model puts resting bodies to sleep, which a persistent batch (one MjData per
        # robot, kept between calls) supports.
        self._batch = mj_batch.Batch(self.model, n_robots, nthread=1, persistent=True)
        self.controller = FleetController(n_robots, self.config)
        self.joint_names = model.joint_names()
        self.object_names = workcell.OBJECT_NAMES
        self.camera_names = model.CAMERA_NAMES
        self.tasks: list[Task | None] = [None] * n_robots
        self._index_model()
        self._bind_fields()
        # Robots whose last step MuJoCo refused (`mj_batch.SimulationError`): their state is
        # what it was before that step, and `finite` reports them as unsound.
        self._failed = np.zeros(n_robots, dtype=bool)
        # With time_physics set (a benchmark sets it), the CPU in [s] of this thread inside
        # the physics steps, and the robot steps they made: what the physics costs as the
        # fleet runs it, between sleeps that leave caches cold (a bare step in a tight loop
        # is cheaper). Off by default: reading a thread's CPU clock is a system call.
        self.time_physics = False
        self.physics_cpu_s = 0.0
        self.physics_robot_steps = 0
        for i in range(n_robots):
            self.reset(i)

    def _index_model(self) -> None:
        m = self.model
        joint_ids = [m.joint(name).id for name in self.joint_names]
        # Robot joints come first in the tree, one qpos and one dof each, so their qpos,
        # qvel, xaxis and xanchor are leading slices.
        first = np.arange(len(joint_ids))
        qadr = [m.jnt_qposadr[j] for j in joint_ids]
        dadr = [m.jnt_dofadr[j] for j in joint_ids]
        if not (np.array_equal(joint_ids, first) and np.array_equal(qadr, first)):
            raise RuntimeError("robot joints must come first in the model")
        if not np.array_equal(dadr, first):
            raise RuntimeError("robot joints must have one dof each")
        self._n_robot_q = len(joint_ids)
        arm_joints = [[m.joint(f"{a}_{j}").id for j in model.ARM_JOINTS] for a in ARMS]
        self._arm_qadr = np.array([[m.jnt_qposadr[j] for j in arm] for arm in arm_joints])
        self._arm_jnt = np.array(arm_joints)
        finger_joints = [[m.joint(f"{a}_{j}").id for j in model.FINGER_JOINTS] for a in ARMS]
        self._finger_qadr = np.array([[m.jnt_qposadr[j] for j in arm] for arm in finger_joints])
        self._arm_act = np.array(
            [[m.actuator(f"{a}_{j}").id for j in model.ARM_JOINTS] for a in ARMS]
        )
        self._gripper_act = np.array([m.actuator(f"{a}_gripper").id for a in ARMS])
        self._site_ids = np.array([m.site(f"{a}_grasp").id for a in ARMS])
        if self._site_ids[1] != self._site_ids[0] + 1:
            raise RuntimeError("the grasp sites must be consecutive, left then right")
        self._site_slice = slice(int(self._site_ids[0]), int(self._site_ids[0]) + 2)
        # A grasp site's orientation is its hand's times the site's fixed offset, q ⊗ s: as a
        # linear map of q, one (4, 4) matrix per arm, whose row k is e_k ⊗ s.
        self._site_body = m.site_bodyid[self._site_ids].copy()
        self._site_offset = np.stack(
            [ik.quat_multiply(np.eye(4), m.site_quat[site]) for site in self._site_ids]
        )
        obj_joints = [m.joint(name).id for name in self.object_names]
        first = m.jnt_qposadr[obj_joints[0]]
        if not np.array_equal(
            [m.jnt_qposadr[j] for j in obj_joints], first + 7 * np.arange(len(obj_joints))
        ):
            raise RuntimeError("object free joints must be contiguous in qpos")
        self._obj_qslice = slice(first, first + 7 * len(obj_joints))
        self._obj_qadr = {
            name: m.jnt_qposadr[j] for name, j in zip(self.object_names, obj_joints, strict=True)
        }
        self._obj_dadr = {
            name: m.jnt_dofadr[j] for name, j in zip(self.object_names, obj_joints, strict=True)
        }

    def _bind_fields(self) -> None:
        """The batch arrays a tick reads and writes, (K, ...) each, bound once.

        State fields (time, qpos, qvel, ctrl) are live views of the robots' state: a write
        is the robot's state at its next step. The others are read-only copies the batch
        refreshes for the robots of each call, at the state the call leaves (the position
        and velocity stages, as `mj_step1` computes them)."""
        b, n = self._batch, self._n_robot_q
        self._time = b.bind("time")
        self._qpos = b.bind("qpos")
        self._qvel_all = b.bind("qvel")
        self._qvel = self._qvel_all[:, :n]
        self._ctrl = b.bind("ctrl")
        self._xaxis = b.bind("xaxis")[:, :n]
        self._xanchor = b.bind("xanchor")[:, :n]
        self._ee_pos = b.bind("site_xpos")[:, self._site_slice]
        self._xquat = b.bind("xquat")
        self._ee_quat = np.tile(_UP, (self.n_robots, 2, 1))
        self._gripper_open = np.ones((self.n_robots, 2))

    # ------------------------------------------------------------------ reset and scene

    def reset(self, i: int, task: str | Task | None = None, seed: int = 0) -> RobotFrame:
        """Reset robot i to its home pose with the objects of `task` laid out from `seed`.

        Objects the task does not use are parked on the floor behind the robot. The robot
        holds its home pose until the first command.

        Args:
            i: robot index.
            task: task name or object; None parks every object.
            seed: seed of the task's layout randomization.

        Returns:
            The frame at time 0.

        Raises:
            UnknownTaskError: when `task` names no registered task.
        """
        resolved = get_task(task) if isinstance(task, str) else task
        self.tasks[i] = resolved
        ids = np.array([i], dtype=np.int32)
        # The model's defaults, then the pose written into the state and computed once.
        self._batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE.value)
        self._failed[i] = False
        home = model.home_arm_qpos()
        qpos = self._qpos[i]
        qpos[self._arm_qadr] = home
        qpos[self._finger_qadr] = model.FINGER_TRAVEL_M
        placements = resolved.layout(np.random.default_rng(seed)) if resolved else {}
        for index, name in enumerate(self.object_names):
            if name in placements:
                pos, quat = placements[name]
            else:
                pos, quat = workcell.parking_position(index), _UP
            self._write_object_pose(i, name, pos, quat)
        self._ctrl[i, self._arm_act] = home
        self._ctrl[i, self._gripper_act] = self._gripper_ctrl(np.ones(2))
        self._forward(ids, mujoco.mjtStage.mjSTAGE_ACC.value)
        self._finish_rows([i])
        self.controller.reset_robot(i, home, self._ee_pos[i], self._ee_quat[i], np.ones(2))
        return self.frame(i)

    def _write_object_pose(self, i: int, name: str, pos: Any, quat: Any) -> None:
        adr, dadr = self._obj_qadr[name], self._obj_dadr[name]
        qpos = self._qpos[i]
        qpos[adr : adr + 3] = pos
        qpos[adr + 3 : adr + 7] = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
        self._qvel_all[i, dadr : dadr + 6] = 0.0

    def place_object(
        self, i: int, name: str, pos: np.ndarray, quat: np.ndarray | None = None
    ) -> None:
        """Teleport object `name` of robot i to a pose at rest.

        Args:
            i: robot index.
            name: object name (see `object_names`).
            pos: (3,) position in [m].
            quat: (4,) orientation; upright when None.

        Raises:
            ValueError: when `name` is not an object of the model.
        """
        if name not in self._obj_qadr:
            raise ValueError(
                f"unknown object {name!r}; valid objects are {list(self.object_names)}"
            )
        self._write_object_pose(i, name, pos, _UP if quat is None else quat)
        # Refresh the position stage so the next tick starts from the new pose.
        self._forward(np.array([i], dtype=np.int32), mujoco.mjtStage.mjSTAGE_VEL.value)
        self._finish_rows([i])

    # ------------------------------------------------------------------ commands

    def apply_command(self, i: int, command: RobotCommand | Mapping[str, Any]) -> None:
        """Validate a command and hand it to robot i's controller.

        Args:
            i: robot index.
            command: a `RobotCommand` or an untrusted mapping (see `parse_command`).

        Raises:
            InvalidCommandError: when the command is refused; the robot is not affected.
        """
        if isinstance(command, RobotCommand):
            checked = validate_command(command)  # returns at once if parse_command made it
        else:
            checked = parse_command(command)
        self.controller.apply(i, checked, float(self._time[i]))

    def apply_targets(self, rows: Sequence[int], batch: TargetBatch) -> np.ndarray:
        """Hand already validated targets to the robots ``rows`` at once, as `apply_command`
        hands each command (`FleetController.apply_targets`).

        Args:
            rows: (m,) distinct robot indexes, one per command of `batch`.
            batch: the commands (`sim_fleet.robot.commands.parse_target_batch`).

        Returns:
            (m,) the robots' times in [s] when they took the commands.
        """
        index = np.asarray(rows, dtype=np.intp)
        t_s = self._time[index]  # a copy: the next tick moves the clocks on
        self.controller.apply_targets(index, batch, t_s)
        return t_s

    def set_pose_target(
        self, i: int, arm: int | str, pos: np.ndarray, quat: np.ndarray | None = None
    ) -> None:
        """Set one arm's end-effector target; pos (3,) in [m], quat (4,) (w, x, y, z)."""
        a = _arm_index(arm)
        active = np.zeros(2, dtype=bool)
        active[a] = True
        full_pos = self.controller.target_pos[i].copy()
        full_pos[a] = pos
        full_quat = self.controller.target_quat[i].copy()
        if quat is not None:
            full_quat[a] = quat
        self.apply_command(i, RobotCommand(pos=full_pos, quat=full_quat, active=active))

    def set_gripper(self, i: int, arm: int | str, opening: float) -> None:
        """Set one arm's gripper opening command in [0, 1] (0 closed, 1 open)."""
        gripper = self.controller.gripper_cmd[i].copy()
        gripper[_arm_index(arm)] = opening
        self.apply_command(i, RobotCommand(gripper=gripper))

    def set_joint_targets(self, i: int, joints: np.ndarray) -> None:
        """Put both arms of robot i in joint mode; joints (2, 6) in [rad] (clipped to limits)."""
        self.apply_command(i, RobotCommand(joints=np.asarray(joints, dtype=float)))

    # ------------------------------------------------------------------ stepping

    def step(self) -> None:
        """Advance every robot by one control period: IK, then the physics substeps."""
        for _ in self.step_in_groups([range(self.n_robots)]):
            pass

    def step_in_groups(
        self, groups: Sequence[Sequence[int]], resting: AbstractSet[int] = frozenset()
    ) -> Iterator[Sequence[int]]:
        """`step`, yielding each group of robots as soon as its physics is done.

        IK runs for every robot that steps first; then each group (together they must cover every
        robot once) is stepped and read, and yielded, so a caller can publish those robots'
        states while the next group steps. After the last group the World is where `step`
        leaves it.

        The robots in ``resting`` (robot indexes; each still in one group) are not stepped:
        their physics state, and so their frame, stays exactly as it was, and only their
        time advances by the control period, and their IK does not run. Resting suits a
        robot that holds still with nobody driving it; the next tick it is not resting it
        steps on from that state.
        """
        period_s = self.substeps * self.model.opt.timestep
        stepped = np.ones(self.n_robots, dtype=bool)
        if resting:
            stepped[list(resting)] = False
        # IK for the robots that step: a resting robot's command is not used this tick.
        rows = None if not resting else np.flatnonzero(stepped)
        pick: slice | np.ndarray = slice(None) if rows is None else rows
        ee_pos, ee_quat = self._ee_pos[pick], self._ee_quat[pick]
        # Arm joints are hinges: the Jacobian follows from their axes and anchors.
        jac = ik.hinge_jacobian(
            self._xaxis[pick][:, self._arm_jnt], self._xanchor[pick][:, self._arm_jnt], ee_pos
        )
        q_meas = self._qpos[pick][:, self._arm_qadr]
        q_cmd = self.controller.update(self._time[pick], q_meas, ee_pos, ee_quat, jac, rows)
        self._ctrl[:, self._arm_act] = q_cmd
        self._ctrl[:, self._gripper_act] = self._gripper_ctrl(self.controller.gripper_cmd)
        for group in groups:
            ids = np.sort(np.asarray(group, dtype=np.int32))
            moving = ids[stepped[ids]]
            if len(moving) < len(ids):
                self._time[ids[~stepped[ids]]] += period_s
            if len(moving):
                self._step(moving)
            self._finish_rows(ids)
            yield group

    def _step(self, rows: np.ndarray) -> None:
        """One control period of physics for the robots ``rows`` (sorted int32 indexes), in
        one batch call that leaves their position and velocity stages computed."""
        timed = self.time_physics
        started = time.thread_time() if timed else 0.0  # the batch steps in this thread
        try:
            self._batch.step(rows, self.substeps, mujoco.mjtStage.mjSTAGE_VEL.value)
        except mj_batch.SimulationError as exc:
            # The other robots stepped on; these kept their state (see `finite`).
            self._failed[exc.ids] = True
        if timed:
            self.physics_cpu_s += time.thread_time() - started
            self.physics_robot_steps += len(rows) * self.substeps

    def _forward(self, rows: np.ndarray, stage: int) -> None:
        """The forward stages up to ``stage`` at the current state of robots ``rows``."""
        try:
            self._batch.forward(rows, stage)
        except mj_batch.SimulationError as exc:
            self._failed[exc.ids] = True

    @staticmethod
    def _gripper_ctrl(opening: np.ndarray) -> np.ndarray:
        """Tendon targets in [m] for gripper opening commands in [0, 1]."""
        closed = model.GRIPPER_CTRL_CLOSED_M
        return closed + opening * (model.FINGER_TRAVEL_M - closed)

    def _gripper_opening(self, qpos: np.ndarray) -> np.ndarray:
        """(n, 2) gripper openings in [0, 1] from (n, nq) joint positions."""
        fingers = qpos[:, self._finger_qadr]
        # The mean as np.mean takes it (a sum, then / count), without its overhead.
        opening = fingers.sum(axis=-1) / fingers.shape[-1] / model.FINGER_TRAVEL_M
        return np.clip(opening, 0.0, 1.0, out=opening)  # type: ignore[no-any-return]

    def _finish_rows(self, rows: Sequence[int] | np.ndarray) -> None:
        """The batch entries derived from the state of robots ``rows``: end-effector
        quaternions (w >= 0) and gripper openings, for the rows at once (per robot, the
        Python around each conversion would cost more than the conversion)."""
        # (n, 2, 1, 4) hand quaternions times each arm's site offset (4, 4): (n, 2, 4).
        index = np.asarray(rows)
        hands = self._xquat[index][:, self._site_body]
        quat = (hands[:, :, None, :] @ self._site_offset)[:, :, 0]
        np.negative(quat, out=quat, where=quat[..., :1] < 0.0)
        self._ee_quat[index] = quat
        self._gripper_open[index] = self._gripper_opening(self._qpos[index])

    # ------------------------------------------------------------------ state

    def frame(self, i: int, copy: bool = True) -> RobotFrame:
        """The current state of robot i; with copy=False its arrays are views that the next
        tick overwrites (for a caller that converts them at once)."""
        c = self.controller
        objects = self._qpos[i, self._obj_qslice].reshape(-1, 7)
        fields = (
            self._qpos[i, : self._n_robot_q],
            self._qvel[i],
            self._ee_pos[i],
            self._ee_quat[i],
            self._gripper_open[i],
            c.target_pos[i],
            c.target_quat[i],
            objects[:, :3],
            objects[:, 3:],
            c.clamped[i],
        )
        if copy:
            fields = tuple(f.copy() for f in fields)
        return RobotFrame(float(self._time[i]), *fields)

    def frame_batch(self, rows: Sequence[int]) -> FrameBatch:
        """The current state of the robots ``rows``, copied into one batch (row j is
        robot ``rows[j]``): what a frame tick sends to the recorder in one piece."""
        index = np.asarray(rows, dtype=np.intp)
        c, n = self.controller, self._n_robot_q
        objects = self._qpos[index][:, self._obj_qslice].reshape(len(index), -1, 7)
        return FrameBatch(
            self._time[index],
            self._qpos[index, :n],
            self._qvel[index],
            self._ee_pos[index],
            self._ee_quat[index],
            self._gripper_open[index],
            c.target_pos[index],
            c.target_quat[index],
            objects[..., :3].copy(),
            objects[..., 3:].copy(),
            c.clamped[index],
        )

    def finite(self) -> np.ndarray:
        """(K,) True for each robot whose joint positions are all finite and whose last
        step MuJoCo took (physics sound)."""
        return np.isfinite(self._qpos).all(axis=1) & ~self._failed  # type: ignore[no-any-return]

    def data(self, i: int, out: mujoco.MjData | None = None) -> mujoco.MjData:
        """A copy of robot i's whole MjData as its last step or reset left it (positions,
        contacts, sleep state, derived fields), to render or inspect; written into ``out``
        when given (an MjData of `model`). Writes to it do not reach the robot."""
        return self._batch.get_data(i, out)

    def time_s(self, i: int) -> float:
        """Robot i's time since its last reset in [s]."""
        return float(self._time[i])
