"""How many fleet shards a machine holds in real time: pure arithmetic, no I/O.

A robot's tick costs a roughly fixed multiple of the machine's bare physics step
(``overhead_vs_bare_physics`` of ``dfactory bench fleet``, measured against
``machine_probe_us``), so the probe alone says how many driven robots one core steps in
real time at a control rate. `plan_fleet` splits a fleet over as many shards as that needs,
never more than the machine has cores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# CPU per driven robot tick (shard and recorder) ÷ the probe's bare step: docs/benchmarks.md
# ("One batch for the physics, …") measured 6.5–7.6 on a 100-robot shard, 5.2–5.7 on 200.
DRIVEN_TICK_RATIO = 7.5
# The share of its core a shard is planned to fill: the rest absorbs late ticks and the
# recorder's bursts.
CORE_SHARE = 0.75


@dataclass(frozen=True)
class FleetPlan:
    """Robots per shard and why.

    Attributes:
        per_shard: robots of each shard (the first ones get one more).
        driven_per_core: driven robots one core steps in real time at the control rate.
        realtime_driven: driven robots the plan keeps in real time (every shard full).
        cores: the machine's cores the plan could use.
    """

    per_shard: tuple[int, ...]
    driven_per_core: int
    realtime_driven: int
    cores: int

    @property
    def robots(self) -> int:
        return sum(self.per_shard)

    def describe(self, probe_us: float, control_hz: float) -> str:
        """One line for the start-up banner."""
        shards = len(self.per_shard)
        sizes = "/".join(str(n) for n in sorted(set(self.per_shard), reverse=True))
        why = (
            f"machine_probe_us {probe_us:.1f}: a core steps ~{self.driven_per_core} driven "
            f"robots at {control_hz:g} Hz; {self.cores} core(s)"
        )
        line = f"{self.robots} robots in {shards} shard(s) of {sizes} ({why})"
        if self.realtime_driven < self.robots:
            line += (
                f"; up to ~{self.realtime_driven} driven at once keep real time, robots "
                "waiting for a tutor rest and cost little"
            )
        return line


def split_robots(robots: int, shards: int) -> list[int]:
    """Robots per shard: ``robots`` split as evenly as possible over ``shards`` (at most one
    shard per robot), the first ones one more."""
    shards = max(1, min(shards, robots))
    return [robots // shards + (1 if k < robots % shards else 0) for k in range(shards)]


def plan_fleet(robots: int, probe_us: float, cores: int, control_hz: float = 100.0) -> FleetPlan:
    """Shards for ``robots`` on a machine of ``cores`` whose probe reads ``probe_us`` [µs].

    One shard per core at most; as few shards as keep every robot driven in real time,
    else one per core.

    Raises:
        ValueError: a negative fleet, no core, or a probe or control rate that is not > 0.
    """
    if robots < 0 or cores < 1 or probe_us <= 0 or control_hz <= 0:
        raise ValueError(
            f"expected robots >= 0, cores >= 1, probe_us > 0 and control_hz > 0; got "
            f"{robots}, {cores}, {probe_us}, {control_hz}"
        )
    core_per_robot = DRIVEN_TICK_RATIO * probe_us * 1e-6 * control_hz
    per_core = max(1, math.floor(CORE_SHARE / core_per_robot))
    shards = max(1, min(cores, math.ceil(robots / per_core))) if robots else 0
    per_shard = tuple(split_robots(robots, shards)) if shards else ()
    return FleetPlan(per_shard, per_core, min(robots, shards * per_core), cores)
