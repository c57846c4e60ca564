"""Fault drills of ``dfactory loadtest --chaos``: when each process is killed, and what a
drill's report says.

Pure: no I/O. `schedule_drills` draws, from a seed, one time per drill inside the measured
window, each drill alone in a slot of its own so that one recovery is over (or given up)
before the next fault; `DrillResult` is what `bots.loadtest.drills` measured of one
drill, and `summarize_drills` the flat fields the load test's result adds.

The drills, each SIGKILL then a restart as ``dfactory up`` restarts a child:

- ``shard``: a fleet shard; recovered once a new shard process heartbeats;
- ``recorder``: the shard's recorder process; the shard stops (its episodes in flight stay
  as ``.partial`` files), is restarted and recovers them; recovered as ``shard``;
- ``worker``: the Celery worker; recovered once a new worker process heartbeats;
- ``api``: the API; recovered once ``/api/health`` answers again;
- ``redis``: Redis (append-only file on); recovered once Redis answers and ``/api/health``
  shows it ok.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["DRILLS", "Drill", "DrillResult", "schedule_drills", "summarize_drills"]

DRILLS = ("shard", "recorder", "worker", "api", "redis")
# No fault in the first and last parts of the window: bots must be working when one
# strikes, and the platform needs time to recover before the window ends.
LEAD_FRACTION = 0.1
TAIL_FRACTION = 0.15


@dataclass(frozen=True, slots=True)
class Drill:
    """One fault: `process` killed at `at_s` [s] since the window started."""

    process: str
    at_s: float


@dataclass(frozen=True, slots=True)
class DrillResult:
    """What one drill measured.

    Attributes:
        process: the drill (`DRILLS`).
        at_s: when the kill was sent, in [s] since the window started.
        pid: the process killed.
        recovery_s: kill → the component healthy again [s]; None when it did not recover
            within the drill's time.
        restarts: restarts it took (a restart that dies at once is tried again).
    """

    process: str
    at_s: float
    pid: int
    recovery_s: float | None
    restarts: int


def schedule_drills(
    window_s: float, seed: int, drills: Sequence[str] = DRILLS, *, min_gap_s: float = 4.0
) -> list[Drill]:
    """One time per drill, in a random order and at a random place in a slot of its own.

    The window between ``LEAD_FRACTION`` and ``1 - TAIL_FRACTION`` of `window_s` [s] is cut
    into one slot per drill; each drill is placed in the first half of its slot (the other
    half leaves it time to recover), so two drills are at least half a slot apart.

    Raises:
        ValueError: an unknown drill, a drill twice, or a window too short for the drills
            to be `min_gap_s` [s] apart.
    """
    unknown = [d for d in drills if d not in DRILLS]
    if unknown:
        raise ValueError(f"unknown drills {unknown}; choose from {', '.join(DRILLS)}")
    if len(set(drills)) != len(drills):
        raise ValueError(f"each drill at most once, got {list(drills)}")
    if not drills:
        return []
    start = window_s * LEAD_FRACTION
    slot_s = window_s * (1.0 - LEAD_FRACTION - TAIL_FRACTION) / len(drills)
    if slot_s / 2.0 < min_gap_s:
        raise ValueError(
            f"a {window_s:.0f} s window is too short for {len(drills)} drills "
            f"{min_gap_s:.0f} s apart; give at least "
            f"{2.0 * min_gap_s * len(drills) / (1.0 - LEAD_FRACTION - TAIL_FRACTION):.0f} s"
        )
    rng = random.Random(seed)
    order = list(drills)
    rng.shuffle(order)
    return [
        Drill(process, round(start + k * slot_s + rng.uniform(0.0, slot_s / 2.0), 2))
        for k, process in enumerate(order)
    ]


def summarize_drills(results: Sequence[DrillResult]) -> dict[str, Any]:
    """``drills`` (one object per drill, in order), ``drills_recovered`` (all of them
    recovered) and ``drill_recovery_max_s``."""
    times = [r.recovery_s for r in results if r.recovery_s is not None]
    return {
        "drills": [asdict(r) for r in results],
        "drills_recovered": all(r.recovery_s is not None for r in results),
        "drill_recovery_max_s": max(times) if times else None,
    }
