"""A real shard process refuses a malformed control request and keeps serving its robots."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from typing import Any, TypeVar

import orjson
import redis

from sim_fleet import bus

T = TypeVar("T")


def _wait(probe: Callable[[], T | None], what: str, timeout_s: float = 15.0) -> T:
    deadline = time.monotonic() + timeout_s
    while (value := probe()) is None or value is False:
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)
    return value


def _faults(client: redis.Redis) -> list[dict[str, Any]]:
    return [
        body
        for kind, body in (bus.decode_event(f) for _, f in client.xrange(bus.EVENTS_STREAM))
        if kind == "fault"
    ]


def _registry(client: redis.Redis, rid: str) -> bus.RegistryEntry:
    return bus.decode_registry({rid: client.hget(bus.ROBOTS_KEY, rid)})[0]


def test_a_malformed_control_request_is_refused_and_the_shard_serves_the_other_robots(
    fleet: subprocess.Popen[bytes], redis_client: redis.Redis
) -> None:
    bad, good = "s00-r000", "s00-r001"
    # Written by hand: a typed sender could not produce it.
    body = orjson.dumps({"task": "pick_place", "seed": "seven", "sesion": "S1"})
    redis_client.xadd(bus.control_stream(bad), {"kind": "assign", "body": body})
    redis_client.publish(bus.control_hint_channel(bad), b"")
    bus.send_control(redis_client, good, "assign", task="pick_place", session="S2", seed=2)

    fault = _wait(lambda: next(iter(_faults(redis_client)), None), "the fault event")
    assert fault["robot_id"] == bad and fault["request"] == "assign"
    assert fault["reason"].startswith("bad control request: assign: ")
    assert "seed: Input should be a valid integer" in fault["reason"]
    assert "sesion: Extra inputs are not permitted" in fault["reason"]
    assert (
        _registry(redis_client, bad).state == "idle"
        and _registry(redis_client, bad).extra["session"] is None
    )
    _wait(
        lambda: _registry(redis_client, good).extra["session"] == "S2", "the other robot's assign"
    )
    pending = redis_client.xpending(bus.control_stream(bad), "shard")
    assert pending["pending"] == 0, "the refused entry is acknowledged, not redelivered"

    # The shard counts it, keeps ticking, and the same robot takes the next valid request.
    def malformed() -> int | None:
        status = orjson.loads(redis_client.hget(bus.SHARDS_KEY, "0") or b"{}")
        return status.get("control_malformed") or None

    assert _wait(malformed, "the shard's heartbeat counting it") == 1
    bus.send_control(redis_client, bad, "assign", task="pick_place", session="S1", seed=1)
    _wait(lambda: _registry(redis_client, bad).extra["session"] == "S1", "the valid assign")
    assert fleet.poll() is None
    assert len(_faults(redis_client)) == 1
