"""/api/health reports each component; a dead shard turns the fleet to failing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import httpx

from backend.config import Settings


def _fleet(http: httpx.Client) -> dict[str, object]:
    component = http.get("/api/health").json()["components"]["fleet"]
    assert isinstance(component, dict)
    return component


def _wait_for(predicate: object, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.1)
    raise AssertionError("condition not reached in time")


def test_without_fleet_and_workers_the_report_is_degraded(http: httpx.Client) -> None:
    report = http.get("/api/health").json()
    assert report["status"] == "degraded"
    components = report["components"]
    assert components["database"]["status"] == "ok"
    assert components["redis"]["status"] == "ok"
    assert components["fleet"]["status"] == "failing"
    assert components["workers"]["status"] == "failing"


def test_fleet_follows_real_shard_heartbeats(http: httpx.Client, settings: Settings) -> None:
    env = {
        **os.environ,
        "DFACTORY_REDIS_URL": str(settings.redis_url),
        "MUJOCO_GL": "egl",
        "DFACTORY_STORAGE_DIR": str(settings.storage_dir),
    }
    shard = subprocess.Popen(
        [sys.executable, "-m", "backend.cli", "fleet", "--robots", "2", "--shard", "3"], env=env
    )
    try:
        _wait_for(lambda: _fleet(http)["status"] == "ok", 60)
        detail = _fleet(http)["detail"]
        assert isinstance(detail, dict)
        assert detail["robots_online"] == 2 and detail["shards_online"] == [3]
        # SIGKILL: the shard cannot deregister, so only the heartbeat age can tell.
        os.kill(shard.pid, signal.SIGKILL)
        shard.wait()
        _wait_for(lambda: _fleet(http)["status"] == "failing", 10)
        detail = _fleet(http)["detail"]
        assert isinstance(detail, dict)
        assert detail["robots_offline"] == 2
    finally:
        shard.kill()
        shard.wait()
