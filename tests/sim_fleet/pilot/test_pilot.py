"""Policies on a real fleet: deploy, policy episodes, a runner dying, undeploy."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import numpy as np
import pytest
import redis
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.fleet.service import get_task_by_name
from backend.policies.models import Policy
from bots.takeover_bench import register_baseline
from sim_fleet import bus
from sim_fleet.episode_reader import read_episode
from sim_fleet.pilot import deployments
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.workers.train.support import toy_frames
from workers.train.configuration import PolicyConfig, TrainConfig
from workers.train.trainer import train


def _expert_policy(settings: Settings) -> str:
    """A registered policy whose checkpoint names the scripted expert (as evaluate loads it)."""
    return register_baseline(settings.database_url, settings.storage_dir, "expert")


@pytest.fixture()
def start_pilot(settings: Settings) -> Iterator[Callable[[], subprocess.Popen[bytes]]]:
    """Starts ``dfactory pilot`` processes; stops those still running at the end."""
    started: list[subprocess.Popen[bytes]] = []
    env = {
        **os.environ,
        "DFACTORY_REDIS_URL": str(settings.redis_url),
        "DFACTORY_STORAGE_DIR": str(settings.storage_dir),
    }

    def start() -> subprocess.Popen[bytes]:
        proc = subprocess.Popen([sys.executable, "-m", "cli", "pilot"], env=env)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _wait(what: str, check: Callable[[], Any], timeout_s: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _robots(client: redis.Redis) -> dict[str, bus.RegistryEntry]:
    return {e.robot_id: e for e in bus.decode_registry(client.hgetall(bus.ROBOTS_KEY))}


def test_a_deployed_policy_records_episodes_and_survives_its_runner(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    settings: Settings,
    redis_client: redis.Redis,
    fleet: subprocess.Popen[bytes],
    start_pilot: Callable[[], subprocess.Popen[bytes]],
) -> None:
    supervisor = bearer(token_for(db, make_user(db, "supervisor")))
    tutor = bearer(token_for(db, make_user(db, "tutor")))
    policy_id = _expert_policy(settings)
    robots = sorted(_robots(redis_client))
    assert (
        http.post(f"/api/policies/{policy_id}/deploy", json={"count": 2}, headers=tutor).status_code
        == 403
    )

    res = http.post(f"/api/policies/{policy_id}/deploy", json={"count": 2}, headers=supervisor)
    assert res.status_code == 200, res.text
    deployed = res.json()
    assert deployed["robots"] == robots and deployed["task"] == "pick_place"
    # A robot running a policy is not free for another deploy.
    again = http.post(
        f"/api/policies/{policy_id}/deploy", json={"robots": robots[:1]}, headers=supervisor
    )
    assert again.status_code == 409, again.text
    assert robots[0] in again.json()["error"]["detail"]["refused"]
    # Until a runner drives them, the robots hold in their first policy episode.
    _wait(
        "robots in policy mode",
        lambda: all(
            e.extra.get("mode") == "policy" and e.state == "hold"
            for e in _robots(redis_client).values()
        ),
        timeout_s=30,
    )

    first = start_pilot()
    _wait(
        "the runner driving both robots",
        lambda: all(e.state == "policy" for e in _robots(redis_client).values()),
        timeout_s=60,
    )

    def ended_policy_episodes() -> list[dict[str, Any]]:
        res = http.get(
            "/api/episodes", params={"mode": "policy", "policy_id": policy_id}, headers=supervisor
        )
        assert res.status_code == 200, res.text
        return [e for e in res.json()["items"] if e["status"] in ("finished", "failed")]

    # The scripted expert, driven through the runner, does on the fleet what it does in an
    # evaluation (workers/evaluate/rollout.py): most episodes succeed, in ~8 s each.
    ended = _wait(
        "four ended policy episodes",
        lambda: found if len(found := ended_policy_episodes()) >= 4 else None,
        timeout_s=180,
    )
    outcomes = [e["outcome"] for e in ended]
    # Most, not all: on a loaded machine a shard slower than real time may hold a robot.
    assert outcomes.count("success") >= 2, outcomes
    episode = next(e for e in ended if e["outcome"] == "success")
    assert episode["policy_id"] == policy_id
    assert episode["policy_version"] == deployed["version"]
    assert episode["outcome"] in ("success", "failure")
    data = read_episode(settings.storage_dir / _file_path(db, episode["id"]))
    assert data.metadata["mode"] == "policy"
    assert data.metadata["policy_id"] == policy_id
    assert data.metadata["policy_version"] == deployed["version"]
    assert len(data.commands) > 0  # the runner's commands, recorded as a tutor's are
    # Each carries its chunk's spread, which the shard's policy_unsure detector follows.
    assert all(c.payload["uncertainty"] == 0.0 for c in data.commands)
    # The robot went on to its next episode by itself.
    assert _robots(redis_client)[episode["robot_id"]].extra.get("episode_id") not in (
        None,
        episode["id"],
    )

    # A dead runner's robots hold, then a second runner takes them over when the leases lapse.
    first.kill()
    first.wait()
    _wait(
        "robots holding",
        lambda: all(e.state == "hold" for e in _robots(redis_client).values()),
        timeout_s=30,
    )
    second = start_pilot()
    _wait(
        "the second runner driving both robots",
        lambda: all(e.state == "policy" for e in _robots(redis_client).values()),
        timeout_s=60,
    )
    # A robot may show the second runner's first command a moment before its lease entry
    # names that runner: wait for both.
    second_name = f"{os.uname().nodename}-{second.pid}"
    _wait(
        "the second runner holding both leases",
        lambda: {d.runner for d in deployments.read_all(redis_client).values()} == {second_name},
        timeout_s=30,
    )
    listed = http.get("/api/deployments", headers=supervisor).json()
    assert [d["robot_id"] for d in listed["items"]] == robots
    assert any(p["robots"] == 2 and p["online"] for p in listed["pilots"])

    res = http.post("/api/deployments/undeploy", json={"robots": robots}, headers=supervisor)
    assert res.status_code == 200, res.text
    _wait(
        "robots back to the tutors",
        lambda: all(
            e.extra.get("mode") == "teleop" and e.state == "idle"
            for e in _robots(redis_client).values()
        ),
        timeout_s=30,
    )
    assert deployments.read_all(redis_client) == {}
    not_deployed = http.post(
        "/api/deployments/undeploy", json={"robots": robots}, headers=supervisor
    )
    assert not_deployed.status_code == 409


def _trained_policy(db: Session, settings: Settings) -> str:
    """A tiny flow-matching policy trained for seconds on the toy frames, registered."""
    result = train(
        PolicyConfig(head="flow", horizon=8, n_action_steps=4, hidden_dim=32),
        TrainConfig(steps=20, batch_size=32, warmup_steps=2, checkpoint_every=20, device="cpu"),
        toy_frames(),
        settings.storage_dir / "runs" / "tiny",
    )
    policy_id = str(uuid.uuid4())
    relative = f"artifacts/policies/{policy_id}"
    shutil.copytree(result.checkpoint_dir, settings.storage_dir / relative)
    config = json.loads((settings.storage_dir / relative / "config.json").read_text())
    db.add(
        Policy(
            id=policy_id,
            name="tiny flow",
            task_id=get_task_by_name(db, "pick_place").id,
            head="flow",
            objective="bc",
            config=config,
            checkpoint_path=relative,
        )
    )
    db.commit()
    return policy_id


def test_a_trained_policy_drives_the_fleet_and_its_episode_is_recorded(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    settings: Settings,
    redis_client: redis.Redis,
    fleet: subprocess.Popen[bytes],
    start_pilot: Callable[[], subprocess.Popen[bytes]],
) -> None:
    supervisor = bearer(token_for(db, make_user(db, "supervisor")))
    policy_id = _trained_policy(db, settings)
    res = http.post(f"/api/policies/{policy_id}/deploy", json={"count": 1}, headers=supervisor)
    assert res.status_code == 200, res.text
    robot = res.json()["robots"][0]
    start_pilot()
    _wait(
        "the runner driving the robot",
        lambda: _robots(redis_client)[robot].state == "policy",
        timeout_s=60,
    )
    time.sleep(1.0)  # a second of driving, then the undeploy ends the episode
    res = http.post("/api/deployments/undeploy", json={"robots": [robot]}, headers=supervisor)
    assert res.status_code == 200, res.text

    def ended() -> list[dict[str, Any]]:
        res = http.get(
            "/api/episodes", params={"mode": "policy", "policy_id": policy_id}, headers=supervisor
        )
        return [e for e in res.json()["items"] if e["status"] in ("finished", "failed")]

    episode = _wait("the policy episode recorded", ended, timeout_s=20)[0]
    data = read_episode(settings.storage_dir / _file_path(db, episode["id"]))
    assert data.metadata["policy_id"] == policy_id
    assert len(data.commands) > 10
    # A barely trained flow head's samples disagree: the spread travels with its commands.
    assert all(c.payload["uncertainty"] > 0 for c in data.commands)
    # The commands moved the targets: the policy drove the arms.
    assert float(np.abs(data.target_pos[-1] - data.target_pos[0]).max()) > 1e-3


def _file_path(db: Session, episode_id: str) -> str:
    from backend.episodes.models import Episode

    db.expire_all()
    row = db.get(Episode, episode_id)
    assert row is not None and row.file_path is not None
    return row.file_path


def test_a_policy_is_not_deployed_onto_a_robot_a_tutor_drives(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    settings: Settings,
    redis_client: redis.Redis,
    fleet: subprocess.Popen[bytes],
) -> None:
    from tests.backend.teleop.tutor import Tutor

    supervisor = bearer(token_for(db, make_user(db, "supervisor")))
    policy_id = _expert_policy(settings)
    tutor = Tutor(api.url, token_for(db, make_user(db, "tutor")))
    try:
        tutor.send(type="join", tasks=["pick_place"])
        robot = tutor.wait_for("assigned")["robot_id"]
        tutor.send(type="start")
        tutor.wait_for("state", state="teleop", timeout_s=15)
        res = http.post(
            f"/api/policies/{policy_id}/deploy", json={"robots": [robot]}, headers=supervisor
        )
        assert res.status_code == 409, res.text
        assert robot in res.json()["error"]["detail"]["refused"]
        # Nothing changed: no deployment, and the tutor still drives the robot.
        assert http.get("/api/deployments", headers=supervisor).json()["items"] == []
        tutor.send(type="command", kind="delta", dpos=[[0.0, 0.0, 0.01], [0.0, 0.0, 0.0]], seq=1)
        tutor.wait_for("state", state="teleop", robot_id=robot)
        assert _robots(redis_client)[robot].extra.get("mode") == "teleop"
    finally:
        tutor.close()
