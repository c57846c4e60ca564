"""K simulated Sonny robots sharing one MjModel, stepped together at the control rate.

`World` owns the model, one MjData per robot and the batched `FleetController`. A control tick
(`step`) runs IK for every arm in one batch, writes the servo commands and advances each robot
by one control period of physics substeps. Between ticks each MjData is kept with its position
stage computed (`mj_step1`), so poses and Jacobians read at a tick boundary match `qpos`.
A robot the caller leaves resting for a tick (``step_in_groups(..., resting=…)``) holds its
state exactly, its physics not advanced; only its clock moves on by the control period.

Commands from outside go through `apply_command`, which validates them first (see
`sim_fleet.robot.commands`). Pure simulation: no I/O besides compiling the model.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping, Sequence
from collections.abc import Set as AbstractSet
from typing import Any

import mujoco
import numpy as np

from sim_fleet.frames import ARMS, FrameBatch, RobotFrame
from sim_fleet.robot import ik, model, workcell
from sim_fleet.robot.commands import RobotCommand, parse_command, validate_command
from sim_fleet.robot.controller import ControllerConfig, FleetController
from sim_fleet.tasks import Task, get_task

_UP = np.array([1.0, 0.0, 0.0, 0.0])
# The arrays of a state message (docs/protocol.md), in the order `World.state_rows` gives them.
STATE_ARRAYS = (
    "ee_pos",
    "ee_quat",
    "target_pos",
    "target_quat",
    "gripper",
    "qpos",
    "qvel",
    "object_pos",
    "object_quat",
    "clamped",
)


def _arm_index(arm: int | str) -> int:
    if isinstance(arm, str):
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; valid arms are {list(ARMS)}")
        return ARMS.index(arm)
    if arm not in (0, 1):
        raise ValueError(f"arm index must be 0 (left) or 1 (right), got {arm}")
    return arm


class _RobotViews:
    """The per-tick reads of one MjData, made once: ``span`` is one read-only float64 view
    over the part of its buffer from ``qpos`` to the grasp sites' ``site_xmat``, so that a
    robot's whole state is copied into the batch with one array copy (`World._read_robot`)."""

    def __init__(self, d: mujoco.MjData, span_len: int) -> None:
        self.data = d
        self.ctrl = d.ctrl
        # MjData keeps its fixed-size arrays in one buffer; the span reaches from qpos into
        # the arrays after it (`World._index_data` checks the layout).
        self.span = np.lib.stride_tricks.as_strided(
            d.qpos, shape=(span_len,), strides=(d.qpos.itemsize,), writeable=False
        )


