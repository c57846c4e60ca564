"""The shard's tick clock on a simulated wall clock: a heartbeat period's real-time factor is
the sim time its ticks ran over the wall time it lasted, 1.0 when ticks keep their schedule
and lower when they take longer than their period."""

from __future__ import annotations

import types

import pytest

from sim_fleet.shard import clock as clock_module
from sim_fleet.shard.clock import TickClock


class FakeTime:
    """``time`` for the clock module: wall time moves only when the test says so."""

    def __init__(self) -> None:
        self.now_s = 1000.0

    def perf_counter(self) -> float:
        return self.now_s

    def monotonic(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        self.now_s += max(seconds, 0.0)


@pytest.fixture()
def fake_time(monkeypatch: pytest.MonkeyPatch) -> FakeTime:
    fake = FakeTime()
    monkeypatch.setattr(
        clock_module,
        "time",
        types.SimpleNamespace(
            **{name: getattr(fake, name) for name in ("perf_counter", "monotonic", "sleep")}
        ),
    )
    return fake


def _run_ticks(clock: TickClock, fake: FakeTime, ticks: int, work_s: float) -> None:
    for _ in range(ticks):
        started = clock.wait_for_tick()
        fake.now_s += work_s  # the tick's own work
        clock.tick_done(started)


def test_ticks_that_keep_their_schedule_run_at_real_time(fake_time: FakeTime) -> None:
    clock = TickClock(shard=0, period_s=0.01, speed=1.0)
    clock.restart()
    _run_ticks(clock, fake_time, 100, work_s=0.004)
    clock.wait_for_tick()  # the heartbeat comes at the next tick's start
    assert clock.window(100)["real_time_factor"] == pytest.approx(1.0, abs=0.02)


def test_ticks_longer_than_their_period_fall_behind(fake_time: FakeTime) -> None:
    clock = TickClock(shard=0, period_s=0.01, speed=1.0)
    clock.restart()
    _run_ticks(clock, fake_time, 50, work_s=0.004)
    clock.window(50)
    # Every tick now takes 25 ms of a 10 ms period: 0.4 s of sim time per second.
    _run_ticks(clock, fake_time, 40, work_s=0.025)
    status = clock.window(90)
    assert status["real_time_factor"] == pytest.approx(0.4, abs=0.01)
    assert status["late_p99_ms"] > 100.0


def test_a_window_without_ticks_has_no_factor(fake_time: FakeTime) -> None:
    clock = TickClock(shard=0, period_s=0.01, speed=1.0)
    clock.restart()
    fake_time.sleep(1.0)
    assert "real_time_factor" not in clock.window(0)
