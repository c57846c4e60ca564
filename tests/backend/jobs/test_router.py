"""Job endpoints over HTTP: parameters refused at submit, cancel, listing, roles."""

from __future__ import annotations

import httpx
import pytest
import redis
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.jobs.models import Job
from tests.factories import bearer, make_user, token_for
from tests.workers.support import TASK, make_task, register_episodes

VN = "velocity_normalization"


@pytest.fixture()
def admin(db: Session) -> dict[str, str]:
    return bearer(token_for(db, make_user(db, "admin")))


@pytest.fixture()
def episode_ids(db: Session) -> list[str]:
    """Three finished episodes of the task (rows only: submitting reads no file)."""
    tutor = make_user(db, "tutor")
    paths = [f"episodes/2025/02/03/ep-{k}.mcap" for k in range(3)]
    return register_episodes(db, make_task(db), tutor, paths)


def submit(http: httpx.Client, headers: dict[str, str], params: object) -> httpx.Response:
    return http.post("/api/jobs", json={"kind": VN, "params": params}, headers=headers)


def fields(res: httpx.Response) -> dict[str, str]:
    return {e["field"]: e["message"] for e in res.json()["error"]["detail"]}


@pytest.mark.parametrize(
    ("params", "status", "field", "says"),
    [
        ({"task": "no_such_task"}, 404, None, "no task named 'no_such_task'"),
        ({"task": TASK, "tutor_id": 999999}, 422, None, "matches none"),
        ({"task": TASK, "episode_ids": ["ep-0", "nope"]}, 404, None, "1 of the episode_ids"),
        ({"task": TASK, "vn": {"rate_hz": 0}}, 422, "params.vn", "rate_hz must be > 0"),
        ({"task": TASK, "vn": {"rate_hz": -5}}, 422, "params.vn", "rate_hz must be > 0"),
        ({"task": TASK, "vn": {"rate": 10}}, 422, "params.vn", "unknown velocity-normaliz"),
        ({"task": TASK, "speed": 2}, 422, "params.speed", "Extra inputs are not permitted"),
        ({"task": TASK, "limit": 0}, 422, "params.limit", "greater than or equal to 1"),
        ({}, 422, "params.task", "Field required"),
    ],
)
def test_bad_params_are_refused_and_create_no_job(
    http: httpx.Client,
    db: Session,
    admin: dict[str, str],
    episode_ids: list[str],
    redis_client: redis.Redis,
    params: dict[str, object],
    status: int,
    field: str | None,
    says: str,
) -> None:
    res = submit(http, admin, params)
    assert res.status_code == status, res.text
    error = res.json()["error"]
    if field is None:
        assert says in error["message"]
    else:
        assert says in fields(res)[field]
    assert db.scalar(select(func.count()).select_from(Job)) == 0
    assert redis_client.llen("dfactory") == 0, "nothing sent for a refused job"


def test_unknown_kind_lists_the_kinds(http: httpx.Client, admin: dict[str, str]) -> None:
    res = http.post("/api/jobs", json={"kind": "teleport", "params": {}}, headers=admin)
    assert res.status_code == 422
    assert VN in fields(res)["body.kind"]


def test_submit_stores_resolved_params_and_sends_after_commit(
    http: httpx.Client, admin: dict[str, str], episode_ids: list[str], redis_client: redis.Redis
) -> None:
    res = submit(http, admin, {"task": TASK, "limit": 2, "vn": {"rate_hz": 15}})
    assert res.status_code == 201, res.text
    job = res.json()
    assert (job["status"], job["progress"], job["attempts"]) == ("queued", 0.0, 0)
    assert job["params"]["episode_ids"] == episode_ids[:2]
    assert job["params"]["vn"]["rate_hz"] == 15 and job["params"]["vn"]["min_slope"] == 0.25
    assert job["params"]["name"] == f"{TASK} VN 15 Hz"
    assert redis_client.llen("dfactory") == 1, "one message, sent once the row committed"


def test_cancel_a_queued_job(
    http: httpx.Client, admin: dict[str, str], episode_ids: list[str]
) -> None:
    job = submit(http, admin, {"task": TASK}).json()
    res = http.post(f"/api/jobs/{job['id']}/cancel", headers=admin)
    assert res.status_code == 200, res.text
    assert res.json()["status"] == "cancelled" and res.json()["finished_at"] is not None
    assert http.get(f"/api/jobs/{job['id']}", headers=admin).json()["status"] == "cancelled"
    again = http.post(f"/api/jobs/{job['id']}/cancel", headers=admin)
    assert again.status_code == 409
    assert "already cancelled" in again.json()["error"]["message"]


def test_list_filters_and_pages(
    http: httpx.Client, db: Session, admin: dict[str, str], episode_ids: list[str]
) -> None:
    ids = [submit(http, admin, {"task": TASK}).json()["id"] for _ in range(3)]
    http.post(f"/api/jobs/{ids[0]}/cancel", headers=admin)
    supervisor = bearer(token_for(db, make_user(db, "supervisor")))
    page = http.get("/api/jobs", params={"limit": 2}, headers=supervisor).json()
    assert page["total"] == 3 and len(page["items"]) == 2
    queued = http.get("/api/jobs", params={"status": "queued", "kind": VN}, headers=supervisor)
    assert sorted(j["id"] for j in queued.json()["items"]) == sorted(ids[1:])
    bad = http.get("/api/jobs", params={"status": "sleeping"}, headers=supervisor)
    assert bad.status_code == 422


def test_tutors_cannot_submit_or_read(
    http: httpx.Client, db: Session, episode_ids: list[str]
) -> None:
    tutor = bearer(token_for(db, make_user(db, "tutor")))
    assert submit(http, tutor, {"task": TASK}).status_code == 403
    assert http.get("/api/jobs", headers=tutor).status_code == 403
    assert http.get("/api/datasets", headers=tutor).status_code == 403
