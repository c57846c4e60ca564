"""The dashboard's API over HTTP: the numbers match the floor that was built, bad
parameters are refused, and only admins read the overview."""

from __future__ import annotations

import httpx
import pytest
import redis
from sqlalchemy.orm import Session

from tests.backend.admin.factory import Floor, build_floor
from tests.factories import bearer, make_user, token_for


@pytest.fixture()
def admin(db: Session) -> dict[str, str]:
    return bearer(token_for(db, make_user(db, "admin")))


@pytest.fixture()
def floor(db: Session, redis_client: redis.Redis) -> Floor:
    return build_floor(db, redis_client)


def test_the_overview_counts_what_the_factory_holds(
    http: httpx.Client, admin: dict[str, str], floor: Floor
) -> None:
    res = http.get("/api/admin/overview", headers=admin)
    assert res.status_code == 200, res.text
    body = res.json()

    fleet = body["fleet"]
    assert fleet["by_state"] == {"teleop": 1, "policy": 1, "resetting": 1, "fault": 1}
    assert (fleet["total"], fleet["online"]) == (4, 4)
    driving = {r["id"]: r for r in fleet["robots"]}["s00-r001"]
    assert (driving["task"], driving["mode"], driving["episode_t_s"]) == (
        "handover",
        "policy",
        12.5,
    )

    queue = body["queue"]
    assert (queue["waiting"], queue["assigned_last_hour"]) == (1, 3)
    assert queue["wait_p50_s"] == pytest.approx(20, abs=0.01)
    assert queue["wait_p95_s"] == pytest.approx(56, abs=0.01)  # numpy's linear percentile
    assert queue["longest_wait_s"] == pytest.approx(45, abs=5)

    people = body["people"]
    assert (people["tutors"], people["labelers"]) == (1, 1)  # the waiting tutor; the labeler

    jobs = body["jobs"]
    assert (jobs["running"], jobs["queued"], jobs["failed_24h"], jobs["succeeded_24h"]) == (
        1,
        1,
        1,
        1,
    )
    assert [j["status"] for j in jobs["active"]] == ["running", "queued"]
    assert jobs["active"][0]["progress"] == 0.4
    assert [j["id"] for j in jobs["recent_failures"]] == [floor.failed_job_id]

    labeling = body["labeling"]
    # The discarded episode is not labelable: 5 episodes, 1 with a label.
    assert (labeling["episodes"], labeling["labeled"], labeling["unlabeled"]) == (5, 1, 4)
    assert labeling["coverage"] == 0.2
    pick = {t["task"]: t for t in labeling["tasks"]}["pick_place"]
    assert pick["episodes"] == 3
    assert pick["backlog"]["quality"] == 3  # the default target is 2 quality labels each
    assert set(body["health"]) >= {"database", "redis", "fleet", "workers"}


def test_throughput_buckets_hours_episodes_and_success(
    http: httpx.Client, admin: dict[str, str], floor: Floor
) -> None:
    res = http.get("/api/admin/throughput", params={"hours": 6, "bucket": "hour"}, headers=admin)
    assert res.status_code == 200, res.text
    body = res.json()
    assert len(body["starts"]) == 6 and body["bucket_s"] == 3600
    k = body["episodes"].index(6)  # every episode started in one hour
    assert sum(body["episodes"]) == 6
    # 3×60 + 30 + 2×120 s of robot time; 3×60 s of kept teleop demonstrations.
    assert body["robot_hours"][k] == pytest.approx(450 / 3600, abs=1e-3)
    assert body["demo_hours"][k] == pytest.approx(180 / 3600, abs=1e-3)
    assert body["success_rate"][k] == pytest.approx(3 / 5)  # the discarded one has no outcome
    assert body["success_rate"][k - 1] is None
    series = {(s["task"], s["mode"]): s["episodes"][k] for s in body["by_task_mode"]}
    assert series == {("handover", "policy"): 2, ("pick_place", "teleop"): 4}

    days = http.get("/api/admin/throughput", params={"hours": 72, "bucket": "day"}, headers=admin)
    assert days.status_code == 200
    assert sum(days.json()["episodes"]) == 6 and len(days.json()["starts"]) == 3


@pytest.mark.parametrize(
    ("params", "says"),
    [
        ({"hours": 0}, "greater than or equal to 1"),
        ({"hours": 100000}, "less than or equal to 2160"),
        ({"hours": "soon"}, "valid integer"),
        ({"bucket": "week"}, "'hour' or 'day'"),
        ({"hours": 2000, "bucket": "hour"}, "at most 744"),
    ],
)
def test_bad_throughput_parameters_are_a_422(
    http: httpx.Client, admin: dict[str, str], params: dict[str, object], says: str
) -> None:
    res = http.get("/api/admin/throughput", params=params, headers=admin)
    assert res.status_code == 422, res.text
    assert says in res.text


def test_only_admins_read_the_overview(http: httpx.Client, db: Session) -> None:
    for role in ("tutor", "labeler", "supervisor"):
        res = http.get("/api/admin/overview", headers=bearer(token_for(db, make_user(db, role))))
        assert res.status_code == 403, (role, res.text)
