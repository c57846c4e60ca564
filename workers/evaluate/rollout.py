"""Rolling a policy out in simulation: K robots of the worker's own `World`, held-out seeds.

Episodes run in waves of K robots (default 10), one seed each. At every control tick the
robots whose executed chunk has run out get a new one from one batched `Policy.act` call;
the `ChunkExecutor` turns chunks into commands at the control rate, as on the fleet. The
same `TaskProgress` the shard uses detects subtasks and success, at the shard's rate
(10 Hz). An episode ends on success or when the task's time budget runs out (or when its
physics diverges: a failure). Pure simulation: no database, no Redis, never the live fleet.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim_fleet.shard import DEFAULT_CONTROL_HZ, PROGRESS_EVERY, RECORD_HZ
from sim_fleet.tasks import Task, TaskProgress, get_task, update_progresses
from sim_fleet.tasks.needs_help import HelpAlarm, HelpConfig, HelpDetector
from sim_fleet.world import World
from workers.train.runtime import ChunkExecutor, Policy

DEFAULT_ROBOTS = 10
# Detection rate of subtasks and success on the fleet [Hz].
DETECT_HZ = RECORD_HZ / PROGRESS_EVERY


def time_budget_s(task: Task) -> float:
    """How long an evaluation episode may take in [s]: what a bot tutor allows an operator
    of average pace before giving up (`Task.time_limit_s`)."""
    return task.time_limit_s()


@dataclass
class EpisodeOutcome:
    """How one evaluation episode went.

    Attributes:
        seed: the layout seed.
        success: whether success was detected before the budget ran out.
        time_s: time to success in [s] (None on failure).
        duration_s: how long the episode ran in [s].
        subtasks: the subtasks completed, in completion order.
        subtask_times_s: when each of them completed in [s].
        uncertainty_mean: mean of the policy's per-chunk uncertainty over the episode.
        uncertainty_max: its largest value.
        reason: "success", "time budget" or "physics diverged".
        alarms: per needs-help detector asked of `rollout` (in its order), the episode's
            alarm or None.
    """

    seed: int
    success: bool
    time_s: float | None
    duration_s: float
    subtasks: list[str] = field(default_factory=list)
    subtask_times_s: list[float] = field(default_factory=list)
    uncertainty_mean: float = 0.0
    uncertainty_max: float = 0.0
    reason: str = "time budget"
    alarms: list[HelpAlarm | None] = field(default_factory=list)

    def as_row(self) -> dict[str, Any]:
        """The JSON row of the per-seed table."""
        return {
            "seed": self.seed,
            "success": self.success,
            "time_s": None if self.time_s is None else round(self.time_s, 3),
            "duration_s": round(self.duration_s, 3),
            "subtasks": len(self.subtasks),
            "subtask_names": list(self.subtasks),
            "uncertainty_mean": round(self.uncertainty_mean, 6),
            "uncertainty_max": round(self.uncertainty_max, 6),
            "reason": self.reason,
        }


ExecutorFactory = Callable[[int], ChunkExecutor]
# Called after each finished episode with the outcome and the outcomes so far.
OnEpisode = Callable[[EpisodeOutcome, Sequence[EpisodeOutcome]], None]


def rollout(
    policy: Policy,
    task: str,
    seeds: Sequence[int],
    *,
    robots: int = DEFAULT_ROBOTS,
    control_hz: float = DEFAULT_CONTROL_HZ,
    budget_s: float | None = None,
    executor: ExecutorFactory = ChunkExecutor,
    on_episode: OnEpisode | None = None,
    on_tick: Callable[[], None] | None = None,
    help_configs: Sequence[HelpConfig] = (),
) -> list[EpisodeOutcome]:
    """Roll ``policy`` out once per seed on ``task``; outcomes in seed order.

    Args:
        policy: any `Policy`; ``reset(k)`` starts each wave of k robots, and ``act`` always
            sees the wave's robots in the same row order.
        task: a registered task name.
        seeds: layout seeds, one episode each.
        robots: robots simulated at once (K).
        control_hz: control rate in [Hz] (the fleet's by default).
        budget_s: episode time budget in [s]; `time_budget_s` of the task by default.
        executor: builds the chunk executor for a wave of n robots.
        on_episode: called after each finished episode (progress reports; may raise to stop).
        on_tick: called about once per simulated second (cancel checks; may raise).
        help_configs: one needs-help detector per config follows every episode, fed at
            the detection rate with the policy's latest uncertainty; their alarms go in
            `EpisodeOutcome.alarms` and do not end the episode.

    Raises:
        UnknownTaskError: ``task`` is not registered.
        ValueError: no seeds, or fewer than one robot.
    """
    spec = get_task(task)
    if not seeds:
        raise ValueError("give at least one seed")
    if robots < 1:
        raise ValueError(f"robots must be at least 1, got {robots}")
    budget = time_budget_s(spec) if budget_s is None else budget_s
    k_max = min(robots, len(seeds))
    world = World(k_max, control_hz=control_hz)
    detect_every = max(1, round(control_hz / DETECT_HZ))
    tick_every = max(1, round(control_hz))
    outcomes: list[EpisodeOutcome] = []
    for start in range(0, len(seeds), k_max):
        wave = list(seeds[start : start + k_max])
        outcomes += _run_wave(
            world,
            policy,
            spec,
            wave,
            budget,
            executor(len(wave)),
            detect_every,
            tick_every,
            lambda outcome, done=outcomes: on_episode and on_episode(outcome, [*done, outcome]),
            on_tick,
            help_configs,
        )
    return outcomes


def _run_wave(
    world: World,
    policy: Policy,
    task: Task,
    seeds: list[int],
    budget_s: float,
    executor: ChunkExecutor,
    detect_every: int,
    tick_every: int,
    finished: Callable[[EpisodeOutcome], Any],
    on_tick: Callable[[], None] | None,
    help_configs: Sequence[HelpConfig] = (),
) -> list[EpisodeOutcome]:
    k = len(seeds)
    rows = list(range(k))
    for i, seed in enumerate(seeds):
        world.reset(i, task, seed)
    for i in range(k, world.n_robots):
        world.reset(i)  # idle: a short last wave leaves robots without an episode
    policy.reset(k)
    names = [task.name] * k
    progress = [TaskProgress(task, world.object_names) for _ in rows]
    detectors = [
        [HelpDetector(task, world.object_names, c, world.config) for c in help_configs]
        for _ in rows
    ]
    # A policy that follows subtask progress sees it at the detection rate, as on the fleet.
    observe = getattr(policy, "observe", None)
    spreads: list[list[float]] = [[] for _ in rows]
    results: dict[int, EpisodeOutcome] = {}
    tick = 0
    while len(results) < k:
        active = [i for i in rows if i not in results]
        now = [world.time_s(i) for i in rows]
        due = [i for i in active if executor.needs_chunk(i, now[i])]
        if due:
            chunk = policy.act(world.frame_batch(rows), names)
            for i in due:
                executor.push(i, chunk, i, now[i])
                spreads[i].append(float(chunk.uncertainty[i]))
        for i in active:
            command = executor.command(i, now[i])
            if command is not None:
                world.apply_command(i, command)
        world.step()
        tick += 1
        if on_tick is not None and tick % tick_every == 0:
            on_tick()
        detect = tick % detect_every == 0
        finite = world.finite() if detect else None
        if detect and observe is not None:
            observe(world.frame_batch(rows), names)
        # The sound robots' progress checked together (`update_progresses`), row j of
        # `checked_frames` being robot `checked[j]`; each robot's detectors read its row.
        checked = [i for i in active if finite is not None and finite[i]]
        checked_frames = world.frame_batch(checked) if checked else None
        if checked_frames is not None:
            update_progresses([progress[i] for i in checked], checked_frames)
        row_of = {i: j for j, i in enumerate(checked)}
        for i in active:
            t_s = world.time_s(i)
            reason = None
            if detect:
                assert finite is not None
                if not finite[i]:
                    reason = "physics diverged"
                else:
                    assert checked_frames is not None
                    frame = checked_frames.frame(row_of[i])
                    unsure = spreads[i][-1] if spreads[i] else None
                    for detector in detectors[i]:
                        detector.update(frame, progress[i], unsure)
                    if progress[i].success:
                        reason = "success"
            if reason is None and t_s >= budget_s:
                reason = "time budget"
            if reason is not None:
                results[i] = _outcome(seeds[i], progress[i], spreads[i], t_s, reason)
                results[i].alarms = [detector.alarm for detector in detectors[i]]
                finished(results[i])
    return [results[i] for i in rows]


def _outcome(
    seed: int, progress: TaskProgress, spreads: list[float], t_s: float, reason: str
) -> EpisodeOutcome:
    success = reason == "success"
    return EpisodeOutcome(
        seed=seed,
        success=success,
        time_s=t_s if success else None,
        duration_s=t_s,
        subtasks=[name for name, _ in progress.completed],
        subtask_times_s=[t for _, t in progress.completed],
        uncertainty_mean=float(np.mean(spreads)) if spreads else 0.0,
        uncertainty_max=float(np.max(spreads)) if spreads else 0.0,
        reason=reason,
    )
