"""`PaceWatch`: the console says when a shard has run behind real time for half a minute, once,
and again when it keeps real time; a short dip, a repeated heartbeat or a shard that has not
reported a factor yet say nothing. `dfactory up`'s check reads them from a real Redis."""

from __future__ import annotations

from typing import Any

import orjson
import pytest
import redis

from backend.fleet.pace import PaceWatch
from backend.stack import watch_pace
from sim_fleet import bus


def _beats(shard: int, factors: list[float], start_s: float = 1000.0) -> list[dict[str, Any]]:
    """One heartbeat a second for ``shard`` with these real-time factors."""
    return [
        {"shard": shard, "heartbeat_at": start_s + i, "real_time_factor": f, "driven": 80}
        for i, f in enumerate(factors)
    ]


def _feed(watch: PaceWatch, beats: list[dict[str, Any]]) -> list[tuple[int, str]]:
    """Each heartbeat observed on its own (as a poll a second apart would); (index, line)."""
    said = []
    for i, beat in enumerate(beats):
        said += [(i, line) for line in watch.observe([beat])]
    return said


def test_a_shard_behind_for_a_window_is_said_once_then_its_recovery() -> None:
    watch = PaceWatch()
    # 40 s at 0.6x, then 40 s at real time.
    said = _feed(watch, _beats(0, [0.6] * 40 + [1.0] * 40))
    # Behind once 20 heartbeats fill the window; recovered when 16 of the window's 31 (the
    # last 30 s, both ends in) are on time: the 16th second back at 1.0x, index 55.
    assert [i for i, _ in said] == [19, 55]
    assert said[0][1] == (
        "fleet shard 0 runs at 0.60x real time (median of the last 30 s, 80 robots driven): "
        "this machine has too few cores for them; fewer robots (DFACTORY_FLEET_SIZE), a lower "
        "control rate (DFACTORY_FLEET_CONTROL_HZ) or more cores keep real time"
    )
    assert said[1][1] == "fleet shard 0 keeps real time again (1.00x)"


def test_a_short_dip_and_a_shard_on_time_say_nothing() -> None:
    watch = PaceWatch()
    dip = [1.0] * 20 + [0.5] * 10 + [1.0] * 30  # a third of the window behind
    assert _feed(watch, _beats(0, dip)) == []
    assert _feed(watch, _beats(1, [0.99] * 60)) == []


def test_repeated_heartbeats_and_missing_factors_are_not_counted() -> None:
    watch = PaceWatch()
    beat = _beats(0, [0.5])[0]
    for _ in range(40):  # the same heartbeat polled again and again
        assert watch.observe([beat]) == []
    first = [{"shard": 1, "heartbeat_at": 1000.0 + i, "driven": 0} for i in range(40)]
    assert _feed(watch, first) == []  # before its first full second: no factor


def test_each_shard_is_judged_on_its_own() -> None:
    watch = PaceWatch()
    said: list[str] = []
    for i in range(25):
        said += watch.observe([*_beats(0, [1.0], 1000.0 + i), *_beats(1, [0.7], 1000.0 + i)])
    assert len(said) == 1 and said[0].startswith("fleet shard 1 runs at 0.70x real time")


def test_the_stack_reads_the_shards_heartbeats_and_prints_a_shard_behind(
    redis_url: str, redis_client: redis.Redis, capsys: pytest.CaptureFixture[str]
) -> None:
    check = watch_pace(redis_url)
    for i in range(25):  # a heartbeat a second at 0.55x, as a slow shard writes them
        beat = {"shard": 2, "heartbeat_at": 2000.0 + i, "real_time_factor": 0.55, "driven": 9}
        redis_client.hset(bus.SHARDS_KEY, "2", orjson.dumps(beat))
        check()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("fleet shard 2 runs at 0.55x real time")
    # An entry that is not a shard's is skipped; shard 2, back at real time, is still heard.
    redis_client.hset(bus.SHARDS_KEY, "3", b"{not json")
    for i in range(25, 60):
        beat = {"shard": 2, "heartbeat_at": 2000.0 + i, "real_time_factor": 1.0, "driven": 9}
        redis_client.hset(bus.SHARDS_KEY, "2", orjson.dumps(beat))
        check()
    assert capsys.readouterr().err.splitlines() == ["fleet shard 2 keeps real time again (1.00x)"]
