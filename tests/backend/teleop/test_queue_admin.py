"""The queue as admins shape it and as tutors lose and regain their connection: real Redis,
a real two-robot shard and the API over HTTP/WebSocket."""

from __future__ import annotations

import subprocess
import time

import httpx
import pytest
from sqlalchemy.orm import Session

from backend.config import Settings
from tests.backend.teleop.tutor import Tutor
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

GRACE_S = 1.5


@pytest.fixture()
def settings(settings: Settings) -> Settings:
    """The suite's settings with a short reconnect grace period."""
    return settings.model_copy(update={"queue_grace_s": GRACE_S})


def _token(db: Session, *roles: str) -> str:
    return token_for(db, make_user(db, *roles))


def _patch_robot(http: httpx.Client, admin: str, robot_id: str, **body: object) -> httpx.Response:
    return http.patch(f"/api/robots/{robot_id}", json=body, headers=bearer(admin))


def _robot(http: httpx.Client, admin: str, robot_id: str) -> dict:
    res = http.get(f"/api/robots/{robot_id}", headers=bearer(admin))
    assert res.status_code == 200
    return res.json()


def test_robots_in_maintenance_or_kept_for_other_tasks_are_not_assigned(
    api: ApiServer, http: httpx.Client, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    admin = _token(db, "admin")
    assert _patch_robot(http, admin, "s00-r000", maintenance=True).json()["maintenance"] is True
    restricted = _patch_robot(http, admin, "s00-r001", allowed_tasks=["handover"]).json()
    assert restricted["allowed_tasks"] == ["handover"]
    first, second = Tutor(api.url, _token(db, "tutor")), Tutor(api.url, _token(db, "tutor"))
    try:
        first.send(type="join", tasks=["pick_place"])
        assert first.wait_for("queue", status="waiting")["position"] == 1
        second.send(type="join", tasks=["handover"])
        assert second.wait_for("assigned")["robot_id"] == "s00-r001", "its task is allowed"
        with pytest.raises(TimeoutError):
            first.wait_for("assigned", timeout_s=1.0)
        _patch_robot(http, admin, "s00-r000", maintenance=False)
        assigned = first.wait_for("assigned")
        assert assigned["robot_id"] == "s00-r000" and assigned["task"] == "pick_place"
    finally:
        first.close()
        second.close()


def test_a_robot_update_with_an_unknown_task_is_refused_and_changes_nothing(
    api: ApiServer, http: httpx.Client, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    admin = _token(db, "admin")
    _patch_robot(http, admin, "s00-r000", allowed_tasks=["pick_place"])
    res = _patch_robot(http, admin, "s00-r000", allowed_tasks=["juggling"], maintenance=True)
    assert res.status_code == 422
    error = res.json()["error"]
    assert "juggling" in error["message"] and "pick_place" in error["detail"]["expected"]
    robot = _robot(http, admin, "s00-r000")
    assert robot["allowed_tasks"] == ["pick_place"] and robot["maintenance"] is False
    tutor = _token(db, "tutor")
    assert _patch_robot(http, tutor, "s00-r000", maintenance=True).status_code == 403
    assert _patch_robot(http, admin, "s99-r042", maintenance=True).status_code == 404


def test_a_dropped_tutor_gets_the_robot_back_within_the_grace_period_and_loses_it_after(
    api: ApiServer, http: httpx.Client, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    admin = _token(db, "admin")
    _patch_robot(http, admin, "s00-r001", maintenance=True)  # one robot for two tutors
    dropping_token = _token(db, "tutor")
    dropping, waiting = Tutor(api.url, dropping_token), Tutor(api.url, _token(db, "tutor"))
    try:
        dropping.send(type="join")
        robot_id = dropping.wait_for("assigned")["robot_id"]
        waiting.send(type="join")
        assert waiting.wait_for("queue", status="waiting")["position"] == 1

        dropping.close()  # the connection drops; the place and the robot are kept
        time.sleep(GRACE_S / 3)
        dropping = Tutor(api.url, dropping_token)
        back = dropping.wait_for("assigned")
        assert back["robot_id"] == robot_id, "reconnecting within the grace keeps the robot"
        with pytest.raises(TimeoutError):
            waiting.wait_for("assigned", timeout_s=GRACE_S)

        dropping.close()  # gone for good this time
        dropped_at = time.monotonic()
        assert waiting.wait_for("assigned", timeout_s=GRACE_S + 5)["robot_id"] == robot_id
        assert time.monotonic() - dropped_at >= GRACE_S * 0.9, "not before the grace ran out"
        again = Tutor(api.url, dropping_token)
        try:
            with pytest.raises(TimeoutError):
                again.wait_for("assigned", timeout_s=1.0)
        finally:
            again.close()
    finally:
        dropping.close()
        waiting.close()
