"""/api/health reports each component; a dead shard turns the fleet to failing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
from sqlalchemy.orm import Session

from backend.config import Settings
from tests.factories import login, make_user
from tests.services import ApiServer
from tests.workers.support import running_worker, stop_worker

# A liveness bound, not a benchmark: each of these answers in milliseconds when healthy.
LIVENESS_S = 5.0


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
        [sys.executable, "-m", "cli", "fleet", "--robots", "2", "--shard", "3"], env=env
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


def test_a_burst_of_health_calls_leaves_the_api_answering(
    api: ApiServer, http: httpx.Client, db: Session
) -> None:
    # 200 concurrent probes used to park every thread of the pool in a broker round trip,
    # after which no synchronous endpoint (login, REST, WebSocket handshakes) answered.
    user = make_user(db, "supervisor")

    def probe(_: int) -> int:
        with httpx.Client(base_url=api.url, timeout=20) as client:
            return client.get("/api/health").status_code

    with ThreadPoolExecutor(max_workers=200) as pool:
        statuses = list(pool.map(probe, range(200)))
    assert statuses == [200] * 200
    with httpx.Client(base_url=api.url, timeout=LIVENESS_S) as client:
        started = time.monotonic()
        login(client, user.username)
        assert client.get("/api/auth/me").status_code == 200
        assert client.get("/api/health").status_code == 200
        assert time.monotonic() - started < LIVENESS_S


def test_workers_follow_their_heartbeats_in_redis(http: httpx.Client, settings: Settings) -> None:
    def workers() -> dict[str, object]:
        component = http.get("/api/health").json()["components"]["workers"]
        assert isinstance(component, dict)
        return component

    assert workers()["status"] == "failing"
    with running_worker(settings) as proc:
        _wait_for(lambda: workers()["status"] == "ok", 30)
        detail = workers()["detail"]
        assert isinstance(detail, dict)
        (name,) = detail["workers"]
        assert isinstance(name, str) and name.startswith("dfactory@")
        stop_worker(proc)
        # A worker that stops takes its entry with it: no waiting for the heartbeat to age.
        _wait_for(lambda: workers()["status"] == "failing", 5)
