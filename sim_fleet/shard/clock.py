"""Tick pacing and timing: when each tick starts, how late it was, where its time went."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

PHASES = ("commands", "control", "physics", "recording", "publish")


def tick_phase(shard: int) -> float:
    """Where in the tick period shard number ``shard`` ticks, as a fraction in [0, 1).

    The van der Corput sequence in base 2 (0, 1/2, 1/4, 3/4, 1/8, ...): however many shards
    share a host, their ticks are spread over the period as evenly as their count allows.
    """
    phase, weight, n = 0.0, 0.5, shard
    while n:
        phase += weight * (n & 1)
        n >>= 1
        weight /= 2
    return phase


class TickClock:
    """Paces ticks to wall time and keeps their timing between two heartbeats.

    Args:
        shard: shard number (its phase within the period, `tick_phase`).
        period_s: sim time per tick in [s].
        speed: sim seconds per wall second.
    """

    def __init__(self, shard: int, period_s: float, speed: float) -> None:
        self.shard, self.period_s, self.speed = shard, period_s, speed
        self.tick_ms: list[float] = []
        # Wall seconds spent in each phase of the tick, summed (what dominates the tick).
        self.phase_s = dict.fromkeys(PHASES, 0.0)
        # Since the last heartbeat: how late ticks started and how long into a tick the
        # states went out, in [ms] (the shard's share of a tutor's latency).
        self.late_ms: list[float] = []
        self.publish_after_ms: list[float] = []
        self.command_age_ms: list[float] = []  # API publish → applied in a tick
        self._ticks_at_heartbeat = 0
        self._window_started = time.perf_counter()
        self._phase_s_at_heartbeat: dict[str, float] = {}
        self._next_t = 0.0

    def first_tick_time(self) -> float:
        """The next tick time (a ``perf_counter`` time) on this shard's grid.

        Shards tick on a grid of the system's monotonic clock, each at its own phase within
        the period (`tick_phase`), so the shards of one host take turns instead of stepping
        at the same instant and holding every core at once."""
        period = self.period_s / self.speed
        now_mono, now_perf = time.monotonic(), time.perf_counter()
        grid = (math.floor(now_mono / period) + 1 + tick_phase(self.shard)) * period
        return grid - now_mono + now_perf

    def restart(self) -> None:
        """Start pacing from the next grid point (before the first tick of a run)."""
        self._next_t = self.first_tick_time()
        self._window_started = time.perf_counter()

    def wait_for_tick(self) -> float:
        """Sleep until the next tick is due; returns its start (``perf_counter`` [s])."""
        if (wait := self._next_t - time.perf_counter()) > 0:
            time.sleep(wait)
        started = time.perf_counter()
        self.late_ms.append((started - self._next_t) * 1000.0)
        return started

    def tick_done(self, started: float) -> None:
        """Close the tick that began at ``started`` and schedule the next one."""
        self.tick_ms.append((time.perf_counter() - started) * 1000.0)
        if len(self.tick_ms) > 10_000:
            del self.tick_ms[:5_000]
        self._next_t += self.period_s / self.speed
        if self._next_t - time.perf_counter() < -1.0:
            self._next_t = self.first_tick_time()  # far behind: drop the backlog, don't spiral

    def window(self, tick: int) -> dict[str, Any]:
        """Timing since the last call (at tick number ``tick``): ``phase_<name>_ms`` (mean
        per tick), the p50/p99 of ``tick``, ``late``, ``publish_after`` and
        ``command_age`` in [ms], and ``real_time_factor``: sim seconds run per wall second
        (below ``speed`` when the ticks cannot keep to their schedule)."""
        period_ticks = tick - self._ticks_at_heartbeat
        ticks = self.tick_ms[-period_ticks:] if period_ticks else []
        self._ticks_at_heartbeat = tick
        now = time.perf_counter()
        wall_s, self._window_started = now - self._window_started, now
        status: dict[str, Any] = {}
        if period_ticks and wall_s > 0:
            status["real_time_factor"] = round(period_ticks * self.period_s / wall_s, 3)
        for name, total_s in self.phase_s.items():
            spent_s = total_s - self._phase_s_at_heartbeat.get(name, 0.0)
            if period_ticks:
                status[f"phase_{name}_ms"] = round(spent_s * 1000.0 / period_ticks, 3)
        self._phase_s_at_heartbeat = dict(self.phase_s)
        windows = {
            "tick": ticks,
            "late": self.late_ms,
            "publish_after": self.publish_after_ms,
            "command_age": self.command_age_ms,
        }
        for name, values in windows.items():
            if values:
                p50, p99 = np.percentile(values, [50, 99])
                status[f"{name}_p50_ms"] = round(float(p50), 2)
                status[f"{name}_p99_ms"] = round(float(p99), 2)
        self.late_ms, self.publish_after_ms, self.command_age_ms = [], [], []
        return status