class World:
    """K robots in one shared model.

    Args:
        n_robots: number of robots K.
        control_hz: control rate in [Hz]; the physics timestep must divide its period.
        config: controller settings (its control_hz is replaced by `control_hz`).
        timestep_s: physics timestep in [s].

    Attributes:
        model: the shared MjModel.
        datas: one MjData per robot.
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
        self.datas = [mujoco.MjData(self.model) for _ in range(n_robots)]
        self.controller = FleetController(n_robots, self.config)
        self.joint_names = model.joint_names()
        self.object_names = workcell.OBJECT_NAMES
        self.camera_names = model.CAMERA_NAMES
        self.tasks: list[Task | None] = [None] * n_robots
        self._index_model()
        self._index_data()
        k, m = n_robots, self.model
        # Batch copies of every robot's state, refreshed after each tick: row i of `_span` is
        # robot i's span (see `_RobotViews`), and the state arrays are views into it.
        self._time = np.zeros(k)
        self._span = np.zeros((k, self._span_len))
        self._qpos = self._span_field("qpos", 0, (m.nq,))
        self._qvel = self._span_field("qvel", 0, (self._n_robot_q,))
        self._ee_pos = self._span_field("site_xpos", 3 * self._site_slice.start, (2, 3))
        self._ee_mat = self._span_field("site_xmat", 9 * self._site_slice.start, (2, 9))
        self._xaxis = self._span_field("xaxis", 0, (self._n_robot_q, 3))
        self._xanchor = self._span_field("xanchor", 0, (self._n_robot_q, 3))
        self._ee_quat = np.tile(_UP, (k, 2, 1))
        self._gripper_open = np.ones((k, 2))
        self._ctrl = np.zeros((k, m.nu))
        self._views = [_RobotViews(d, self._span_len) for d in self.datas]
        self._ctrl_rows = list(self._ctrl)  # row views, made once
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

    def _index_data(self) -> None:
        """Where the arrays a tick reads lie in an MjData's buffer, in float64 from qpos."""
        sites_end = self._site_slice.stop
        reads = {  # array → float64 entries read from its start
            "qpos": self.model.nq,
            "qvel": self._n_robot_q,
            "xanchor": 3 * self._n_robot_q,
            "xaxis": 3 * self._n_robot_q,
            "site_xpos": 3 * sites_end,
            "site_xmat": 9 * sites_end,
        }
        layouts = {
            tuple(getattr(d, name).ctypes.data - d.qpos.ctypes.data for name in reads)
            for d in self.datas
        }
        offsets = layouts.pop()
        if layouts or any(o < 0 or o % 8 for o in offsets):
            raise RuntimeError("MjData arrays are not laid out in one buffer after qpos")
        self._span_offsets = {name: o // 8 for name, o in zip(reads, offsets, strict=True)}
        self._span_len = max(self._span_offsets[name] + size for name, size in reads.items())

    def _span_field(self, name: str, start: int, shape: tuple[int, ...]) -> np.ndarray:
        """A (K, *shape) view into `_span` of MjData array ``name`` from its entry ``start``
        (C order within a row)."""
        span, size = self._span, np.dtype(np.float64).itemsize
        inner = [size * math.prod(shape[j + 1 :]) for j in range(len(shape))]
        return np.ndarray(
            (span.shape[0], *shape),
            dtype=np.float64,
            buffer=span,
            offset=(self._span_offsets[name] + start) * size,
            strides=(span.strides[0], *inner),
        )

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
        m, d = self.model, self.datas[i]
        resolved = get_task(task) if isinstance(task, str) else task
        self.tasks[i] = resolved
        mujoco.mj_resetData(m, d)
        home = model.home_arm_qpos()
        d.qpos[self._arm_qadr] = home
        d.qpos[self._finger_qadr] = model.FINGER_TRAVEL_M
        placements = resolved.layout(np.random.default_rng(seed)) if resolved else {}
        for index, name in enumerate(self.object_names):
            if name in placements:
                pos, quat = placements[name]
            else:
                pos, quat = workcell.parking_position(index), _UP
            self._write_object_pose(d, name, pos, quat)
        self._ctrl[i, self._arm_act] = home
        self._ctrl[i, self._gripper_act] = self._gripper_ctrl(np.ones(2))
        d.ctrl[:] = self._ctrl[i]
        mujoco.mj_forward(m, d)
        self._refresh_robot(i)
        self.controller.reset_robot(i, home, self._ee_pos[i], self._ee_quat[i], np.ones(2))
        return self.frame(i)

    def _write_object_pose(self, d: mujoco.MjData, name: str, pos: Any, quat: Any) -> None:
        adr, dadr = self._obj_qadr[name], self._obj_dadr[name]
        d.qpos[adr : adr + 3] = pos
        d.qpos[adr + 3 : adr + 7] = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
        d.qvel[dadr : dadr + 6] = 0.0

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
        d = self.datas[i]
        self._write_object_pose(d, name, pos, _UP if quat is None else quat)
        # Refresh the position stage so the next tick starts from the new pose.
        mujoco.mj_step1(self.model, d)
        self._refresh_robot(i)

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
        self.controller.apply(i, checked, self.datas[i].time)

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

        IK runs for every robot first; then each group (together they must cover every
        robot once) is stepped and read, and yielded, so a caller can publish those robots'
        states while the next group steps. After the last group the World is where `step`
        leaves it.

        The robots in ``resting`` (robot indexes; each still in one group) are not stepped:
        their physics state, and so their frame, stays exactly as it was, and only their
        time advances by the control period. Resting suits a robot that holds still with
        nobody driving it; the next tick it is not resting it steps on from that state.
        """
        # Arm joints are hinges: the Jacobian follows from their axes and anchors.
        jac = ik.hinge_jacobian(
            self._xaxis[:, self._arm_jnt], self._xanchor[:, self._arm_jnt], self._ee_pos
        )
        q_meas = self._qpos[:, self._arm_qadr]
        q_cmd = self.controller.update(self._time, q_meas, self._ee_pos, self._ee_quat, jac)
        self._ctrl[:, self._arm_act] = q_cmd
        self._ctrl[:, self._gripper_act] = self._gripper_ctrl(self.controller.gripper_cmd)
        m, substeps = self.model, self.substeps
        period_s = substeps * m.opt.timestep
        views, ctrl_rows, times, spans = self._views, self._ctrl_rows, self._time, self._span
        for group in groups:
            for i in group:
                v = views[i]
                d = v.data
                if i in resting:
                    d.time += period_s
                    times[i] = d.time
                    continue
                v.ctrl[:] = ctrl_rows[i]
                for _ in range(substeps):
                    mujoco.mj_step2(m, d)
                    mujoco.mj_step1(m, d)
                times[i] = d.time  # `_read_robot`, inlined: this loop is the fleet's hot path
                spans[i] = v.span
            self._finish_rows(list(group))
            yield group

    @staticmethod
    def _gripper_ctrl(opening: np.ndarray) -> np.ndarray:
        """Tendon targets in [m] for gripper opening commands in [0, 1]."""
        closed = model.GRIPPER_CTRL_CLOSED_M
        return closed + opening * (model.FINGER_TRAVEL_M - closed)

    def _read_robot(self, i: int) -> None:
        """Copy robot i's measured state and joint axes into the batch arrays."""
        v = self._views[i]
        self._time[i] = v.data.time
        self._span[i] = v.span

    def _refresh_robot(self, i: int) -> None:
        """Robot i's batch entries after a change outside the tick (reset, teleport)."""
        self._read_robot(i)
        self._finish_rows([i])

    def _gripper_opening(self, qpos: np.ndarray) -> np.ndarray:
        """(n, 2) gripper openings in [0, 1] from (n, nq) joint positions."""
        fingers = qpos[:, self._finger_qadr]
        return np.clip(fingers.mean(axis=-1) / model.FINGER_TRAVEL_M, 0.0, 1.0)  # type: ignore[no-any-return]

    def _finish_rows(self, rows: list[int]) -> None:
        """The batch entries derived from the copied state of robots ``rows``: end-effector
        quaternions (w >= 0) and gripper openings, for the rows at once (per robot, the
        Python around each conversion would cost more than the conversion)."""
        mats = self._ee_mat[rows]
        self._ee_quat[rows] = ik.mat_to_quat(mats.reshape(len(rows), 2, 3, 3))
        self._gripper_open[rows] = self._gripper_opening(self._qpos[rows])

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

    def state_rows(self, rows: Sequence[int]) -> tuple[list[float], list[tuple[np.ndarray, ...]]]:
        """The state of the robots ``rows`` as a state message carries it: their times in
        [s], and for each robot its arrays in `STATE_ARRAYS` order, flattened, float32
        (``clamped`` bool). Each field is converted for all rows at once; a robot's arrays
        are rows of those batches (contiguous, so orjson writes them directly)."""
        index = np.asarray(rows, dtype=np.intp)
        n, c, f32 = len(index), self.controller, np.float32
        objects = self._qpos[index][:, self._obj_qslice].reshape(n, -1, 7)
        fields = (
            self._ee_pos[index].astype(f32).reshape(n, -1),
            self._ee_quat[index].astype(f32).reshape(n, -1),
            c.target_pos[index].astype(f32).reshape(n, -1),
            c.target_quat[index].astype(f32).reshape(n, -1),
            self._gripper_open[index].astype(f32),
            self._qpos[index, : self._n_robot_q].astype(f32),
            self._qvel[index].astype(f32),
            objects[..., :3].astype(f32).reshape(n, -1),
            objects[..., 3:].astype(f32).reshape(n, -1),
            c.clamped[index],
        )
        return self._time[index].tolist(), list(zip(*(list(f) for f in fields), strict=True))

    def finite(self) -> np.ndarray:
        """(K,) True for each robot whose joint positions are all finite (physics sound)."""
        return np.isfinite(self._qpos).all(axis=1)  # type: ignore[no-any-return]

    def time_s(self, i: int) -> float:
        """Robot i's time since its last reset in [s]."""
        return float(self.datas[i].time)
