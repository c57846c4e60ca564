"""The episode registry survives an API crash, and a slow tutor cannot slow another down."""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.queue import signals
from kit.redis import free_port
from tests.backend.teleop.tutor import Tutor
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


def _api_process(settings: Settings, port: int) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "DFACTORY_DATABASE_URL": settings.database_url,
        "DFACTORY_REDIS_URL": str(settings.redis_url),
        "DFACTORY_STORAGE_DIR": str(settings.storage_dir),
    }
    proc = subprocess.Popen([sys.executable, "-m", "cli", "api", "--port", str(port)], env=env)
    deadline = time.monotonic() + 30
    while True:
        try:
            httpx.get(f"http://127.0.0.1:{port}/api/auth/me", timeout=2)
            return proc
        except httpx.HTTPError:
            assert time.monotonic() < deadline and proc.poll() is None, "API did not start"
            time.sleep(0.1)


@pytest.mark.slow
def test_api_killed_mid_episode_loses_no_episode(
    settings: Settings, db: Session, fleet: subprocess.Popen[bytes], redis_client: object
) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    token = token_for(db, make_user(db, "tutor"))
    api = _api_process(settings, port)
    try:
        tutor = Tutor(url, token)
        tutor.send(type="join")
        robot = tutor.wait_for("assigned")["robot_id"]
        tutor.send(type="start")
        episode_id = tutor.wait_for("episode", status="started")["episode_id"]
        time.sleep(0.5)
        os.kill(api.pid, signal.SIGKILL)
        api.wait()
        # The episode ends while no API is running (another replica or the grace period).
        signals.send_control(redis_client, robot, "stop_episode", outcome="success")  # type: ignore[arg-type]
        deadline = time.monotonic() + 20
        while not list(Path(settings.storage_dir).rglob(f"{episode_id}.mcap")):
            assert time.monotonic() < deadline, "the shard did not finish the file"
            time.sleep(0.1)
        api = _api_process(settings, port)
        deadline = time.monotonic() + 5
        while True:
            res = httpx.get(f"{url}/api/episodes/{episode_id}", headers=bearer(token), timeout=5)
            if res.status_code == 200 and res.json()["status"] == "finished":
                break
            assert time.monotonic() < deadline, f"episode not registered after restart: {res.text}"
            time.sleep(0.1)
        assert res.json()["outcome"] == "success" and res.json()["frame_count"] > 10
    finally:
        api.send_signal(signal.SIGTERM)
        api.wait(timeout=20)


def _latencies(tutor: Tutor, seconds: float) -> list[float]:
    """Drive with target commands and time command → first state that reflects it, in ms."""
    state = tutor.wait_for("state", state="teleop")
    pos = [state["target_pos"][:3], state["target_pos"][3:]]
    samples = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        sent = time.time() * 1000.0
        tutor.seq += 1
        tutor.send(type="command", seq=tutor.seq, t_client=sent, kind="target", pos=pos)
        reply = tutor.wait_for("state", seq=tutor.seq, timeout_s=2.0)
        samples.append(time.time() * 1000.0 - reply["t_client"])
        time.sleep(0.02)
    return samples


@pytest.mark.slow
def test_a_slow_client_does_not_raise_another_clients_latency(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    fast = Tutor(api.url, token_for(db, make_user(db, "tutor")))
    slow = Tutor(api.url, token_for(db, make_user(db, "tutor")))
    try:
        for tutor in (fast, slow):
            tutor.send(type="join")
            tutor.wait_for("assigned")
            tutor.send(type="start")
            tutor.wait_for("episode", status="started")
        baseline = statistics.median(_latencies(fast, 2.0))
        # The slow client stops reading: its socket backs up while it keeps receiving state.
        slow.command(kind="delta", dpos=[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        loaded = _latencies(fast, 4.0)
        assert statistics.median(loaded) < max(3 * baseline, baseline + 30), (baseline, loaded)
        assert max(loaded) < 500
    finally:
        fast.close()
        slow.close()
