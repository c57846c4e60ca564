"""A scripted expert that solves the registered tasks from frames alone.

The expert is a small state machine over steps (approach, descend, grasp, lift, transit,
place, release, retreat). Each step names one arm, a goal pose computed from the frame when the
step starts, and optionally a gripper command and a dwell time. Every tick the arm's commanded
target moves toward the goal at a capped speed; a step ends once the measured grasp point is
within tolerance of the goal and the dwell has passed (or its time budget runs out).

Bot tutors and the fleet benchmark create one `ScriptedExpert` per robot and call
`next_command(frame)` each control tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim_fleet.frames import RobotFrame
from sim_fleet.robot import ik, workcell
from sim_fleet.robot.commands import RobotCommand
from sim_fleet.robot.model import FINGER_TRAVEL_M
from sim_fleet.tasks.base import Scene, Task, yaw_quat
from sim_fleet.tasks.registry import get_task

LEFT, RIGHT = 0, 1
_DOWN = np.array([0.0, 0.0, 1.0, 0.0])  # grasp site pointing straight down, jaw along world y
CARRY_Z = 0.97
FAST_M_S, SLOW_M_S, TURN_RAD_S = 0.35, 0.12, 1.6

Pose = tuple[np.ndarray, np.ndarray]


def top_down_quat(yaw_rad: float) -> np.ndarray:
    """(4,) orientation pointing the gripper down with its jaw axis turned by yaw_rad from y."""
    return ik.quat_multiply(np.asarray(yaw_quat(yaw_rad)), _DOWN)


# Gripper pointing along +y (toward the robot's left) with its jaw axis along world x.
SIDE_QUAT = ik.mat_to_quat(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))


def object_yaw(quat: np.ndarray) -> float:
    """Heading in [rad] of an upright object's x axis from its (4,) quaternion."""
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def grasp_yaw(name: str, quat: np.ndarray) -> float:
    """Gripper yaw in [rad] that closes the jaw across the object's narrow side."""
    obj = workcell.OBJECTS_BY_NAME[name]
    if obj.shape == "cylinder":
        return 0.0
    yaw = object_yaw(quat)
    hx, hy = obj.half_size[0], obj.half_size[1]
    if abs(hx - hy) < 1e-6:
        period = np.pi / 2  # square section: any quarter turn grips the same
    else:
        period = np.pi
        if hy > hx:
            yaw += np.pi / 2
    return float((yaw + period / 2) % period - period / 2)


def grasp_height_offset(name: str) -> float:
    """How far above the object's centre the grasp point goes in [m] (tall objects by the top)."""
    return max(0.0, workcell.OBJECTS_BY_NAME[name].half_height_m - 0.03)


def open_for(name: str) -> float:
    """Gripper opening command that clears the object by about 18 mm per side."""
    half_width = workcell.OBJECTS_BY_NAME[name].grasp_width_m / 2
    return float(min(1.0, (half_width + 0.018) / FINGER_TRAVEL_M))


@dataclass(slots=True)
class Step:
    """One step of a script.

    Attributes:
        arm: 0 left, 1 right.
        goal: returns the goal pose from the scene when the step starts; None keeps the arm.
        gripper: gripper opening set when the step starts; None keeps it.
        speed_m_s: speed of the commanded target at 1x in [m/s].
        tolerance_m: how close the measured grasp point must come in [m].
        dwell_s: time to stay after reaching the goal in [s] (at 1x).
    """

    arm: int
    goal: Callable[[Scene], Pose] | None = None
    gripper: float | None = None
    speed_m_s: float = FAST_M_S
    tolerance_m: float = 0.015
    dwell_s: float = 0.0


