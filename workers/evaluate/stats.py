"""Summary statistics of an evaluation: success rate with its Wilson interval, subtask
completion rates and the median time to success. Pure functions, no I/O."""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from sim_fleet.tasks import Task

if TYPE_CHECKING:
    from workers.evaluate.rollout import EpisodeOutcome

# The standard normal quantile of 0.975: a two-sided 95% interval.
Z_95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n
    successes: 0 of 10 gives (0, 0.278), 5 of 10 gives (0.237, 0.763).

    Raises:
        ValueError: when trials < 1 or successes is outside [0, trials].
    """
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, {trials}], got {successes}")
    p = successes / trials
    z2 = z * z
    denominator = 1.0 + z2 / trials
    centre = (p + z2 / (2 * trials)) / denominator
    half = z / denominator * math.sqrt(p * (1.0 - p) / trials + z2 / (4 * trials * trials))
    # Clamp the rounding error at the ends (0 successes: centre == half exactly).
    return max(0.0, centre - half), min(1.0, centre + half)


def subtask_rates(completed: Sequence[Sequence[str]], subtasks: Sequence[str]) -> dict[str, float]:
    """Share of episodes that completed each subtask, in task order.

    Args:
        completed: per episode, the names of the subtasks it completed.
        subtasks: the task's subtask names.
    """
    n = len(completed)
    return {name: (sum(name in done for done in completed) / n if n else 0.0) for name in subtasks}


def median_time_s(times_s: Sequence[float | None]) -> float | None:
    """Median of the times to success in [s] over the successful episodes (None entries are
    failures); None when no episode succeeded."""
    reached = [t for t in times_s if t is not None]
    return statistics.median(reached) if reached else None


def summarize(task: Task, outcomes: Sequence[EpisodeOutcome]) -> dict[str, Any]:
    """The evaluation's result: what ``backend.policies.repository.record_evaluation``
    stores, plus the seed range.

    Raises:
        ValueError: when there are no outcomes.
    """
    if not outcomes:
        raise ValueError("an evaluation needs at least one episode")
    n = len(outcomes)
    successes = sum(o.success for o in outcomes)
    low, high = wilson_interval(successes, n)
    median = median_time_s([o.time_s for o in outcomes])
    uncertainty = [o.uncertainty_mean for o in outcomes]
    return {
        "task": task.name,
        "episodes": n,
        "successes": successes,
        "success_rate": successes / n,
        "ci_low": round(low, 6),
        "ci_high": round(high, 6),
        "median_success_s": None if median is None else round(median, 3),
        "subtask_rates": subtask_rates([o.subtasks for o in outcomes], task.subtasks),
        "uncertainty_mean": round(sum(uncertainty) / n, 6),
        "seeds": [min(o.seed for o in outcomes), max(o.seed for o in outcomes)],
        "per_seed": [o.as_row() for o in sorted(outcomes, key=lambda o: o.seed)],
    }
