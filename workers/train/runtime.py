"""Running a trained policy on robots: `LoadedPolicy` (act on a batch) and `ChunkExecutor`.

A policy acts on a `FrameBatch` of n robots and returns an `ActionChunk`: H end-effector
targets and gripper commands per robot, ``dt_s`` (the dataset's frame period) apart, step 0
being for now. The `ChunkExecutor` turns chunks into one `RobotCommand` per control tick:
targets are interpolated from the chunk's step period to the control period, each robot
executes the first ``n_action_steps`` of its newest chunk and then `needs_chunk` says it is
time to re-plan (receding horizon). With temporal ensembling (ACT, chunk head) the command
at time t blends every held chunk that covers t, with weights exp(-k·i), i = 0 the oldest.

Because `needs_chunk` is asked per robot and `push` takes any row of a chunk, a runner can
call `act` for the robots that are due (or for all, in one batch) while the others keep
executing: the same loop works synchronously (evaluation) and asynchronously (a fleet
runner that plans the next chunk while the current one runs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from sim_fleet.frames import FrameBatch
from sim_fleet.robot import workcell
from sim_fleet.robot.commands import RobotCommand
from sim_fleet.tasks import TaskProgress, get_task, update_progresses
from workers.train.checkpoint import read_policy
from workers.train.configuration import PolicyConfig
from workers.train.features import (
    FeatureLayout,
    action_anchor,
    decode_actions,
    object_rows,
    observation_from_frames,
)
from workers.train.modeling import build_model
from workers.train.trainer import resolve_device


@dataclass
class ActionChunk:
    """H future targets for each of n robots, ``dt_s`` [s] apart; step 0 is for now.

    Attributes:
        pos: (n, H, 2, 3) end-effector target positions in [m].
        quat: (n, H, 2, 4) end-effector target orientations (w, x, y, z), unit.
        gripper: (n, H, 2) gripper opening commands in [0, 1].
        uncertainty: (n,) spread of the policy's samples (0 for a deterministic policy).
        dt_s: time between two steps of the chunk in [s].
    """

    pos: np.ndarray
    quat: np.ndarray
    gripper: np.ndarray
    uncertainty: np.ndarray
    dt_s: float

    @property
    def horizon(self) -> int:
        return int(self.pos.shape[1])


class Policy(Protocol):
    """What a runner needs of a policy (trained, scripted or random)."""

    def reset(self, n_robots: int) -> None:
        """Start new episodes on ``n_robots`` robots (row i of every later batch is robot i)."""

    def act(self, frames: FrameBatch, task_names: Sequence[str]) -> ActionChunk:
        """The next chunk for each robot of ``frames``."""


class LoadedPolicy:
    """A policy folder loaded for inference (see `checkpoint.write_policy`).

    Attributes:
        config: config.json; policy_config: the network's `PolicyConfig`; layout: its
        `FeatureLayout`; device; n_action_steps; horizon; dt_s: the chunk step [s].
    """

    def __init__(
        self,
        model: nn.Module,
        config: dict[str, Any],
        device: torch.device,
        world_object_names: Sequence[str] = workcell.OBJECT_NAMES,
        seed: int = 0,
    ) -> None:
        self.model = model.eval()
        self.config = config
        self.policy_config = PolicyConfig.from_dict(config["policy"])
        self.layout = FeatureLayout.from_dict(config["features"])
        self.device = device
        self.n_action_steps = self.policy_config.n_action_steps
        self.horizon = self.policy_config.horizon
        self.dt_s = self.layout.frame_period_s
        self.object_names = tuple(world_object_names)
        self._rows = object_rows(self.layout, self.object_names)
        self._seed = seed
        self._generator = torch.Generator(device=device)
        self._progress: list[TaskProgress | None] = []
        self.reset(0)

    @classmethod
    def load(
        cls,
        path: Path | str,
        device: str = "auto",
        *,
        world_object_names: Sequence[str] = workcell.OBJECT_NAMES,
        seed: int = 0,
    ) -> LoadedPolicy:
        """Load the policy folder ``path`` onto ``device`` ("auto": CUDA when available).

        world_object_names: the rows of the frames' object arrays (the World's order).
        Raises CheckpointError for a folder that is not a policy, ConfigError for "cuda"
        without a GPU, FeatureError when the world lacks one of the policy's objects.
        """
        where = resolve_device(device)
        weights, config = read_policy(Path(path), where)
        policy_config = PolicyConfig.from_dict(config["policy"])
        layout = FeatureLayout.from_dict(config["features"])
        model = build_model(policy_config, layout.obs_dim, layout.action_dim).to(where)
        model.load_state_dict(weights)
        return cls(model, config, where, world_object_names, seed)

    def reset(self, n_robots: int) -> None:
        """Start new episodes on ``n_robots`` robots; sampling noise restarts from the seed."""
        self._generator.manual_seed(self._seed)
        self._progress = [None] * n_robots

    def reset_robot(self, robot: int) -> None:
        """Start a new episode on robot ``robot`` alone (a fleet runner's robots do not
        start their episodes together)."""
        if robot < len(self._progress):
            self._progress[robot] = None

    def make_executor(self, n_robots: int) -> ChunkExecutor:
        """A `ChunkExecutor` set up as this policy was trained to run."""
        coeff = self.policy_config.temporal_ensemble_coeff
        return ChunkExecutor(
            n_robots,
            n_action_steps=self.n_action_steps,
            ensemble_coeff=coeff if self.policy_config.head == "chunk" else None,
            gripper_threshold=self.policy_config.gripper_threshold,
            gripper_hysteresis=self.policy_config.gripper_hysteresis,
        )

    def observe(self, frames: FrameBatch, task_names: Sequence[str]) -> np.ndarray:
        """Follow each robot's subtask progress; (n,) completed-subtask counts.

        `act` calls it; a runner may also call it every tick so short-lived subtask
        conditions are not missed between chunks.
        """
        n = frames.t_s.shape[0]
        if len(self._progress) < n:
            self._progress += [None] * (n - len(self._progress))
        trackers: list[TaskProgress] = []
        for i in range(n):
            tracker = self._progress[i]
            if tracker is None or tracker.task.name != task_names[i]:
                tracker = TaskProgress(get_task(task_names[i]), self.object_names)
                self._progress[i] = tracker
            trackers.append(tracker)
        update_progresses(trackers, frames)  # every row's checks at once, per task
        return np.array([int(tracker.done.sum()) for tracker in trackers], dtype=np.int64)

    @torch.no_grad()
    def act(self, frames: FrameBatch, task_names: Sequence[str]) -> ActionChunk:
        """The next chunk for each of the n robots of ``frames`` (row i is robot i).

        Raises FeatureError for a task the policy was not trained on.
        """
        n = frames.t_s.shape[0]
        if len(task_names) != n:
            raise ValueError(f"{n} frames but {len(task_names)} task names")
        subtask = self.observe(frames, task_names) if self.layout.subtask_count else None
        obs = observation_from_frames(
            self.layout, frames, self.layout.task_index(task_names), self._rows, subtask
        )
        chunk, spread = self.model.predict(  # type: ignore[operator]
            torch.from_numpy(obs).to(self.device), self._generator
        )
        steps = chunk.float().cpu().numpy() + action_anchor(self.layout, frames.ee_pos)[:, None]
        pos, quat, gripper = decode_actions(self.layout, steps)
        return ActionChunk(pos, quat, gripper, spread.float().cpu().numpy(), self.dt_s)


# ---------------------------------------------------------------------------- execution


@dataclass
class _Held:
    chunk: ActionChunk
    row: int
    started_s: float


def _sample(held: _Held, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose (2, 3), (2, 4) and gripper (2,) of a chunk at time t_s, linearly interpolated."""
    c, r = held.chunk, held.row
    horizon = c.horizon
    x = min(max((t_s - held.started_s) / c.dt_s, 0.0), horizon - 1.0)
    k = min(int(x), max(horizon - 2, 0))
    j = min(k + 1, horizon - 1)
    w = x - k if horizon > 1 else 0.0
    pos = (1 - w) * c.pos[r, k] + w * c.pos[r, j]
    q0, q1 = c.quat[r, k], c.quat[r, j]
    # Normalized lerp on one hemisphere: targets a frame apart differ by little.
    sign = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    quat = (1 - w) * q0 + w * sign * q1
    gripper = (1 - w) * c.gripper[r, k] + w * c.gripper[r, j]
    return pos, quat / np.linalg.norm(quat, axis=-1, keepdims=True), gripper


