"""1:1 teleoperation end to end: real Redis, a real shard process, the API over HTTP/WebSocket."""

from __future__ import annotations

import hashlib
import subprocess
import time

import httpx
import numpy as np
import pytest
import redis
from sqlalchemy.orm import Session
from websockets.exceptions import ConnectionClosedError

from sim_fleet.episode_reader import read_episode
from tests.backend.teleop.tutor import Tutor
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


def _tutor(db: Session, api: ApiServer, *roles: str) -> tuple[Tutor, str, int]:
    user = make_user(db, *(roles or ("tutor",)))
    token = token_for(db, user)
    return Tutor(api.url, token), token, user.id


def _wait_listed(http: httpx.Client, token: str, episode_id: str, timeout_s: float = 5.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        res = http.get(f"/api/episodes/{episode_id}", headers=bearer(token))
        if res.status_code == 200 and res.json()["status"] != "recording":
            return res.json()
        time.sleep(0.05)
    raise AssertionError(f"episode {episode_id} not registered within {timeout_s} s")


def test_join_drive_subtask_finish_then_listed_and_downloadable(
    api: ApiServer, http: httpx.Client, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    tutor, token, user_id = _tutor(db, api)
    try:
        tutor.send(type="join", tasks=["pick_place"])
        assigned = tutor.wait_for("assigned")
        assert assigned["task"] == "pick_place" and assigned["subtasks"]
        tutor.send(type="start")
        started = tutor.wait_for("episode", status="started")
        state = tutor.wait_for("state", state="teleop")
        start_pos = np.array(state["ee_pos"][:3])
        goal = start_pos + np.array([0.06, 0.0, 0.06])
        right = state["target_pos"][3:]
        for _ in range(40):
            seq = tutor.command(kind="target", pos=[goal.tolist(), right])
            time.sleep(0.03)
        reflected = tutor.wait_for("state", seq=seq)
        assert np.linalg.norm(np.array(reflected["ee_pos"][:3]) - start_pos) > 0.03
        tutor.send(type="subtask", name="grasp")
        time.sleep(0.1)
        tutor.send(type="finish", outcome="success")
        finished = tutor.wait_for("episode", status="finished")
        assert finished["episode_id"] == started["episode_id"]
    finally:
        tutor.close()
    episode = _wait_listed(http, token, started["episode_id"])
    assert episode["outcome"] == "success" and episode["tutor_id"] == user_id
    assert episode["task"] == "pick_place" and episode["robot_id"] == assigned["robot_id"]
    assert [m["name"] for m in episode["markers"] if m["source"] == "tutor"] == ["grasp"]
    assert episode["summary"]["path_length_m"] > 0.03
    listing = http.get("/api/episodes", params={"task": "pick_place"}, headers=bearer(token))
    assert [e["id"] for e in listing.json()["items"]] == [episode["id"]]
    download = http.get(episode["download_url"], headers=bearer(token))
    assert download.status_code == 200
    assert hashlib.sha256(download.content).hexdigest() == episode["sha256"]
    path = api.server.config.app.state.settings.storage_dir / "dl.mcap"
    path.write_bytes(download.content)
    assert len(read_episode(path).t_s) == episode["frame_count"] > 10


def test_two_tutors_never_share_a_robot_and_the_third_waits(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    tutors = [_tutor(db, api)[0] for _ in range(3)]
    try:
        robots = []
        for tutor in tutors[:2]:  # one after the other, so first come is well defined
            tutor.send(type="join")
            robots.append(tutor.wait_for("assigned")["robot_id"])
        assert sorted(robots) == ["s00-r000", "s00-r001"]
        tutors[2].send(type="join")
        queued = tutors[2].wait_for("queue", status="waiting")
        assert queued["position"] == 1 and queued["estimated_wait_s"] > 0
        # A robot that frees up goes to the waiting tutor.
        tutors[0].send(type="release")
        assert tutors[2].wait_for("assigned")["robot_id"] == robots[0]
    finally:
        for tutor in tutors:
            tutor.close()


def test_a_tutor_without_a_robot_cannot_drive(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    tutor, _, _ = _tutor(db, api)
    try:
        tutor.command(kind="target", pos=[[0.4, 0.2, 1.0], [0.4, -0.2, 1.0]])
        error = tutor.wait_for("error")
        assert error["code"] == "no_robot"
    finally:
        tutor.close()


def test_malformed_and_oversized_messages_get_errors_and_the_socket_stays_open(
    api: ApiServer, db: Session
) -> None:
    tutor, _, _ = _tutor(db, api)
    try:
        tutor.ws.send("not json")
        assert tutor.wait_for("error")["code"] == "invalid_message"
        tutor.send(type="teleport")
        assert "type" in tutor.wait_for("error")["expected"]
        tutor.send(type="command", seq=1, t_client=0, kind="target", pos=[[1, 2], [3, 4]])
        assert "pos" in tutor.wait_for("error")["message"]
        tutor.ws.send('{"type":"command","seq":1,"t_client":0,"kind":"target","gripper":[NaN,1]}')
        assert tutor.wait_for("error")["code"] == "invalid_message"
        tutor.send(type="join", tasks=["x" * 20_000])
        assert tutor.wait_for("error")["code"] == "too_large"
        tutor.send(type="ping", t_client=5)
        assert tutor.wait_for("pong")["t_client"] == 5
    finally:
        tutor.close()


def test_bad_quaternions_binary_frames_and_huge_seqs_are_refused_and_hand_mode_keeps_working(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes]
) -> None:
    tutor, _, _ = _tutor(db, api)
    still, identity = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[1.0, 0, 0, 0], [1.0, 0, 0, 0]]
    try:
        tutor.send(type="join", tasks=["pick_place"])
        tutor.wait_for("assigned")
        tutor.send(type="start")
        home = tutor.wait_for("state", state="teleop")["target_pos"]
        zero = [[0.0, 0.0, 0.0, 0.0], [1.0, 0, 0, 0]]
        tutor.command(kind="hand", hand_pos=still, hand_quat=zero)
        error = tutor.wait_for("error")
        assert error["code"] == "invalid_message" and "hand_quat" in error["message"]
        assert "zero length" in error["message"]
        tutor.ws.send(b"\x93\x01\x02")
        error = tutor.wait_for("error")
        assert error["code"] == "binary_not_supported" and "text frame" in error["expected"]
        tutor.send(type="command", seq=2**64, t_client=0, kind="target", gripper=[1, 1])
        error = tutor.wait_for("error")
        assert error["code"] == "invalid_message" and error["message"].startswith("command.seq")
        # The socket is still open and hand mode starts cleanly from the next valid command.
        # (Latest wins on the bus: the first pose must be applied before the second is sent.)
        tutor.wait_for("state", seq=tutor.command(kind="hand", hand_pos=still, hand_quat=identity))
        moved = [[0.05, 0.0, 0.0], [0.0, 0.0, 0.0]]
        seq = tutor.command(kind="hand", hand_pos=moved, hand_quat=identity)
        state = tutor.wait_for("state", seq=seq)
        assert np.allclose(np.subtract(state["target_pos"], home), [0.05] + [0.0] * 5, atol=1e-4)
        assert state["rejected"] == 0
    finally:
        tutor.close()


def test_socket_requires_credentials_and_the_tutor_role(api: ApiServer, db: Session) -> None:
    ws_url = api.url.replace("http://", "ws://") + "/api/teleop/ws"
    from websockets.sync.client import connect

    with connect(ws_url) as ws, pytest.raises(ConnectionClosedError) as anonymous:
        ws.recv(timeout=5)
    assert anonymous.value.rcvd is not None and anonymous.value.rcvd.code == 4401
    labeler_token = token_for(db, make_user(db, "labeler"))
    headers = bearer(labeler_token)
    with (
        connect(ws_url, additional_headers=headers) as ws,
        pytest.raises(ConnectionClosedError) as wrong,
    ):
        ws.recv(timeout=5)
    assert wrong.value.rcvd is not None and wrong.value.rcvd.code == 4403
    assert "tutor role" in wrong.value.rcvd.reason


def test_path_traversal_on_download_fails(api: ApiServer, http: httpx.Client, db: Session) -> None:
    from backend.episodes.models import Episode
    from backend.fleet.models import Robot, Task

    admin_token = token_for(db, make_user(db, "admin"))
    task = Task(name="evil_task", title="t", subtasks=[], rubric=[])
    db.add_all([Robot(id="s09-r000", shard=9, allowed_tasks=[]), task])
    db.flush()
    db.add(
        Episode(
            id="evil",
            robot_id="s09-r000",
            task_id=task.id,
            file_path="../../../etc/passwd",
            status="finished",
            summary={},
        )
    )
    db.commit()
    assert http.get("/api/episodes/evil/file", headers=bearer(admin_token)).status_code == 404
    for attempt in ("..%2f..%2fetc%2fpasswd", "%2e%2e/%2e%2e/etc/passwd", "../../etc/passwd"):
        res = http.get(f"/api/episodes/{attempt}/file", headers=bearer(admin_token))
        assert res.status_code == 404
        assert "root:" not in res.text


def test_teleop_resumes_after_redis_drops_every_connection(
    api: ApiServer, db: Session, fleet: subprocess.Popen[bytes], redis_client: redis.Redis
) -> None:
    tutor, _, _ = _tutor(db, api)
    try:
        tutor.send(type="join", tasks=["pick_place"])
        tutor.wait_for("assigned")
        tutor.send(type="start")
        state = tutor.wait_for("state", state="teleop")
        # The API's subscriber and command publisher, the shard's command subscription and
        # every pooled connection: all of them reconnect on their own.
        redis_client.client_kill_filter(_type="pubsub")
        redis_client.client_kill_filter(_type="normal")
        deadline = time.monotonic() + 10.0
        while True:
            assert time.monotonic() < deadline, "no state reflected a command after the drop"
            seq = tutor.command(
                kind="target", pos=[state["target_pos"][:3], state["target_pos"][3:]]
            )
            try:
                tutor.wait_for("state", timeout_s=0.2, seq=seq)
                break
            except TimeoutError:
                continue
    finally:
        tutor.close()
