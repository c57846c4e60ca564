"""Supervision on a real fleet: alerts, takeover, driving, hand-back, the recorded correction."""

from __future__ import annotations

import json
import subprocess
import threading
import time
from collections.abc import Callable
from typing import Any

import httpx
import redis
from sqlalchemy.orm import Session

from backend.config import Settings
from sim_fleet import bus
from sim_fleet.episode_reader import read_episode
from sim_fleet.pilot import deployments
from tests.backend.teleop.tutor import Tutor
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.sim_fleet.pilot.test_pilot import _expert_policy, _file_path, _robots, _wait


def _raise_alarm(client: redis.Redis, robot_id: str, episode_id: str, **fields: Any) -> None:
    """A ``needs_help`` event as the shard's detectors emit it."""
    body = {"reason": "no_progress", "detail": {}, "urgency": 0.5, "t_s": 3.0, **fields}
    client.xadd(
        bus.EVENTS_STREAM,
        bus.encode_event(  # type: ignore[arg-type]
            "needs_help", robot_id=robot_id, episode_id=episode_id, at=time.time(), **body
        ),
    )


def test_alerts_are_listed_most_urgent_then_oldest_first(
    api: ApiServer, http: httpx.Client, db: Session, redis_client: redis.Redis
) -> None:
    supervisor = bearer(token_for(db, make_user(db, "supervisor")))
    tutor = bearer(token_for(db, make_user(db, "tutor")))
    _raise_alarm(redis_client, "r00-00", "e-old", urgency=0.5)
    _raise_alarm(redis_client, "r00-01", "e-urgent", reason="object_dropped", urgency=0.9)
    _raise_alarm(redis_client, "r00-00", "e-new", urgency=0.5)
    _raise_alarm(redis_client, "r00-00", "e-old", urgency=0.5)  # re-delivered: one alert
    listed = _wait(
        "three alerts",
        lambda: (
            r.json()["items"]
            if len((r := http.get("/api/alerts", headers=supervisor)).json()["items"]) == 3
            else None
        ),
        timeout_s=20,
    )
    assert [a["episode_id"] for a in listed] == ["e-urgent", "e-old", "e-new"]
    assert listed[0]["reason"] == "object_dropped" and listed[0]["resolved_at"] is None
    assert http.get("/api/alerts", headers=tutor).status_code == 403
    # An episode that ends resolves its alert.
    redis_client.xadd(
        bus.EVENTS_STREAM,
        bus.encode_event(  # type: ignore[arg-type]
            "episode_finished",
            episode_id="e-urgent",
            robot_id="r00-01",
            task="pick_place",
            outcome="failure",
            ended_at=time.time(),
        ),
    )
    _wait(
        "the ended episode's alert resolved",
        lambda: (
            [a["episode_id"] for a in http.get("/api/alerts", headers=supervisor).json()["items"]]
            == ["e-old", "e-new"]
        ),
        timeout_s=20,
    )
    every = http.get("/api/alerts", params={"open": "false"}, headers=supervisor).json()["items"]
    assert {a["resolution"] for a in every} == {None, "episode ended"}


def _latest_state(tutor: Tutor) -> dict[str, Any]:
    """The newest state on the socket: the ones queued meanwhile are read past."""
    state = tutor.wait_for("state", timeout_s=5)
    while True:
        try:
            message = json.loads(tutor.ws.recv(timeout=0))
        except TimeoutError:
            return state
        if message["type"] == "state":
            state = message


