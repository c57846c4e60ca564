"""Tutor sockets end when their credentials end: logout, deactivation, password change,
token revocation and expiry close them (4401) over the real API, Redis and a real shard."""

from __future__ import annotations

import datetime as dt
import subprocess
import time
from typing import Any

import httpx
import orjson
import pytest
import redis
from sqlalchemy.orm import Session
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from backend.auth import service
from backend.teleop import lifetime
from sim_fleet import bus
from tests.backend.teleop.tutor import Tutor
from tests.factories import PASSWORD, bearer, login, make_user, token_for
from tests.services import ApiServer

CLOSE_WITHIN_S = 2.0


class CookieTutor(Tutor):
    """A tutor socket opened with a browser session's cookie, as the teleop page opens it."""

    def __init__(self, api_url: str, cookie: str) -> None:
        ws_url = api_url.replace("http://", "ws://") + "/api/teleop/ws"
        self.ws = connect(
            ws_url, additional_headers={"Cookie": f"dfactory_session={cookie}"}, open_timeout=10
        )
        self.seq = 0
        self.last_state = None


def _browser(api: ApiServer, username: str, password: str = PASSWORD) -> tuple[httpx.Client, str]:
    """A signed-in browser: the client (with its cookies) and its CSRF token."""
    client = httpx.Client(base_url=api.url, timeout=10)
    return client, login(client, username, password)


def _cookie(client: httpx.Client) -> str:
    value = client.cookies.get("dfactory_session")
    assert value is not None
    return value


def _alive(tutor: Tutor) -> None:
    tutor.send(type="ping", t_client=1)
    assert tutor.wait_for("pong", timeout_s=5)["t_client"] == 1


def _closed_within(tutor: Tutor, timeout_s: float = CLOSE_WITHIN_S) -> tuple[int, str, float]:
    """Wait for the server to close the socket; returns (code, reason, seconds waited)."""
    start = time.monotonic()
    with pytest.raises(ConnectionClosed):
        while True:
            remaining = start + timeout_s - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"the socket was still open after {timeout_s} s")
            tutor.ws.recv(timeout=remaining)
    waited = time.monotonic() - start
    rcvd = tutor.ws.close_code, tutor.ws.close_reason or ""
    assert rcvd[0] is not None
    return rcvd[0], rcvd[1], waited


def _commands(pubsub: redis.client.PubSub, settle_s: float = 0.3) -> list[dict[str, Any]]:
    """Commands published to the robot since the last call."""
    seen, deadline = [], time.monotonic() + settle_s
    while (remaining := deadline - time.monotonic()) > 0:
        message = pubsub.get_message(timeout=remaining)
        if message is not None and message["type"] == "message":
            seen.append(bus.unpack(message["data"]))
    return seen


