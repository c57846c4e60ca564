"""The fleet plan: shards a machine holds in real time, worked out by hand for the three
machines the benchmarks met (probe 8, 22 and 39 µs) and a bigger box."""

from __future__ import annotations

import pytest

from backend.config import Settings
from backend.stack import fleet_layout
from sim_fleet.capacity import plan_fleet

# (robots, probe µs, cores, control Hz) -> (robots per shard, driven per core, real-time driven)
# with 7.5 × probe of CPU per driven robot tick and 75 % of each core planned.
CASES = [
    ((100, 8.0, 2, 100.0), ((100,), 125, 100)),
    ((100, 22.0, 2, 100.0), ((50, 50), 45, 90)),
    ((100, 39.0, 2, 100.0), ((50, 50), 25, 50)),
    ((100, 22.0, 16, 100.0), ((34, 33, 33), 45, 100)),
    ((100, 39.0, 16, 50.0), ((50, 50), 51, 100)),
    ((200, 8.0, 16, 100.0), ((100, 100), 125, 200)),
    ((3, 1000.0, 8, 100.0), ((1, 1, 1), 1, 3)),
    ((0, 8.0, 2, 100.0), ((), 125, 0)),
]


@pytest.mark.parametrize(("given", "expected"), CASES)
def test_the_plan_uses_as_few_shards_as_real_time_needs_and_no_more_than_the_cores(
    given: tuple[int, float, int, float], expected: tuple[tuple[int, ...], int, int]
) -> None:
    plan = plan_fleet(*given)
    assert (plan.per_shard, plan.driven_per_core, plan.realtime_driven) == expected


def test_the_banner_line_says_what_was_chosen_and_why() -> None:
    line = plan_fleet(100, 22.0, 2).describe(22.0, 100.0)
    assert line.startswith("100 robots in 2 shard(s) of 50 (machine_probe_us 22.0")
    assert "~45 driven robots at 100 Hz; 2 core(s)" in line
    assert "up to ~90 driven at once keep real time" in line
    assert "keep real time" not in plan_fleet(100, 8.0, 2).describe(8.0, 100.0)


@pytest.mark.parametrize("bad", [(-1, 8.0, 2), (10, 0.0, 2), (10, 8.0, 0)])
def test_impossible_inputs_are_refused(bad: tuple[int, float, int]) -> None:
    with pytest.raises(ValueError, match="expected robots >= 0"):
        plan_fleet(*bad)


def test_up_plans_the_fleet_size_unless_robots_or_shards_are_configured(
    capsys: pytest.CaptureFixture[str],
) -> None:
    planned = fleet_layout(Settings(fleet_size=3))
    assert sum(planned) == 3 and 1 <= len(planned) <= 3
    assert "3 robots in" in capsys.readouterr().out
    assert fleet_layout(Settings(fleet_robots=4, fleet_shards=2)) == [4, 4]
    assert fleet_layout(Settings(fleet_robots=5)) == [5]
    assert "as configured" in capsys.readouterr().out