class ChunkExecutor:
    """Per-tick commands from chunks: receding horizon, interpolation, temporal ensembling.

    Args:
        n_robots: number of robots.
        n_action_steps: chunk steps executed before `needs_chunk` asks for the next one.
        ensemble_coeff: ACT's k; None executes the newest chunk alone.
        gripper_threshold: makes the gripper command binary: fully open (1) at or above
            this blended value, closed (0) below; None sends the blended value as it is.
        gripper_hysteresis: half-width of a band around the threshold inside which a
            robot's gripper keeps its previous binary state (no chatter at the switch).

    Times are the robots' simulation times [s]; a chunk pushed at t covers
    [t, t + (H - 1)·dt_s] and is held until it no longer covers the present.
    """

    def __init__(
        self,
        n_robots: int,
        n_action_steps: int = 8,
        ensemble_coeff: float | None = None,
        gripper_threshold: float | None = None,
        gripper_hysteresis: float = 0.0,
    ) -> None:
        if n_robots < 1:
            raise ValueError(f"n_robots must be at least 1, got {n_robots}")
        if n_action_steps < 1:
            raise ValueError(f"n_action_steps must be at least 1, got {n_action_steps}")
        if ensemble_coeff is not None and not (
            math.isfinite(ensemble_coeff) and ensemble_coeff >= 0
        ):
            raise ValueError(f"ensemble_coeff must be a number >= 0, got {ensemble_coeff}")
        if gripper_threshold is not None and not (0.0 < gripper_threshold < 1.0):
            raise ValueError(f"gripper_threshold must be in (0, 1), got {gripper_threshold}")
        if not (math.isfinite(gripper_hysteresis) and gripper_hysteresis >= 0):
            raise ValueError(f"gripper_hysteresis must be >= 0, got {gripper_hysteresis}")
        self.n_robots = n_robots
        self.n_action_steps = n_action_steps
        self.ensemble_coeff = ensemble_coeff
        self.gripper_threshold = gripper_threshold
        self.gripper_hysteresis = gripper_hysteresis
        self._held: list[list[_Held]] = [[] for _ in range(n_robots)]
        # Per robot and arm, the last binary gripper command (True: open).
        self._open = np.ones((n_robots, 2), dtype=bool)

    def reset(self, robot: int | None = None) -> None:
        """Forget the chunks of ``robot`` (every robot when None)."""
        for i in range(self.n_robots) if robot is None else [robot]:
            self._held[i] = []
            self._open[i] = True

    def needs_chunk(self, robot: int, t_s: float) -> bool:
        """Whether ``robot`` has executed n_action_steps of its newest chunk at ``t_s``."""
        if not self._held[robot]:
            return True
        newest = self._held[robot][-1]
        steps = min(self.n_action_steps, newest.chunk.horizon)
        return t_s - newest.started_s >= steps * newest.chunk.dt_s - 1e-9

    def push(self, robot: int, chunk: ActionChunk, row: int, t_s: float) -> None:
        """Give ``robot`` row ``row`` of ``chunk``, planned for time ``t_s`` [s]."""
        held = self._held[robot]
        held.append(_Held(chunk, row, t_s))
        if self.ensemble_coeff is None:
            del held[:-1]

    def command(self, robot: int, t_s: float) -> RobotCommand | None:
        """The command for ``robot`` at ``t_s`` [s]; None before its first chunk."""
        held = self._held[robot]
        # Chunks that no longer cover the present are done with (the newest always stays).
        while (
            len(held) > 1
            and t_s > held[0].started_s + (held[0].chunk.horizon - 1) * (held[0].chunk.dt_s) + 1e-9
        ):
            del held[0]
        if not held:
            return None
        if len(held) == 1:
            pos, quat, gripper = _sample(held[0], t_s)
        else:
            pos, quat, gripper = self._ensemble(held, t_s)
        if self.gripper_threshold is not None:
            gripper = self._binary_gripper(robot, gripper)
        return RobotCommand(pos=pos, quat=quat, gripper=np.clip(gripper, 0.0, 1.0))

    def _binary_gripper(self, robot: int, gripper: np.ndarray) -> np.ndarray:
        """Open (1) or closed (0) per arm, switching only outside the hysteresis band."""
        threshold = self.gripper_threshold or 0.5
        band = self.gripper_hysteresis
        was_open = self._open[robot]
        now_open = np.where(was_open, gripper >= threshold - band, gripper >= threshold + band)
        self._open[robot] = now_open
        return np.where(now_open, 1.0, 0.0)

    def _ensemble(self, held: list[_Held], t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self.ensemble_coeff or 0.0
        weights = np.exp(-k * np.arange(len(held)))
        weights /= weights.sum()
        samples = [_sample(h, t_s) for h in held]
        pos = sum(w * s[0] for w, s in zip(weights, samples, strict=True))
        reference = samples[-1][1]
        quat = np.zeros_like(reference)
        for w, (_, q, _) in zip(weights, samples, strict=True):
            sign = np.where(np.sum(q * reference, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
            quat = quat + w * sign * q
        gripper = sum(w * s[2] for w, s in zip(weights, samples, strict=True))
        return (
            np.asarray(pos),
            quat / np.linalg.norm(quat, axis=-1, keepdims=True),
            np.asarray(gripper),
        )