class ScriptedExpert:
    """Solves one task for one robot, one command per control tick.

    Args:
        task: task name or object.
        object_names: names of the rows of RobotFrame.object_pos.
        speed: speed factor in [0.5, 2]; scales motions and shortens dwells.

    Raises:
        ValueError: when speed is outside [0.5, 2].
        UnknownTaskError: when the task name is not registered.
    """

    def __init__(
        self,
        task: Task | str,
        object_names: tuple[str, ...] = workcell.OBJECT_NAMES,
        speed: float = 1.0,
    ) -> None:
        if not 0.5 <= speed <= 2.0:
            raise ValueError(f"speed must lie in [0.5, 2], got {speed}")
        self.task = get_task(task) if isinstance(task, str) else task
        self.object_names = object_names
        self.speed = speed
        self.reset()

    def reset(self) -> None:
        """Forget progress; the next frame starts a new episode."""
        self._steps: list[Step] = []
        self._index = 0
        self._goal: Pose | None = None
        self._step_started_s = 0.0
        self._reached_s: float | None = None
        self._last_t_s: float | None = None
        self._pos = np.zeros((2, 3))
        self._quat = np.zeros((2, 4))
        self._gripper = np.ones(2)
        self._home: Pose | None = None

    @property
    def done(self) -> bool:
        """Whether the script has run to its end (False before the first frame)."""
        return self._last_t_s is not None and self._index >= len(self._steps)

    def next_command(self, frame: RobotFrame) -> RobotCommand:
        """The command for this tick, given the robot's current frame."""
        if self._last_t_s is None:
            self._pos = frame.ee_pos.copy()
            self._quat = frame.ee_quat.copy()
            self._home = (frame.ee_pos.copy(), frame.ee_quat.copy())
            self._steps = build_script(self.task, Scene(frame, self.object_names), self._home)
            self._step_started_s = frame.t_s
            dt = 0.0
        else:
            dt = max(0.0, frame.t_s - self._last_t_s)
        self._last_t_s = frame.t_s
        if self._index < len(self._steps):
            self._advance(self._steps[self._index], frame, dt)
        return RobotCommand(
            pos=self._pos.copy(), quat=self._quat.copy(), gripper=self._gripper.copy()
        )

    def _advance(self, step: Step, frame: RobotFrame, dt: float) -> None:
        t, a = frame.t_s, step.arm
        if self._goal is None:
            if step.goal is None:
                self._goal = (self._pos[a].copy(), self._quat[a].copy())
            else:
                self._goal = step.goal(Scene(frame, self.object_names))
            if step.gripper is not None:
                self._gripper[a] = step.gripper
            self._step_started_s = t
        goal_pos, goal_quat = self._goal
        speed_m_s = step.speed_m_s * self.speed
        self._pos[a], moved_there = _toward(self._pos[a], goal_pos, speed_m_s * dt)
        self._quat[a], turned_there = _turn_toward(
            self._quat[a], goal_quat, TURN_RAD_S * self.speed * dt
        )
        if not (moved_there and turned_there):
            return
        distance = _norm(frame.ee_pos[a] - goal_pos)
        budget_s = 2.0 + 2.0 * distance / speed_m_s + step.dwell_s
        if distance < step.tolerance_m or t - self._step_started_s > budget_s:
            if self._reached_s is None:
                self._reached_s = t
            if t - self._reached_s >= step.dwell_s / self.speed:
                self._index += 1
                self._goal = None
                self._reached_s = None


# Single-pose helpers in plain Python floats: numpy's per-call overhead dominates at this size.


def _norm(vector: np.ndarray) -> float:
    return math.sqrt(sum(v * v for v in vector.tolist()))


def _toward(current: np.ndarray, goal: np.ndarray, max_step_m: float) -> tuple[np.ndarray, bool]:
    """Step a (3,) position toward goal by at most max_step_m [m]; True once there."""
    delta = goal - current
    dist = _norm(delta)
    if dist <= max_step_m:
        return goal, True
    return current + delta * (max_step_m / dist), False


