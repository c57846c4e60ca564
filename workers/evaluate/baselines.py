"""Reference "policies" behind the same runtime interface as a trained one.

`ExpertPolicy` replays the scripted expert (`sim_fleet.tasks.expert`) as action chunks: at
each call the expert advances to the robot's current frame (closed loop, as a policy sees
a new observation) and a copy of it is run ``horizon - 1`` steps ahead to fill the rest of
the chunk. `RandomPolicy` wanders the grippers about at random. Together they bound what an
evaluation can say: the expert succeeds on nearly every seed, the random one on none.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import numpy as np

from sim_fleet.frames import FrameBatch
from sim_fleet.robot import workcell
from sim_fleet.tasks.expert import ScriptedExpert
from workers.train.runtime import ActionChunk

# The recorded frame rate of the fleet, which is also a dataset chunk's step rate [Hz].
DEFAULT_STEP_HZ = 50.0
DEFAULT_HORIZON = 16


class ExpertPolicy:
    """The scripted expert as a chunking policy.

    Args:
        horizon: steps per chunk H.
        step_hz: chunk step rate in [Hz].
        object_names: names of the rows of a frame's object_pos.
    """

    def __init__(
        self,
        horizon: int = DEFAULT_HORIZON,
        step_hz: float = DEFAULT_STEP_HZ,
        object_names: tuple[str, ...] = workcell.OBJECT_NAMES,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {horizon}")
        self.horizon = horizon
        self.dt_s = 1.0 / step_hz
        self.object_names = object_names
        self._experts: list[ScriptedExpert | None] = []

    def reset(self, n_robots: int) -> None:
        """New episodes: every robot's expert starts over at its next frame."""
        self._experts = [None] * n_robots

    def reset_robot(self, robot: int) -> None:
        """A new episode on robot ``robot`` alone: its expert starts over."""
        if robot < len(self._experts):
            self._experts[robot] = None

    def act(self, frames: FrameBatch, task_names: Sequence[str]) -> ActionChunk:
        """One chunk per row of ``frames`` (row i is robot i since `reset`)."""
        n, h = len(frames.t_s), self.horizon
        if n > len(self._experts):
            raise ValueError(f"{n} robots acted, but reset was for {len(self._experts)}")
        pos, quat, gripper = np.zeros((n, h, 2, 3)), np.zeros((n, h, 2, 4)), np.zeros((n, h, 2))
        for i in range(n):
            expert = self._experts[i]
            if expert is None or expert.task.name != task_names[i]:
                expert = self._experts[i] = ScriptedExpert(task_names[i], self.object_names)
            frame = frames.frame(i)
            ahead = None
            for k in range(h):
                if k == 0:
                    command = expert.next_command(frame)
                    ahead = _clone(expert)
                else:
                    assert ahead is not None
                    later = dataclasses.replace(frame, t_s=frame.t_s + k * self.dt_s)
                    command = ahead.next_command(later)
                assert command.pos is not None and command.quat is not None
                assert command.gripper is not None
                pos[i, k], quat[i, k], gripper[i, k] = command.pos, command.quat, command.gripper
        return ActionChunk(pos, quat, gripper, np.zeros(n), self.dt_s)


def _clone(expert: ScriptedExpert) -> ScriptedExpert:
    """A copy whose progress can run ahead without moving the original's."""
    twin = copy.copy(expert)
    # The targets are updated in place; the script's steps are shared and never changed.
    twin._pos = expert._pos.copy()
    twin._quat = expert._quat.copy()
    twin._gripper = expert._gripper.copy()
    return twin


class RandomPolicy:
    """Random walks of the end-effector targets around the current grasp points, with random
    gripper commands; orientations are held.

    Args:
        horizon: steps per chunk H.
        step_hz: chunk step rate in [Hz].
        step_m: standard deviation of one step of the walk in [m].
        seed: seed of the random draws.
    """

    def __init__(
        self,
        horizon: int = DEFAULT_HORIZON,
        step_hz: float = DEFAULT_STEP_HZ,
        step_m: float = 0.02,
        seed: int = 0,
    ) -> None:
        self.horizon = horizon
        self.dt_s = 1.0 / step_hz
        self.step_m = step_m
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def reset(self, n_robots: int) -> None:
        """Nothing is kept per robot; the draws go on from the seed."""

    def act(self, frames: FrameBatch, task_names: Sequence[str]) -> ActionChunk:
        """One random chunk per row of ``frames``."""
        n, h = len(frames.t_s), self.horizon
        walk = np.cumsum(self._rng.normal(0.0, self.step_m, size=(n, h, 2, 3)), axis=1)
        pos = frames.ee_pos[:, None] + walk
        quat = np.repeat(frames.ee_quat[:, None], h, axis=1)
        gripper = self._rng.uniform(0.0, 1.0, size=(n, h, 2))
        return ActionChunk(pos, quat, gripper, np.zeros(n), self.dt_s)
