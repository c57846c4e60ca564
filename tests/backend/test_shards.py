"""GET /api/shards: a running shard reports its robots and its tick timing."""

from __future__ import annotations

import subprocess
import time

import httpx
from sqlalchemy.orm import Session

from tests.factories import bearer, make_user, token_for


def test_staff_see_each_shard_with_its_robots_and_tick_timing(
    http: httpx.Client, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    token = token_for(db, make_user(db, "supervisor"))
    deadline = time.monotonic() + 10.0
    while True:
        shards = http.get("/api/shards", headers=bearer(token)).json()
        if shards and "tick_p50" in shards[0]["timing_ms"]:
            break
        assert time.monotonic() < deadline, f"no shard timing reported: {shards}"
        time.sleep(0.2)
    shard = shards[0]
    assert shard["shard"] == 0 and shard["online"] and shard["robots"] == 2
    assert shard["driven"] == 0 and shard["ticks"] > 0
    assert 0 < shard["timing_ms"]["tick_p50"] < 20.0, "two idle robots tick well within 20 ms"
    assert {"phase_physics", "phase_recording", "late_p99"} <= shard["timing_ms"].keys()
    # Two idle robots keep real time (a second's ticks over a second of wall time).
    assert 0.9 <= shard["real_time_factor"] <= 1.1
    tutor = token_for(db, make_user(db, "tutor"))
    assert http.get("/api/shards", headers=bearer(tutor)).status_code == 403