def _turn_toward(
    current: np.ndarray, goal: np.ndarray, max_step_rad: float
) -> tuple[np.ndarray, bool]:
    """Turn a (4,) orientation toward goal by at most max_step_rad [rad]; True once there."""
    gw, gx, gy, gz = goal.tolist()
    cw, cx, cy, cz = current.tolist()
    # r = goal * conj(current): the rotation still to go, in the world frame.
    rw = gw * cw + gx * cx + gy * cy + gz * cz
    rx = -gw * cx + gx * cw - gy * cz + gz * cy
    ry = -gw * cy + gx * cz + gy * cw - gz * cx
    rz = -gw * cz - gx * cy + gy * cx + gz * cw
    if rw < 0.0:
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    sin_half = math.sqrt(rx * rx + ry * ry + rz * rz)
    angle = 2.0 * math.atan2(sin_half, rw)
    if angle <= max_step_rad:
        return goal, True
    s = math.sin(max_step_rad / 2) / sin_half
    qw, qx, qy, qz = math.cos(max_step_rad / 2), rx * s, ry * s, rz * s
    turned = np.array(
        [
            qw * cw - qx * cx - qy * cy - qz * cz,
            qw * cx + qx * cw + qy * cz - qz * cy,
            qw * cy - qx * cz + qy * cw + qz * cx,
            qw * cz + qx * cy - qy * cx + qz * cw,
        ]
    )
    return turned, False


# ---------------------------------------------------------------------------- scripts


def _object_pose(scene: Scene, name: str) -> Pose:
    return scene.pos(name).copy(), scene.quat(name).copy()


def pick_and_place_steps(
    arm: int, name: str, place_xy: tuple[float, float], container: workcell.Container
) -> list[Step]:
    """Steps that pick object `name` from the table and release it over `container`."""
    offset = grasp_height_offset(name)
    opening = open_for(name)
    half_h = workcell.OBJECTS_BY_NAME[name].half_height_m
    grasp_state: dict[str, float] = {}

    def pregrasp(scene: Scene) -> Pose:
        pos, quat = _object_pose(scene, name)
        grasp_state["yaw"] = grasp_yaw(name, quat)
        return pos + np.array([0.0, 0.0, offset + 0.12]), top_down_quat(grasp_state["yaw"])

    def grasp(scene: Scene) -> Pose:
        pos, quat = _object_pose(scene, name)
        z = max(pos[2] + offset, workcell.TABLE_TOP_Z + 0.016)
        return np.array([pos[0], pos[1], z]), top_down_quat(grasp_yaw(name, quat))

    def lift(scene: Scene) -> Pose:
        ee = scene.frame.ee_pos[arm]
        return np.array([ee[0], ee[1], CARRY_Z]), scene.frame.ee_quat[arm].copy()

    def release_yaw() -> float:
        # Square the object with the container's walls.
        return float(np.round(grasp_state.get("yaw", 0.0) / (np.pi / 2)) * (np.pi / 2))

    def over_place(scene: Scene) -> Pose:
        return np.array([place_xy[0], place_xy[1], CARRY_Z]), top_down_quat(release_yaw())

    def release(scene: Scene) -> Pose:
        z = container.floor_top_z + half_h + offset + 0.02
        return np.array([place_xy[0], place_xy[1], z]), top_down_quat(release_yaw())

    return [
        Step(arm, pregrasp, gripper=opening),
        Step(arm, grasp, speed_m_s=SLOW_M_S, tolerance_m=0.006),
        Step(arm, gripper=0.0, dwell_s=0.5),
        Step(arm, lift, speed_m_s=SLOW_M_S, tolerance_m=0.03),
        Step(arm, over_place, tolerance_m=0.03),
        Step(arm, release, speed_m_s=SLOW_M_S, tolerance_m=0.015),
        Step(arm, gripper=opening, dwell_s=0.4),
        Step(arm, over_place, tolerance_m=0.04),
    ]


