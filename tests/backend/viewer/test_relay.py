"""The 3D view end to end: the API's access rules and relay, a real viewer, a real shard."""

from __future__ import annotations

import subprocess
import time

import httpx
from sqlalchemy.orm import Session

from tests.backend.teleop.tutor import Tutor
from tests.backend.viewer.hand import ViewerHand
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


def _socket_url(api: ApiServer, robot_id: str) -> str:
    return api.url.replace("http://", "ws://") + f"/viewer/{robot_id}"


def _refusal(url: str, token: str | None) -> tuple[int, str]:
    hand = ViewerHand(url, token)
    deadline = time.monotonic() + 10
    while hand.closed is None and time.monotonic() < deadline:
        time.sleep(0.02)
    hand.close()
    assert hand.closed is not None, "the connection stayed open"
    return hand.closed


def test_only_the_assigned_tutor_drives_and_supervisors_watch(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    fleet: subprocess.Popen[bytes],
    viewer: str,
) -> None:
    tutor_token = token_for(db, make_user(db, "tutor"))
    other_token = token_for(db, make_user(db, "tutor"))
    supervisor_token = token_for(db, make_user(db, "supervisor"))
    labeler_token = token_for(db, make_user(db, "labeler"))
    tutor = Tutor(api.url, tutor_token)
    try:
        tutor.send(type="join")
        robot = tutor.wait_for("assigned")["robot_id"]
        access = http.get(f"/api/viewer/{robot}", headers=bearer(tutor_token)).json()
        assert access["mode"] == "drive" and access["viewer_online"]
        assert access["client_path"] == f"/viewer/{robot}/"
        watch = http.get(f"/api/viewer/{robot}", headers=bearer(supervisor_token))
        assert watch.json()["mode"] == "watch"
        assert http.get(f"/api/viewer/{robot}", headers=bearer(other_token)).status_code == 403
        assert http.get("/api/viewer/s09-r999", headers=bearer(supervisor_token)).status_code == 404
        page = http.get(f"/viewer/{robot}/", headers=bearer(supervisor_token))
        assert page.status_code == 200 and "Viser" in page.text
        assert http.get(f"/viewer/{robot}/").status_code == 401
        probe = http.get("/viewer/<script>x</script>/", headers=bearer(supervisor_token))
        assert probe.status_code == 404 and "<script>" not in probe.text

        url = _socket_url(api, robot)
        assert _refusal(url, None)[0] == 4401
        assert _refusal(url, other_token)[0] == 4403
        assert _refusal(url, labeler_token)[0] == 4403
        # The viewer's own port is useless without a ticket the API signed: test_gate.py.

        tutor.send(type="start")
        state = tutor.wait_for("state", state="teleop")
        watcher = ViewerHand(url, supervisor_token)
        driver = ViewerHand(url, tutor_token)
        try:
            stop = time.monotonic() + 3.0
            k = 0
            while time.monotonic() < stop:
                k += 1
                dz = 0.002 if (k // 40) % 2 == 0 else -0.002
                tutor.command(kind="delta", dpos=[[0.0, 0.0, dz], [0.0, 0.0, 0.0]])
                time.sleep(0.02)
            moves = [t for t in watcher.moves if t > stop - 2.0]
            rate_hz = (len(moves) - 1) / (moves[-1] - moves[0])
            assert rate_hz >= 30, f"the supervisor's view ran at {rate_hz:.1f} Hz"
            assert "/ghost" in watcher.names and "/target/left" not in watcher.gizmos

            # The driver drags the right gizmo: the viewer relays the poses to the tutor's
            # socket (their page turns them into commands), never to anyone else.
            right = state["target_pos"][3:]
            goal = (right[0], right[1] + 0.05, right[2])
            wxyz = tuple(state["target_quat"][4:])
            driver.drag("/target/right", tuple(right), goal, wxyz, seconds=0.3)  # type: ignore[arg-type]
            relayed = tutor.wait_for("viewer_target", phase="end")
            assert relayed["robot_id"] == robot and relayed["arm"] == 1
            assert abs(relayed["pos"][1] - goal[1]) < 1e-6
        finally:
            watcher.close()
            driver.close()
    finally:
        tutor.close()
