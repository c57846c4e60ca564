"""The relayed 3D view ends with the tutor's turn and with the viewer's credentials."""

from __future__ import annotations

import subprocess
import time

import httpx
from sqlalchemy.orm import Session

from tests.backend.teleop.tutor import Tutor
from tests.backend.viewer.hand import ViewerHand
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


def _closed(hand: ViewerHand, timeout_s: float = 2.0) -> tuple[int, str]:
    deadline = time.monotonic() + timeout_s
    while hand.closed is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert hand.closed is not None, f"the view was still open after {timeout_s} s"
    return hand.closed


def test_a_driving_view_closes_on_release_and_a_watching_view_on_token_revocation(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    fleet: subprocess.Popen[bytes],
    viewer: str,
) -> None:
    tutor_token = token_for(db, make_user(db, "tutor"))
    supervisor_token = token_for(db, make_user(db, "supervisor"))
    tutor = Tutor(api.url, tutor_token)
    try:
        tutor.send(type="join")
        robot = tutor.wait_for("assigned")["robot_id"]
        url = api.url.replace("http://", "ws://") + f"/viewer/{robot}"
        driver = ViewerHand(url, tutor_token)
        watcher = ViewerHand(url, supervisor_token)
        try:
            driver.wait_gizmo("/target/right")
            tutor.send(type="release")
            tutor.wait_for("released")
            code, reason = _closed(driver)
            assert code == 4403 and "released" in reason
            time.sleep(0.3)
            assert watcher.closed is None, "watching does not depend on the tutor's turn"

            tokens = http.get("/api/auth/tokens", headers=bearer(supervisor_token)).json()
            revoked = http.delete(
                f"/api/auth/tokens/{tokens[0]['id']}", headers=bearer(supervisor_token)
            )
            assert revoked.status_code == 200
            code, reason = _closed(watcher)
            assert code == 4401 and "revoked" in reason
        finally:
            driver.close()
            watcher.close()
    finally:
        tutor.close()
