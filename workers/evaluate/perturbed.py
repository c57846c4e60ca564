"""The scripted expert with a fault injected: labelled failures for the needs-help detectors.

`PerturbedExpert` runs `ExpertPolicy` and, from a point in each episode on, changes its
chunks the way a failing policy would behave:

- ``drop``: once an object is held and lifted, the gripper opens and stays open;
- ``freeze``: the arms hold the targets they had (a policy stuck on one action);
- ``wander``: the grasp points random-walk (`RandomPolicy`) instead of working;
- ``overreach``: the task arms reach 0.3 m past the front of their workspace.

Faults other than ``drop`` start at a time drawn per episode, between a quarter and three
quarters of the task's nominal duration. The uncertainty reported is the expert's, zero.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim_fleet.frames import ARMS, FrameBatch
from sim_fleet.robot import workcell
from sim_fleet.robot.controller import ControllerConfig
from sim_fleet.tasks import Scene, get_task
from workers.evaluate.baselines import DEFAULT_HORIZON, DEFAULT_STEP_HZ, ExpertPolicy, RandomPolicy
from workers.train.runtime import ActionChunk

FAULTS = ("drop", "freeze", "wander", "overreach")
# How far past the workspace's front edge an overreaching arm aims [m].
OVERREACH_M = 0.3


class PerturbedExpert:
    """The expert with fault ``fault`` injected in every episode.

    Args:
        fault: one of `FAULTS`.
        seed: seeds the fault times and the wandering.
        horizon: steps per chunk H.
        step_hz: chunk step rate in [Hz].
        object_names: names of the rows of a frame's object_pos.

    Raises:
        ValueError: an unknown fault, listing the valid ones.
    """

    def __init__(
        self,
        fault: str,
        seed: int = 0,
        horizon: int = DEFAULT_HORIZON,
        step_hz: float = DEFAULT_STEP_HZ,
        object_names: tuple[str, ...] = workcell.OBJECT_NAMES,
    ) -> None:
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; valid faults are {list(FAULTS)}")
        self.fault = fault
        self.object_names = object_names
        self._expert = ExpertPolicy(horizon, step_hz, object_names)
        self._random = RandomPolicy(horizon, step_hz, seed=seed)
        self._rng = np.random.default_rng(seed)
        self._front_x = float(np.max(ControllerConfig().workspace_upper, axis=0)[0])
        self._fault_fraction = np.zeros(0)
        self._frozen: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = []
        self._faulted: list[bool] = []

    def reset(self, n_robots: int) -> None:
        """New episodes: each robot gets a new fault time."""
        self._expert.reset(n_robots)
        self._random.reset(n_robots)
        self._fault_fraction = self._rng.uniform(0.25, 0.75, size=n_robots)
        self._frozen = [None] * n_robots
        self._faulted = [False] * n_robots

    def faulted(self, robot: int) -> bool:
        """Whether the fault has started on ``robot`` in its current episode."""
        return self._faulted[robot]

    def act(self, frames: FrameBatch, task_names: Sequence[str]) -> ActionChunk:
        """The expert's chunk for each row of ``frames``, with the fault where it started."""
        chunk = self._expert.act(frames, task_names)
        wander = self._random.act(frames, task_names) if self.fault == "wander" else None
        for i, name in enumerate(task_names):
            task = get_task(name)
            if not self._faulted[i]:
                self._faulted[i] = self._starts(frames, i, name)
            if not self._faulted[i]:
                continue
            if self.fault == "drop":
                chunk.gripper[i] = 1.0
            elif self.fault == "freeze":
                frozen = self._frozen[i]
                if frozen is None:
                    frozen = self._frozen[i] = (
                        frames.target_pos[i].copy(),
                        frames.target_quat[i].copy(),
                        chunk.gripper[i, 0].copy(),
                    )
                chunk.pos[i], chunk.quat[i], chunk.gripper[i] = frozen
            elif self.fault == "wander":
                assert wander is not None
                chunk.pos[i], chunk.quat[i] = wander.pos[i], wander.quat[i]
                chunk.gripper[i] = wander.gripper[i]
            else:
                for arm in task.arms:
                    chunk.pos[i, :, ARMS.index(arm), 0] = self._front_x + OVERREACH_M
        return chunk

    def _starts(self, frames: FrameBatch, row: int, task_name: str) -> bool:
        task = get_task(task_name)
        if self.fault != "drop":
            start_s = self._fault_fraction[row] * task.nominal_duration_s
            return bool(frames.t_s[row] >= start_s)
        scene = Scene(frames.frame(row), self.object_names)
        return any(
            scene.held(name) and scene.lifted(name, 0.05) for name in task.objects_in_play(scene)
        )
