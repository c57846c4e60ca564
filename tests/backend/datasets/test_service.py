"""Which episodes a dataset job reads, by mode: demonstrations and corrections by default,
the policy's own episodes only when asked for, a bad mode refused with the valid ones."""

from __future__ import annotations

import datetime as dt

import httpx
import pytest
import redis
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.jobs.models import Job
from tests.factories import bearer, make_user, token_for
from tests.workers.support import STARTED_AT, TASK, make_task, register_episodes

VN = "velocity_normalization"


@pytest.fixture()
def admin(db: Session) -> dict[str, str]:
    return bearer(token_for(db, make_user(db, "admin")))


@pytest.fixture()
def by_mode(db: Session) -> dict[str, list[str]]:
    """Two finished episodes of each mode (rows only: submitting reads no file)."""
    tutor, task = make_user(db, "tutor"), make_task(db)
    ids = {}
    for k, mode in enumerate(("teleop", "supervised", "policy")):
        paths = [f"episodes/2025/02/03/{mode}-{j}.mcap" for j in range(2)]
        start = STARTED_AT + dt.timedelta(hours=k)
        ids[mode] = register_episodes(db, task, tutor, paths, started_at=start, mode=mode)
    return ids


def submit(http: httpx.Client, headers: dict[str, str], **params: object) -> httpx.Response:
    return http.post("/api/jobs", json={"kind": VN, "params": params}, headers=headers)


def test_demonstrations_and_corrections_by_default(
    http: httpx.Client, admin: dict[str, str], by_mode: dict[str, list[str]]
) -> None:
    res = submit(http, admin, task=TASK)
    assert res.status_code == 201, res.text
    params = res.json()["params"]
    assert params["modes"] == ["teleop", "supervised"]
    assert params["episode_ids"] == by_mode["teleop"] + by_mode["supervised"]


def test_modes_pick_the_episodes(
    http: httpx.Client, admin: dict[str, str], by_mode: dict[str, list[str]]
) -> None:
    policy = submit(http, admin, task=TASK, modes=["policy"]).json()
    assert policy["params"]["episode_ids"] == by_mode["policy"]
    every = submit(http, admin, task=TASK, modes=["policy", "teleop", "policy"]).json()
    assert every["params"]["modes"] == ["policy", "teleop"]
    assert every["params"]["episode_ids"] == by_mode["teleop"] + by_mode["policy"]


@pytest.mark.parametrize(
    ("modes", "status", "says"),
    [
        (["teleop", "dreaming"], 422, "'teleop', 'policy' or 'supervised'"),
        ([], 422, "at least 1 item"),
    ],
)
def test_a_bad_mode_is_refused_with_the_valid_ones(
    http: httpx.Client,
    db: Session,
    admin: dict[str, str],
    by_mode: dict[str, list[str]],
    redis_client: redis.Redis,
    modes: list[str],
    status: int,
    says: str,
) -> None:
    res = submit(http, admin, task=TASK, modes=modes)
    assert res.status_code == status, res.text
    assert says in res.text
    assert db.scalar(select(func.count()).select_from(Job)) == 0
    assert redis_client.llen("dfactory") == 0, "nothing sent for a refused job"


def test_no_episode_of_the_modes_is_refused(
    http: httpx.Client, db: Session, admin: dict[str, str]
) -> None:
    register_episodes(db, make_task(db), make_user(db, "tutor"), ["episodes/a.mcap"])
    res = submit(http, admin, task=TASK, modes=["supervised"])
    assert res.status_code == 422, res.text
    error = res.json()["error"]
    assert "mode supervised" in error["message"]
    assert error["detail"]["filter"]["modes"] == ["supervised"]
    assert db.scalar(select(func.count()).select_from(Job)) == 0


def test_episodes_by_id_outside_the_modes_are_named(
    http: httpx.Client, admin: dict[str, str], by_mode: dict[str, list[str]]
) -> None:
    res = submit(http, admin, task=TASK, episode_ids=by_mode["policy"][:1])
    assert res.status_code == 404, res.text
    assert "mode teleop or supervised" in res.json()["error"]["message"]
    res = submit(http, admin, task=TASK, episode_ids=by_mode["policy"][:1], modes=["policy"])
    assert res.status_code == 201, res.text