def test_a_supervisor_takes_over_drives_and_hands_back(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    settings: Settings,
    redis_client: redis.Redis,
    fleet: subprocess.Popen[bytes],
    start_pilot: Callable[[], subprocess.Popen[bytes]],
) -> None:
    first, second = make_user(db, "supervisor"), make_user(db, "supervisor")
    a, b = token_for(db, first), token_for(db, second)
    policy_id = _expert_policy(settings)
    res = http.post(f"/api/policies/{policy_id}/deploy", json={"count": 2}, headers=bearer(a))
    assert res.status_code == 200, res.text
    start_pilot()
    robot = sorted(_robots(redis_client))[0]
    _wait(
        "the runner driving the robot",
        lambda: _robots(redis_client)[robot].state == "policy",
        timeout_s=60,
    )
    episode_id = _robots(redis_client)[robot].extra["episode_id"]
    _raise_alarm(redis_client, robot, episode_id, reason="arms_stuck", urgency=0.7)
    alert = _wait(
        "the alert",
        lambda: next(iter(http.get("/api/alerts", headers=bearer(a)).json()["items"]), None),
        timeout_s=20,
    )

    socket = Tutor(api.url, a)
    # Two supervisors at the same instant: one gets the robot, the other a 409.
    replies: dict[str, httpx.Response] = {}

    def take(name: str, token: str, body: dict[str, Any]) -> None:
        with httpx.Client(base_url=api.url, timeout=30) as client:
            replies[name] = client.post(
                f"/api/robots/{robot}/takeover", json=body, headers=bearer(token)
            )

    threads = [
        threading.Thread(target=take, args=("a", a, {"alarm_id": alert["id"]})),
        threading.Thread(target=take, args=("b", b, {"reason": "looks wrong"})),
    ]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    codes = sorted(r.status_code for r in replies.values())
    assert codes == [200, 409], {k: r.text for k, r in replies.items()}
    if replies["a"].status_code != 200:  # the other one won: hand it to the first supervisor
        assert (
            http.post(
                f"/api/robots/{robot}/handback", json={"action": "resume"}, headers=bearer(b)
            ).status_code
            == 200
        )
        _wait("resumed", lambda: _robots(redis_client)[robot].state == "policy", timeout_s=30)
        replies["a"] = http.post(
            f"/api/robots/{robot}/takeover", json={"alarm_id": alert["id"]}, headers=bearer(a)
        )
        assert replies["a"].status_code == 200, replies["a"].text
        started = time.perf_counter()
    taken = replies["a"].json()
    assert taken["robot_id"] == robot and taken["episode_id"] == episode_id
    # The second supervisor cannot hand back what they do not hold.
    assert (
        http.post(
            f"/api/robots/{robot}/handback", json={"action": "resume"}, headers=bearer(b)
        ).status_code
        == 403
    )

    # The supervisor's socket gets the robot; their commands drive it, the runner's stop.
    socket.wait_for("assigned", timeout_s=10, robot_id=robot, session=taken["session_id"])
    seq = socket.command(kind="delta", dpos=[[0.0, 0.0, 0.02], [0.0, 0.0, 0.0]])
    applied = False
    deadline = time.monotonic() + 10
    while not applied and time.monotonic() < deadline:
        state = socket.wait_for("state", timeout_s=5)
        applied = state["seq"] >= seq and state["state"] == "teleop"
        if not applied:
            seq = socket.command(kind="delta", dpos=[[0.0, 0.0, 0.001], [0.0, 0.0, 0.0]])
    assert applied, "the supervisor's command was never applied"
    print(f"takeover to first applied command: {(time.perf_counter() - started) * 1e3:.0f} ms")
    assert deployments.read_all(redis_client)[robot].paused_by == first.id
    # The runner has stopped commanding the robot: the shard refuses nothing more.
    time.sleep(1.5)  # past the runner's next renewal
    rejected = _latest_state(socket)["rejected"]
    time.sleep(1.0)
    assert _latest_state(socket)["rejected"] == rejected
    assert http.get("/api/alerts", headers=bearer(a)).json()["items"] == []
    # Nor can they take it over while it is held.
    assert http.post(f"/api/robots/{robot}/takeover", json={}, headers=bearer(b)).status_code == 409

    res = http.post(f"/api/robots/{robot}/handback", json={"action": "resume"}, headers=bearer(a))
    assert res.status_code == 200, res.text
    socket.wait_for("released", timeout_s=10)
    _wait(
        "the runner driving again",
        lambda: _robots(redis_client)[robot].state == "policy",
        timeout_s=30,
    )
    assert deployments.read_all(redis_client)[robot].paused_by is None

    # A second takeover on the same episode ends it: recorded as supervised, with both
    # interventions in the file and in the registry.
    again = http.post(f"/api/robots/{robot}/takeover", json={}, headers=bearer(a))
    if again.status_code == 409:  # the first episode ended meanwhile: take over the next
        _wait(
            "a policy episode", lambda: _robots(redis_client)[robot].state == "policy", timeout_s=30
        )
        again = http.post(f"/api/robots/{robot}/takeover", json={}, headers=bearer(a))
    assert again.status_code == 200, again.text
    ended_episode = again.json()["episode_id"]
    res = http.post(
        f"/api/robots/{robot}/handback",
        json={"action": "end", "outcome": "failure"},
        headers=bearer(a),
    )
    assert res.status_code == 200, res.text
    assert res.json()["action"] == "end"

    def registered() -> dict[str, Any] | None:
        body = http.get(f"/api/episodes/{ended_episode}", headers=bearer(a)).json()
        return body if body.get("status") == "failed" else None

    episode = _wait("the ended episode registered", registered, timeout_s=30)
    assert episode["mode"] == "supervised"
    assert episode["policy_id"] == policy_id
    data = read_episode(settings.storage_dir / _file_path(db, ended_episode))
    phases = [e.data["phase"] for e in data.events_of("intervention")]
    assert phases[-2:] == ["start", "end"]
    # Frames from the takeover on carry the intervention flag; those before it do not.
    start_t = data.events_of("intervention")[-2].t_s
    assert data.intervention[data.t_s >= start_t].all()
    assert not data.intervention[data.t_s < data.events_of("intervention")[0].t_s].any()
    interventions = _wait(
        "the intervention rows with their episode times",
        lambda: (
            rows
            if (
                rows := http.get(
                    "/api/interventions", params={"robot_id": robot}, headers=bearer(a)
                ).json()["items"]
            )
            and all(r["end_t_s"] is not None for r in rows)
            else None
        ),
        timeout_s=20,
    )
    last = interventions[0]
    assert last["episode_id"] == ended_episode and last["supervisor_id"] == first.id
    assert last["start_t_s"] <= last["end_t_s"]
    assert alert["id"] in [r["alarm_id"] for r in interventions]
    # The next episode runs the policy again.
    _wait(
        "the next policy episode",
        lambda: (
            _robots(redis_client)[robot].extra.get("episode_id") not in (None, ended_episode)
            and _robots(redis_client)[robot].state == "policy"
        ),
        timeout_s=30,
    )
    socket.close()
