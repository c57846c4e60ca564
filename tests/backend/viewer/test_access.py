"""Who may open a robot's 3D view, and what a refusal gives away: a real shard, no viewer."""

from __future__ import annotations

import contextlib
import subprocess
import time

import httpx
from sqlalchemy.orm import Session
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

MISSING = "s09-r999"  # no shard registers it


def _assigned_robot(http: httpx.Client, token: str) -> str:
    assert http.post("/api/queue/join", json={}, headers=bearer(token)).status_code == 200
    deadline = time.monotonic() + 10.0
    while True:
        status = http.get("/api/queue/me", headers=bearer(token)).json()
        if status["status"] == "assigned":
            return str(status["session"]["robot_id"])
        assert time.monotonic() < deadline, f"never assigned: {status}"
        time.sleep(0.05)


def _close_code(api: ApiServer, robot_id: str, token: str) -> tuple[int | None, str | None]:
    url = api.url.replace("http://", "ws://") + f"/viewer/{robot_id}"
    with connect(url, additional_headers=bearer(token), open_timeout=10) as ws:
        with contextlib.suppress(ConnectionClosed):
            ws.recv(timeout=10)
        return ws.close_code, ws.close_reason


def test_a_tutor_cannot_tell_a_robot_that_does_not_exist_from_another_tutors(
    api: ApiServer, http: httpx.Client, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    driver = token_for(db, make_user(db, "tutor"))
    bystander = token_for(db, make_user(db, "tutor"))
    supervisor = token_for(db, make_user(db, "supervisor"))
    robot = _assigned_robot(http, driver)
    idle = next(r for r in ("s00-r000", "s00-r001") if r != robot)

    for token, existing in ((driver, idle), (bystander, robot), (bystander, idle)):
        theirs = http.get(f"/api/viewer/{existing}", headers=bearer(token))
        missing = http.get(f"/api/viewer/{MISSING}", headers=bearer(token))
        assert theirs.status_code == missing.status_code == 403
        assert theirs.json() == missing.json(), "the refusal is the same, word for word"
        assert _close_code(api, existing, token) == _close_code(api, MISSING, token)
        assert _close_code(api, MISSING, token)[0] == 4403

    # The robot's own tutor drives it; supervisors watch and are told what does not exist.
    assert http.get(f"/api/viewer/{robot}", headers=bearer(driver)).json()["mode"] == "drive"
    assert http.get(f"/api/viewer/{idle}", headers=bearer(supervisor)).json()["mode"] == "watch"
    absent = http.get(f"/api/viewer/{MISSING}", headers=bearer(supervisor))
    assert absent.status_code == 404 and absent.json()["error"]["code"] == "not_found"
    assert _close_code(api, MISSING, supervisor)[0] == 4404
