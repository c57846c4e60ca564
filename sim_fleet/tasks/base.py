"""What a task is: its description, seeded layout, subtask detection and success predicate.

Detection reads only a `RobotFrame` (object poses, grasp points, gripper openings), so it
works the same in the shard, on a recorded episode, or in a bot tutor that sees frames over
the bus. `TaskProgress` latches subtask completions over an episode; `update_progresses`
checks many robots' episodes at once, with the same results.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from sim_fleet.frames import ARMS, FrameBatch, RobotFrame
from sim_fleet.robot import workcell
from sim_fleet.tasks.scene_batch import (
    GAP_PER_OPENING_M,
    IN_PLAY_MIN_X,
    GraspLimits,
    SceneBatch,
    grasp_limits,
)

Placement = tuple[tuple[float, float, float], tuple[float, float, float, float]]


def yaw_quat(yaw_rad: float) -> tuple[float, float, float, float]:
    """Upright orientation turned by yaw_rad about the world z axis (w, x, y, z)."""
    return (float(np.cos(yaw_rad / 2)), 0.0, 0.0, float(np.sin(yaw_rad / 2)))


def rest_height(name: str) -> float:
    """Height in [m] of an object's centre when it stands upright on the table."""
    return workcell.TABLE_TOP_Z + workcell.OBJECTS_BY_NAME[name].half_height_m


def sample_layout(
    rng: np.random.Generator,
    names: tuple[str, ...],
    lower_xy: tuple[float, float],
    upper_xy: tuple[float, float],
    min_distance_m: float,
    max_yaw_rad: float = 0.6,
) -> dict[str, Placement]:
    """Place objects upright on the table at random, at least min_distance_m apart.

    Args:
        rng: random generator (seeded by the caller).
        names: objects to place.
        lower_xy: (2,) lower corner of the region in [m].
        upper_xy: (2,) upper corner of the region in [m].
        min_distance_m: smallest centre-to-centre distance in [m].
        max_yaw_rad: yaw is drawn from [-max_yaw_rad, max_yaw_rad].

    Raises:
        RuntimeError: when the objects do not fit in the region.
    """
    placed: list[np.ndarray] = []
    for _ in range(1000):
        candidate = rng.uniform(lower_xy, upper_xy)
        if all(np.linalg.norm(candidate - other) >= min_distance_m for other in placed):
            placed.append(candidate)
            if len(placed) == len(names):
                break
    else:
        raise RuntimeError(f"could not place {names} {min_distance_m} m apart")
    yaws = rng.uniform(-max_yaw_rad, max_yaw_rad, size=len(names))
    return {
        name: ((float(xy[0]), float(xy[1]), rest_height(name)), yaw_quat(yaw))
        for name, xy, yaw in zip(names, placed, yaws, strict=True)
    }


class Scene:
    """Geometric predicates over one frame.

    Args:
        frame: the robot state.
        object_names: names of the rows of frame.object_pos.
    """

    def __init__(
        self,
        frame: RobotFrame,
        object_names: tuple[str, ...],
        index: dict[str, int] | None = None,
    ) -> None:
        self.frame = frame
        # ``index``: object name → row, when the caller keeps one for many frames.
        self._index = {name: i for i, name in enumerate(object_names)} if index is None else index
        # A task asks the same grasp question for its subtasks and for success.
        self._held_by: dict[tuple[str, str], bool] = {}
        self._object_names = object_names
        self._limits: GraspLimits | None = None

    def pos(self, name: str) -> np.ndarray:
        """(3,) position of object `name` in [m]."""
        return self.frame.object_pos[self._index[name]]

    def quat(self, name: str) -> np.ndarray:
        """(4,) orientation of object `name`."""
        return self.frame.object_quat[self._index[name]]

    def in_play(self, name: str) -> bool:
        """Whether the object is out on the workcell rather than parked."""
        return bool(self.pos(name)[0] > IN_PLAY_MIN_X)

    def held_by(self, name: str, arm: str) -> bool:
        """Whether the arm's jaw is closed on the object.

        The object must sit near the grasp point and the jaw gap must match one of the
        object's horizontal widths, so an empty closed gripper or an open one do not count.
        """
        key = (name, arm)
        held = self._held_by.get(key)
        if held is None:
            held = self._held_by[key] = self._grasped(name, ARMS.index(arm))
        return held

    def _grasped(self, name: str, a: int) -> bool:
        limits = self._limits
        if limits is None:
            limits = self._limits = grasp_limits(tuple(self._object_names))
        k = self._index[name]
        # Summed left to right, as `SceneBatch.grasped` sums it.
        x, y, z = (self.frame.object_pos[k] - self.frame.ee_pos[a]).tolist()
        if x * x + y * y + z * z > limits.reach_sq_m2[k]:
            return False
        gap_m = GAP_PER_OPENING_M * float(self.frame.gripper[a])
        return bool(limits.lowest_gap_m[k] < gap_m < limits.highest_gap_m[k])

    def held(self, name: str) -> bool:
        """Whether either gripper holds the object."""
        return any(self.held_by(name, arm) for arm in ARMS)

    def lifted(self, name: str, height_m: float = 0.03) -> bool:
        """Whether the object is at least height_m above its resting height on the table."""
        return bool(self.pos(name)[2] > rest_height(name) + height_m)

    def inside(self, name: str, container: workcell.Container) -> bool:
        """Whether the object's centre is inside the container, below its rim."""
        return bool(container.contains(self.pos(name)))


# An episode still running after this multiple of its expected duration is given up (bot
# tutors, the fleet's policy episodes and evaluation rollouts all allow the same).
TIME_LIMIT_FACTOR = 3.0