def handover_steps(name: str, place_xy: tuple[float, float]) -> list[Step]:
    """Steps that pick `name` with the left arm, pass it to the right and place it in the tote."""
    left_steps = pick_and_place_steps(LEFT, name, (0.0, 0.0), workcell.TOTE)[:4]
    half_h = workcell.OBJECTS_BY_NAME[name].half_height_m
    handover_point = np.array([0.50, 0.0, CARRY_Z + 0.05])
    # The right hand grips the lower half from the side, well below the left fingers.
    below_centre = np.array([0.0, 0.0, -0.035])

    def present(scene: Scene) -> Pose:
        return handover_point.copy(), top_down_quat(0.0)

    def side_pregrasp(scene: Scene) -> Pose:
        approach_from = np.array([0.0, -0.13, 0.0])
        return scene.pos(name) + below_centre + approach_from, SIDE_QUAT.copy()

    def side_grasp_pose(scene: Scene) -> Pose:
        return scene.pos(name) + below_centre, SIDE_QUAT.copy()

    def left_retreat(scene: Scene) -> Pose:
        return scene.frame.ee_pos[LEFT] + np.array([0.0, 0.06, 0.10]), top_down_quat(0.0)

    def over_tote(scene: Scene) -> Pose:
        return np.array([place_xy[0], place_xy[1], CARRY_Z]), SIDE_QUAT.copy()

    def release(scene: Scene) -> Pose:
        # Grasp point 35 mm below the centre: the bottom ends up 40 mm above the floor.
        z = workcell.TOTE.floor_top_z + half_h - 0.035 + 0.04
        return np.array([place_xy[0], place_xy[1], z]), SIDE_QUAT.copy()

    def back_off(scene: Scene) -> Pose:
        return scene.frame.ee_pos[RIGHT] + np.array([0.0, -0.08, 0.12]), SIDE_QUAT.copy()

    return [
        *left_steps,
        Step(LEFT, present, tolerance_m=0.02, dwell_s=0.3),
        Step(RIGHT, side_pregrasp, gripper=0.8, tolerance_m=0.015),
        Step(RIGHT, side_grasp_pose, speed_m_s=SLOW_M_S, tolerance_m=0.008),
        Step(RIGHT, gripper=0.0, dwell_s=0.5),
        Step(LEFT, gripper=0.8, dwell_s=0.4),
        Step(LEFT, left_retreat, tolerance_m=0.03),
        Step(RIGHT, over_tote, tolerance_m=0.03),
        Step(RIGHT, release, speed_m_s=SLOW_M_S, tolerance_m=0.015),
        Step(RIGHT, gripper=0.8, dwell_s=0.4),
        Step(RIGHT, back_off, tolerance_m=0.04),
    ]


def _go_home(arm: int, home: Pose) -> Step:
    return Step(arm, lambda scene: (home[0][arm].copy(), home[1][arm].copy()), tolerance_m=0.03)


def build_script(task: Task, scene: Scene, home: Pose) -> list[Step]:
    """The steps that solve `task` from the layout in `scene`; home is (2, 3), (2, 4).

    Returns no steps when none of the task's objects is on the workcell.
    """
    destination = workcell.PACKING_BOX if task.name == "pack_items" else workcell.TOTE
    # Objects already where they belong stay there (an expert may take over mid-episode).
    placed = [n for n in task.objects_in_play(scene) if scene.inside(n, destination)]
    to_move = [n for n in task.objects_in_play(scene) if n not in placed]
    if not to_move:
        return []
    steps: list[Step] = []
    if task.name == "pick_place":
        steps += pick_and_place_steps(RIGHT, to_move[0], workcell.TOTE.center_xy, workcell.TOTE)
        steps.append(_go_home(RIGHT, home))
    elif task.name == "pack_items":
        box = workcell.PACKING_BOX
        cx, cy = box.center_xy
        slots = [(cx + dx, cy + dy) for dx in (-0.06, 0.06) for dy in (-0.06, 0.06)]
        for name in placed:
            slots.remove(
                min(slots, key=lambda s: np.linalg.norm(np.subtract(s, scene.pos(name)[:2])))
            )
        # Nearest items first, each into the free slot closest to it.
        order = sorted(to_move, key=lambda n: np.linalg.norm(scene.pos(n)[:2] - box.center_xy))
        for name in order:
            slot = min(slots, key=lambda s: np.linalg.norm(np.subtract(s, scene.pos(name)[:2])))
            slots.remove(slot)
            steps += pick_and_place_steps(LEFT, name, slot, box)
        steps.append(_go_home(LEFT, home))
    elif task.name == "handover":
        steps += handover_steps(to_move[0], workcell.TOTE.center_xy)
        steps += [_go_home(LEFT, home), _go_home(RIGHT, home)]
    else:
        raise ValueError(f"no script for task {task.name!r}")
    return steps
