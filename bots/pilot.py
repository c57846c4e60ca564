"""The brain of a bot tutor for one episode: frames in, commands and button presses out.

`Pilot` wraps the scripted planner (`ScriptedExpert`) and bends it into one operator's style:
the planner runs on its own clock, which advances at the style's pace (fast in transit, slow
near objects) and stands still during pauses, so its motions are time-warped rather than
changed. On top of that the pilot fumbles some grasps, presses the subtask buttons when it
sees a subtask done (after its reaction delay, sometimes too early), and decides when and how
the episode ends. It reads only `RobotFrame`s, so the same code drives a `World` in a test and
a robot behind the WebSocket.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from bots.style import (
    EpisodePlan,
    OperatorStyle,
    fumble_pose,
    is_paused,
    pace,
    plan_episode,
    sample_pauses,
)
from sim_fleet.frames import RobotFrame
from sim_fleet.robot import workcell
from sim_fleet.robot.commands import RobotCommand
from sim_fleet.tasks import Scene, TaskProgress, get_task
from sim_fleet.tasks.expert import ScriptedExpert

# After the planner's last step the operator looks for this long before calling the result.
SETTLE_S = 0.3
MAX_FUMBLES_PER_EPISODE = 2
# Subtask detection and the pace are refreshed at 10 Hz of episode time, like the shard's
# own detection: a person's perception is no faster, and the planner itself runs every tick.
PERCEPTION_PERIOD_S = 0.1
_CLOSED, _OPEN = 0.01, 0.05


@dataclass(frozen=True, slots=True)
class PilotAction:
    """What the bot does this tick.

    Attributes:
        command: the robot command to send.
        subtask: the name of a subtask button to press, if any.
        outcome: "success" or "failure" when the episode is to be finished now.
    """

    command: RobotCommand
    subtask: str | None = None
    outcome: str | None = None


def distance_to_work_m(frame: RobotFrame, object_names: tuple[str, ...]) -> float:
    """Distance in [m] from the nearer grasp point to where careful work happens: a free
    object on the workcell or, while something is held, above a container's floor."""
    scene = Scene(frame, object_names)
    points: list[np.ndarray] = []
    carrying = False
    for name in object_names:
        if not scene.in_play(name):
            continue
        if scene.held(name):
            carrying = True
        else:
            points.append(scene.pos(name))
    distances = [float(np.min(np.linalg.norm(frame.ee_pos - p, axis=1))) for p in points]
    if carrying:
        for container in workcell.CONTAINERS:
            centre = np.asarray(container.center_xy)
            distances.append(float(np.min(np.linalg.norm(frame.ee_pos[:, :2] - centre, axis=1))))
    return min(distances, default=float("inf"))