class Task(ABC):
    """A task definition.

    Class attributes:
        name: registry key.
        title: short human title.
        instructions: what the tutor is asked to do.
        subtasks: ordered subtask names.
        nominal_duration_s: typical duration of a good demonstration in [s].
        arms: arms the task uses.
        objects: objects the task may place on the workcell.
        ordered: whether subtasks must complete in order.
    """

    name: ClassVar[str]
    title: ClassVar[str]
    instructions: ClassVar[str]
    subtasks: ClassVar[tuple[str, ...]]
    nominal_duration_s: ClassVar[float]
    arms: ClassVar[tuple[str, ...]]
    objects: ClassVar[tuple[str, ...]]
    ordered: ClassVar[bool] = True

    @abstractmethod
    def layout(self, rng: np.random.Generator) -> dict[str, Placement]:
        """Object placements for a reset: name -> ((x, y, z) in [m], quat (w, x, y, z))."""

    @abstractmethod
    def subtask_conditions(self, scene: Scene) -> np.ndarray:
        """(n_subtasks,) bool: which subtask conditions hold in this frame."""

    @abstractmethod
    def is_success(self, scene: Scene) -> bool:
        """Whether the task is accomplished in this frame."""

    def batch_checks(self, scenes: SceneBatch) -> tuple[np.ndarray, np.ndarray]:
        """`subtask_conditions` and `is_success` of every row of ``scenes``.

        Returns:
            (n, n_subtasks) bool conditions and (n,) bool success, row j those of frame j.
            This default asks the per-frame methods row by row; a task overrides it with
            numpy over the rows that gives exactly the same answers.
        """
        holds = np.zeros((len(scenes), len(self.subtasks)), dtype=bool)
        success = np.zeros(len(scenes), dtype=bool)
        for j in range(len(scenes)):
            scene = Scene(scenes.frames.frame(j), scenes.object_names, scenes.index)
            holds[j] = self.subtask_conditions(scene)
            success[j] = self.is_success(scene)
        return holds, success

    def objects_in_play(self, scene: Scene) -> tuple[str, ...]:
        """The task's objects that are out on the workcell, in task order."""
        return tuple(name for name in self.objects if scene.in_play(name))

    def time_limit_s(self, expected_s: float | None = None) -> float:
        """How long an episode of this task may run before it is given up, in [s]; for an
        operator whose expected duration is ``expected_s`` (default: the nominal one)."""
        return TIME_LIMIT_FACTOR * (expected_s or self.nominal_duration_s) + 5.0

    def describe(self) -> dict[str, object]:
        """Plain-data description (for the task table and the tutor UI)."""
        return {
            "name": self.name,
            "title": self.title,
            "instructions": self.instructions,
            "subtasks": list(self.subtasks),
            "nominal_duration_s": self.nominal_duration_s,
            "arms": list(self.arms),
        }


class TaskProgress:
    """Latches a task's subtask completions over one episode.

    Args:
        task: the task.
        object_names: names of the rows of RobotFrame.object_pos.
    """

    def __init__(self, task: Task, object_names: tuple[str, ...]) -> None:
        self.task = task
        self.object_names = object_names
        self._index = {name: i for i, name in enumerate(object_names)}
        self.done = np.zeros(len(task.subtasks), dtype=bool)
        self.completed: list[tuple[str, float]] = []
        self.success = False

    def update(self, frame: RobotFrame) -> list[str]:
        """Feed one frame; returns the subtasks that completed in it, in order."""
        scene = Scene(frame, self.object_names, self._index)
        newly = self.latch(self.task.subtask_conditions(scene), frame.t_s)
        self.success = self.task.is_success(scene)
        return newly

    def latch(self, holds: Sequence[bool] | np.ndarray, t_s: float) -> list[str]:
        """Latch the subtasks whose conditions ``holds`` (n_subtasks,) at time t_s [s];
        returns those that completed now, in order (an ordered task's only after the one
        before it)."""
        newly: list[str] = []
        done = self.done.tolist()  # read as Python bools, written to both
        for k, name in enumerate(self.task.subtasks):
            if done[k] or not holds[k]:
                continue
            if self.task.ordered and k > 0 and not done[k - 1]:
                break
            done[k] = self.done[k] = True
            self.completed.append((name, t_s))
            newly.append(name)
        return newly


def update_progresses(progresses: Sequence[TaskProgress], frames: FrameBatch) -> list[list[str]]:
    """`TaskProgress.update` of many episodes at once: ``progresses[j]`` is fed row j of
    ``frames``, with the same results; the geometry of each task's rows is checked in a
    few numpy calls (`Task.batch_checks`) instead of per robot.

    Returns:
        The subtasks that completed in row j's frame, in order, for each row j.
    """
    newly: list[list[str]] = [[] for _ in progresses]
    if not progresses:
        return newly
    times_s = frames.t_s.tolist()
    # Every task is checked on every row (numpy's cost hardly grows with the rows at this
    # size, and the tasks share the grasp and container tests); each row keeps its own.
    scenes: dict[tuple[str, ...], SceneBatch] = {}
    checks: dict[tuple[int, tuple[str, ...]], tuple[list[list[bool]], list[bool]]] = {}
    for j, progress in enumerate(progresses):
        key = (id(progress.task), progress.object_names)
        checked = checks.get(key)
        if checked is None:
            names = progress.object_names
            batch = scenes.get(names)
            if batch is None:
                batch = scenes[names] = SceneBatch(frames, names, progress._index)
            holds, success = progress.task.batch_checks(batch)
            checked = checks[key] = (holds.tolist(), success.tolist())
        row = checked[0][j]
        if True in row:  # nothing to latch otherwise
            newly[j] = progress.latch(row, times_s[j])
        progress.success = checked[1][j]
    return newly