def test_logout_closes_the_open_socket_and_its_commands_stop_reaching_the_robot(
    api: ApiServer, db: Session, redis_client: redis.Redis, fleet: subprocess.Popen[bytes]
) -> None:
    user = make_user(db, "tutor")
    browser, csrf = _browser(api, user.username)
    cookie = _cookie(browser)
    tutor = CookieTutor(api.url, cookie)
    pubsub = redis_client.pubsub()
    try:
        tutor.send(type="join")
        robot = tutor.wait_for("assigned")["robot_id"]
        pubsub.subscribe(bus.cmd_channel(robot))
        pubsub.get_message(timeout=1)  # the subscription's confirmation
        still = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        seq = tutor.command(kind="delta", dpos=still)
        assert [c["seq"] for c in _commands(pubsub)] == [seq], "the robot got the command"

        assert browser.post("/api/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
        code, reason, _ = _closed_within(tutor)
        assert code == 4401 and "logged out" in reason
        with pytest.raises(ConnectionClosed):
            tutor.command(kind="delta", dpos=still)
        assert _commands(pubsub) == [], "nothing reached the robot after the logout"
        # The logged-out cookie cannot open a new socket either.
        again = CookieTutor(api.url, cookie)
        assert _closed_within(again, 5)[0] == 4401
    finally:
        pubsub.close()
        tutor.close()
        browser.close()


def test_deactivation_closes_every_socket_and_reactivation_revives_nothing(
    api: ApiServer, http: httpx.Client, db: Session
) -> None:
    admin_token = token_for(db, make_user(db, "admin"))
    user = make_user(db, "tutor")
    token = token_for(db, user)
    browser, _ = _browser(api, user.username)
    cookie = _cookie(browser)
    by_token, by_cookie = Tutor(api.url, token), CookieTutor(api.url, cookie)
    try:
        _alive(by_token)
        _alive(by_cookie)
        off = http.patch(
            f"/api/users/{user.id}", json={"is_active": False}, headers=bearer(admin_token)
        )
        assert off.status_code == 200
        for tutor in (by_token, by_cookie):
            code, reason, _ = _closed_within(tutor)
            assert code == 4401 and "deactivated" in reason

        on = http.patch(
            f"/api/users/{user.id}", json={"is_active": True}, headers=bearer(admin_token)
        )
        assert on.status_code == 200 and on.json()["is_active"] is True
        assert http.get("/api/auth/me", headers=bearer(token)).status_code == 401
        assert browser.get("/api/auth/me").status_code == 401, "the old session stays revoked"
        assert _closed_within(Tutor(api.url, token), 5)[0] == 4401
        listed = http.get(f"/api/users/{user.id}/tokens", headers=bearer(admin_token)).json()
        assert all(t["revoked_at"] is not None for t in listed)
        # The user signs in afresh with their password.
        assert httpx.post(
            f"{api.url}/api/auth/login", json={"username": user.username, "password": PASSWORD}
        ).is_success
    finally:
        by_token.close()
        by_cookie.close()
        browser.close()


def test_password_change_keeps_this_session_and_closes_the_others(
    api: ApiServer, http: httpx.Client, db: Session
) -> None:
    user = make_user(db, "tutor")
    token = token_for(db, user)
    here, csrf = _browser(api, user.username)
    elsewhere, _ = _browser(api, user.username)
    on_here = CookieTutor(api.url, _cookie(here))
    on_elsewhere = CookieTutor(api.url, _cookie(elsewhere))
    by_token = Tutor(api.url, token)
    try:
        wrong = here.post(
            "/api/auth/password",
            json={"current_password": "not-my-password", "new_password": "a-new-long-password"},
            headers={"X-CSRF-Token": csrf},
        )
        assert wrong.status_code == 403 and "current password" in wrong.json()["error"]["message"]
        for tutor in (on_here, on_elsewhere, by_token):
            _alive(tutor)  # nothing changed
        assert http.get("/api/auth/me", headers=bearer(token)).status_code == 200

        changed = here.post(
            "/api/auth/password",
            json={"current_password": PASSWORD, "new_password": "a-new-long-password"},
            headers={"X-CSRF-Token": csrf},
        )
        assert changed.status_code == 200
        assert changed.json() == {"revoked_sessions": 1, "revoked_tokens": 1}
        for tutor in (on_elsewhere, by_token):
            code, reason, _ = _closed_within(tutor)
            assert code == 4401 and "password was changed" in reason
        _alive(on_here)
        assert here.get("/api/auth/me").status_code == 200
        assert elsewhere.get("/api/auth/me").status_code == 401
        assert http.get("/api/auth/me", headers=bearer(token)).status_code == 401
        # (Password checks share the login limit: 5 per username in the test settings.)
        new = {"username": user.username, "password": "a-new-long-password"}
        assert http.post("/api/auth/login", json=new).status_code == 200
    finally:
        for tutor in (on_here, on_elsewhere, by_token):
            tutor.close()
        here.close()
        elsewhere.close()


def test_revoking_or_expiring_a_token_closes_its_socket_only(
    api: ApiServer, http: httpx.Client, db: Session
) -> None:
    user = make_user(db, "tutor")
    token = token_for(db, user)
    soon = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=2)
    short = http.post(
        "/api/auth/tokens",
        json={"name": "short", "expires_at": soon.isoformat()},
        headers=bearer(token),
    ).json()
    spare = http.post("/api/auth/tokens", json={"name": "spare"}, headers=bearer(token)).json()
    kept, expiring, revoked = (
        Tutor(api.url, token),
        Tutor(api.url, short["token"]),
        Tutor(api.url, spare["token"]),
    )
    try:
        for tutor in (kept, expiring, revoked):
            _alive(tutor)
        assert http.delete(f"/api/auth/tokens/{spare['id']}", headers=bearer(token)).is_success
        code, reason, _ = _closed_within(revoked)
        assert code == 4401 and "revoked" in reason

        code, reason, _ = _closed_within(expiring, timeout_s=2 + CLOSE_WITHIN_S)
        assert code == 4401 and "expired" in reason
        refused = http.get("/api/auth/me", headers=bearer(short["token"]))
        assert refused.status_code == 401
        assert "token expired" in refused.json()["error"]["message"]
        _alive(kept)
    finally:
        for tutor in (kept, expiring, revoked):
            tutor.close()


def test_a_revocation_is_one_message_on_the_users_credential_channel(
    api: ApiServer, db: Session, redis_client: redis.Redis
) -> None:
    """Every API replica subscribes to it; this is what another replica would receive."""
    user = make_user(db, "tutor")
    browser, csrf = _browser(api, user.username)
    pubsub = redis_client.pubsub()
    try:
        pubsub.subscribe(f"user:{user.id}:credentials")
        pubsub.get_message(timeout=1)
        assert browser.post("/api/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
        message = pubsub.get_message(timeout=2)
        assert message is not None and message["type"] == "message"
        body = orjson.loads(message["data"])
        assert body["type"] == "revoked" and isinstance(body["session_id"], int)
    finally:
        pubsub.close()
        browser.close()


def test_a_revocation_whose_message_was_lost_still_closes_the_socket(
    api: ApiServer, db: Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Redis may drop the message (a reconnect); the socket's own re-check closes it."""
    monkeypatch.setattr(lifetime, "RECHECK_S", 0.5)
    user = make_user(db, "tutor")
    raw, row = service.create_api_token(db, user, "script")
    db.commit()
    tutor = Tutor(api.url, raw)
    try:
        _alive(tutor)
        service.revoke_api_token(db, row.id, actor=user)  # no message published
        db.commit()
        code, reason, _ = _closed_within(tutor)
        assert code == 4401 and "revoked" in reason
    finally:
        tutor.close()