class Pilot:
    """Drives one episode of `task` in `style`.

    Args:
        task: registered task name.
        style: the operator style.
        rng: this episode's random generator (pauses, fumbles, mistakes).
        object_names: names of the rows of RobotFrame.object_pos.

    Raises:
        UnknownTaskError: when the task is not registered.
    """

    def __init__(
        self,
        task: str,
        style: OperatorStyle,
        rng: np.random.Generator,
        object_names: tuple[str, ...] = workcell.OBJECT_NAMES,
    ) -> None:
        self.task = get_task(task)
        self.style = style
        self.object_names = object_names
        self.rng = rng
        expected_s = self.task.nominal_duration_s / style.speed + style.reaction_s
        self.time_limit_s = self.task.time_limit_s(expected_s)
        self.plan: EpisodePlan = plan_episode(style, rng, self.task.nominal_duration_s)
        self.pauses = sample_pauses(style, rng, self.time_limit_s)
        self.expert = ScriptedExpert(self.task, object_names, speed=1.0)
        self.progress = TaskProgress(self.task, object_names)
        self.planner_clock_s = 0.0
        self.fumbles = 0
        self.outcome: str | None = None
        self._last_t_s: float | None = None
        self._command: RobotCommand | None = None
        self._approach = np.zeros((2, 3))
        self._fumble: tuple[int, float, float, np.ndarray] | None = None  # arm, t0, open, dir
        self._pressed: set[str] = set()
        self._presses: list[tuple[float, str]] = []
        self._done_at_s: float | None = None
        self._perceived_at_s = -float("inf")
        self._rate = 0.0

    @property
    def finished(self) -> bool:
        """Whether the pilot has called the episode's outcome."""
        return self.outcome is not None

    def step(self, frame: RobotFrame) -> PilotAction:
        """The action for this tick, given the latest frame of the episode."""
        t = frame.t_s
        dt = 0.0 if self._last_t_s is None else max(0.0, t - self._last_t_s)
        self._last_t_s = t
        if self._command is not None and self.finished:
            return PilotAction(self._command)
        if t - self._perceived_at_s >= PERCEPTION_PERIOD_S:
            self._perceive(frame)
        command = self._drive(frame, dt)
        self._command = command
        return PilotAction(command, self._press(t), self._decide(t))

    def _perceive(self, frame: RobotFrame) -> None:
        """Look at the scene: which subtasks are done now, and how careful to be."""
        self._perceived_at_s = frame.t_s
        for name in self.progress.update(frame):
            if name not in self._pressed:
                self._presses.append((frame.t_s + self.style.press_delay_s, name))
        self._rate = pace(self.style, distance_to_work_m(frame, self.object_names))

    # ------------------------------------------------------------------ motion

    def _drive(self, frame: RobotFrame, dt: float) -> RobotCommand:
        if self._fumble is not None:
            fumbling = self._fumble_command(frame.t_s)
            if fumbling is not None:
                return fumbling
        if not is_paused(self.pauses, frame.t_s):
            self.planner_clock_s += self._rate * dt
        previous = self._command
        command = self.expert.next_command(dataclasses.replace(frame, t_s=self.planner_clock_s))
        if previous is None or previous.pos is None or command.pos is None:
            return command
        moved = command.pos - previous.pos
        for arm in range(2):
            step_m = float(np.linalg.norm(moved[arm]))
            if step_m > 1e-5:
                self._approach[arm] = moved[arm] / step_m
        if self._fumble is None and previous.gripper is not None and command.gripper is not None:
            for arm in range(2):
                closing = previous.gripper[arm] > _OPEN and command.gripper[arm] < _CLOSED
                if closing and self._should_fumble():
                    # The expert's close command waits until the fumble is over.
                    self._fumble = (arm, frame.t_s, float(previous.gripper[arm]), command.pos)
                    self._command = command
                    fumbling = self._fumble_command(frame.t_s)
                    assert fumbling is not None
                    return fumbling
        return command

    def _should_fumble(self) -> bool:
        if self.fumbles >= MAX_FUMBLES_PER_EPISODE:
            return False
        return bool(self.rng.random() < self.style.regrasp_probability)

    def _fumble_command(self, t_s: float) -> RobotCommand | None:
        """The fumbled grasp's command: back off along the approach with the jaw open, close
        on nothing, reopen, come back; None once it is over."""
        assert self._fumble is not None and self._command is not None
        arm, started_s, opening, grasp_pos = self._fumble
        pose = fumble_pose(t_s - started_s, self.style.speed)
        if pose is None:
            self._fumble = None
            self.fumbles += 1
            return None
        back_off_m, closed = pose
        base = self._command
        pos = np.array(grasp_pos, dtype=float)
        pos[arm] -= self._approach[arm] * back_off_m
        gripper = np.array(base.gripper if base.gripper is not None else np.ones(2), dtype=float)
        gripper[arm] = 0.0 if closed else opening
        return RobotCommand(pos=pos, quat=base.quat, gripper=gripper, active=base.active)

    # ------------------------------------------------------------------ buttons and outcome

    def _press(self, t: float) -> str | None:
        early_at = self.plan.early_press_at_s
        if early_at is not None and t >= early_at:
            self.plan = dataclasses.replace(self.plan, early_press_at_s=None)
            pending = {name for _, name in self._presses}
            for k, name in enumerate(self.task.subtasks):
                if not self.progress.done[k] and name not in self._pressed | pending:
                    self._pressed.add(name)
                    return name
        if self._presses and self._presses[0][0] <= t:
            _, name = self._presses.pop(0)
            self._pressed.add(name)
            return name
        return None

    def _decide(self, t: float) -> str | None:
        give_up_at = self.plan.give_up_at_s
        if (give_up_at is not None and t >= give_up_at) or t >= self.time_limit_s:
            self.outcome = "failure"
        elif self.expert.done and self._fumble is None:
            if self._done_at_s is None:
                self._done_at_s = t
            if t - self._done_at_s >= SETTLE_S and not self._presses:
                self.outcome = "success" if self.progress.success else "failure"
        return self.outcome
