"""Bot supervisors on a real fleet: a stalled policy robot's alert answered and corrected."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import redis
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.auth.models import ApiToken, User
from backend.config import Settings
from bots.client import Credentials
from bots.supervisor import run_supervisors, summarize
from bots.takeover_bench import register_baseline
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.sim_fleet.pilot.test_pilot import _robots, _wait


def _random_policy(settings: Settings) -> str:
    """A registered policy whose checkpoint names the random baseline: it makes no progress,
    so the shard's ``no_progress`` detector raises an alert after the subtask budget."""
    return register_baseline(settings.database_url, settings.storage_dir, "random")


def test_two_bot_supervisors_answer_a_stalled_robot_once_and_correct_it(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    settings: Settings,
    redis_client: redis.Redis,
    fleet: subprocess.Popen[bytes],
    start_pilot: Callable[[], subprocess.Popen[bytes]],
) -> None:
    first, second = make_user(db, "supervisor"), make_user(db, "supervisor")
    tokens = [token_for(db, first), token_for(db, second)]
    policy_id = _random_policy(settings)
    res = http.post(
        f"/api/policies/{policy_id}/deploy", json={"count": 1}, headers=bearer(tokens[0])
    )
    assert res.status_code == 200, res.text
    robot = res.json()["robots"][0]
    start_pilot()
    alert = _wait(
        "a needs-help alert on the stalled robot",
        lambda: next(
            iter(http.get("/api/alerts", headers=bearer(tokens[0])).json()["items"]), None
        ),
        timeout_s=60,
    )
    assert alert["robot_id"] == robot

    # Both bots start at once: the server gives the robot to one of them. The other is
    # refused when it asked in the same instant, or never asks when its first poll already
    # shows the alert resolved (a busy machine): either way one takeover, never two.
    credentials = [Credentials(f"supervisor-{k}", token=t) for k, t in enumerate(tokens)]
    reports = asyncio.run(
        run_supervisors(api.url, credentials, duration_s=2.0, until="done", arrival_interval_s=0.0)
    )
    summary = summarize(reports, 0.0)
    assert summary["errors"] == 0, summary["error_samples"]
    assert summary["takeovers"] == 1 and summary["refused"] <= 1, summary
    # The expert finishes the task from where the random walk left it, unless a busy
    # machine makes it miss the grasp; then the bot ends the episode as a failure.
    assert summary["corrections_resumed"] + summary["corrections_ended"] == 1, summary
    assert summary["takeover_p50_ms"] > 0  # measured (bench supervise), not asserted
    ((_, episode_id, action),) = [i for r in reports for i in r.interventions]
    assert episode_id == alert["episode_id"]

    rows = http.get(
        "/api/interventions", params={"robot_id": robot}, headers=bearer(tokens[0])
    ).json()["items"]
    assert [(r["alarm_id"], r["action"]) for r in rows] == [(alert["id"], action)]
    assert http.get("/api/alerts", headers=bearer(tokens[0])).json()["items"] == []

    # Resumed, the expert had completed the task and the shard ends the episode as a
    # success; ended, it is the bot's failure. Either way it is recorded as supervised.
    def registered() -> dict[str, Any] | None:
        body = http.get(f"/api/episodes/{episode_id}", headers=bearer(tokens[0])).json()
        return body if body.get("ended_at") else None

    episode = _wait("the corrected episode registered", registered, timeout_s=30)
    assert episode["mode"] == "supervised" and episode["policy_id"] == policy_id
    assert episode["outcome"] == ("success" if action == "resume" else "failure"), episode
    _wait("the policy driving again", lambda: _robots(redis_client)[robot].state == "policy")


def test_bot_supervisor_command_creates_supervisor_accounts_and_revokes_its_tokens(
    api: ApiServer, settings: Settings, db: Session, tmp_path: Path
) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    env.update(
        DFACTORY_DATABASE_URL=settings.database_url,
        DFACTORY_REDIS_URL=str(settings.redis_url),
        DFACTORY_STORAGE_DIR=str(settings.storage_dir),
        DFACTORY_SECRET_KEY=settings.secret_key,
    )
    command = [sys.executable, "-m", "cli", "bot-supervisor", "--url", api.url]
    bad = subprocess.run(
        [*command, "--until", "later"], env=env, cwd=tmp_path, capture_output=True, text=True
    )
    assert bad.returncode == 2 and "expected 'subtask' or 'done'" in bad.stderr
    result = subprocess.run(
        [*command, "--supervisors", "2", "--duration", "1", "--json"],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["supervisors"] == 2 and summary["errors"] == 0
    assert summary["alerts_seen"] == summary["takeovers"] == 0  # a quiet fleet
    users = db.scalars(select(User).where(User.username.like("bot-supervisor-%"))).all()
    assert sorted((u.username, tuple(u.roles)) for u in users) == [
        ("bot-supervisor-000", ("supervisor",)),
        ("bot-supervisor-001", ("supervisor",)),
    ]
    open_tokens = db.scalars(
        select(ApiToken).where(
            ApiToken.user_id.in_([u.id for u in users]), ApiToken.revoked_at.is_(None)
        )
    ).all()
    assert open_tokens == []
