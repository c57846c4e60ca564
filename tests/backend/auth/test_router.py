"""Browser sessions, CSRF, API tokens and login rate limiting over real HTTP."""

from __future__ import annotations

import datetime as dt

import httpx
import pytest
from sqlalchemy.orm import Session

from backend.auth import service
from tests.factories import PASSWORD, bearer, login, make_user, token_for


def test_login_sets_httponly_samesite_cookie_and_me_works(http: httpx.Client, db: Session) -> None:
    user = make_user(db, "tutor")
    res = http.post("/api/auth/login", json={"username": user.username, "password": PASSWORD})
    assert res.status_code == 200
    cookie_header = ";".join(res.headers.get_list("set-cookie")).lower()
    assert "dfactory_session=" in cookie_header
    assert "httponly" in cookie_header and "samesite=lax" in cookie_header
    me = http.get("/api/auth/me")
    assert me.status_code == 200
    assert me.json()["username"] == user.username
    assert me.json()["roles"] == ["tutor"]


def test_wrong_password_is_401_and_sets_no_cookie(http: httpx.Client, db: Session) -> None:
    user = make_user(db, "tutor")
    res = http.post("/api/auth/login", json={"username": user.username, "password": "nope-nope"})
    assert res.status_code == 401
    assert res.json()["error"]["code"] == "not_authenticated"
    assert "set-cookie" not in res.headers
    assert http.get("/api/auth/me").status_code == 401


def test_cookie_session_needs_csrf_token_on_state_changes(http: httpx.Client, db: Session) -> None:
    user = make_user(db, "tutor")
    csrf = login(http, user.username)
    without = http.post("/api/auth/tokens", json={"name": "laptop"})
    assert without.status_code == 403
    assert "X-CSRF-Token" in without.json()["error"]["message"]
    with_token = http.post(
        "/api/auth/tokens", json={"name": "laptop"}, headers={"X-CSRF-Token": csrf}
    )
    assert with_token.status_code == 201


def test_logout_revokes_the_session(http: httpx.Client, db: Session) -> None:
    user = make_user(db, "labeler")
    csrf = login(http, user.username)
    cookie = http.cookies.get("dfactory_session")
    assert http.post("/api/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    # Replaying the old cookie after logout must not work.
    http.cookies.set("dfactory_session", cookie or "")
    assert http.get("/api/auth/me").status_code == 401


def test_api_token_lifecycle(http: httpx.Client, db: Session) -> None:
    user = make_user(db, "tutor")
    token = token_for(db, user)
    assert http.get("/api/auth/me", headers=bearer(token)).json()["id"] == user.id
    created = http.post("/api/auth/tokens", json={"name": "ci"}, headers=bearer(token)).json()
    assert created["token"].startswith("dft_")
    listed = http.get("/api/auth/tokens", headers=bearer(token)).json()
    assert all("token" not in t for t in listed), "secrets are shown only once"
    revoked = http.delete(f"/api/auth/tokens/{created['id']}", headers=bearer(token))
    assert revoked.status_code == 200 and revoked.json()["revoked_at"] is not None
    assert http.get("/api/auth/me", headers=bearer(created["token"])).status_code == 401


def test_users_cannot_revoke_other_users_tokens(http: httpx.Client, db: Session) -> None:
    alice, bob = make_user(db, "tutor"), make_user(db, "tutor")
    alice_token, bob_token = token_for(db, alice), token_for(db, bob)
    bob_tokens = http.get("/api/auth/tokens", headers=bearer(bob_token)).json()
    res = http.delete(f"/api/auth/tokens/{bob_tokens[0]['id']}", headers=bearer(alice_token))
    assert res.status_code == 404
    assert http.get("/api/auth/me", headers=bearer(bob_token)).status_code == 200


def test_deactivated_user_loses_access(http: httpx.Client, db: Session) -> None:
    admin, tutor = make_user(db, "admin"), make_user(db, "tutor")
    admin_token, tutor_token = token_for(db, admin), token_for(db, tutor)
    res = http.patch(
        f"/api/users/{tutor.id}", json={"is_active": False}, headers=bearer(admin_token)
    )
    assert res.status_code == 200
    assert http.get("/api/auth/me", headers=bearer(tutor_token)).status_code == 401


def test_admin_creates_user_and_bad_input_is_explained(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.post(
        "/api/users",
        json={"username": "newbie", "password": "long-enough-pw", "roles": ["tutor"], "age": 3},
        headers=bearer(token),
    )
    assert res.status_code == 422
    fields = {e["field"] for e in res.json()["error"]["detail"]}
    assert "body.age" in fields, "unknown fields are rejected by name"
    res = http.post(
        "/api/users",
        json={"username": "newbie", "password": "long-enough-pw", "roles": ["pilot"]},
        headers=bearer(token),
    )
    assert res.status_code == 422
    assert "tutor" in str(res.json()["error"]["detail"]), "the valid roles are listed"
    ok = http.post(
        "/api/users",
        json={"username": "newbie", "password": "long-enough-pw", "roles": ["tutor"]},
        headers=bearer(token),
    )
    assert ok.status_code == 201
    dup = http.post(
        "/api/users",
        json={"username": "newbie", "password": "long-enough-pw", "roles": ["tutor"]},
        headers=bearer(token),
    )
    assert dup.status_code == 409
    total = http.get("/api/users", headers=bearer(token)).json()["total"]
    assert total == 2


@pytest.mark.parametrize("attempts", [6])
def test_login_is_rate_limited(http: httpx.Client, db: Session, attempts: int) -> None:
    user = make_user(db, "tutor")
    codes = [
        http.post("/api/auth/login", json={"username": user.username, "password": "x"}).status_code
        for _ in range(attempts)
    ]
    assert codes[:5] == [401] * 5
    assert codes[-1] == 429
    # Even the right password is refused while the window lasts.
    res = http.post("/api/auth/login", json={"username": user.username, "password": PASSWORD})
    assert res.status_code == 429
    assert "retry" in res.json()["error"]["message"]
    assert 1 <= int(res.headers["Retry-After"]) <= 60


def test_token_expiry_is_validated_and_an_expired_token_is_refused(
    http: httpx.Client, db: Session
) -> None:
    user = make_user(db, "tutor")
    token = token_for(db, user)
    week = http.post(
        "/api/auth/tokens", json={"name": "ci", "expires_in_days": 7}, headers=bearer(token)
    )
    assert week.status_code == 201
    expires = dt.datetime.fromisoformat(week.json()["expires_at"])
    assert dt.timedelta(days=6.9) < expires - dt.datetime.now(dt.UTC) <= dt.timedelta(days=7)
    for bad, expected in [
        ({"expires_in_days": 0}, "greater than or equal to 1"),
        ({"expires_at": "2001-01-01T00:00:00Z"}, "in the future"),
        ({"expires_at": "2099-01-01T00:00:00"}, "time zone"),
        ({"expires_at": 4102444800}, "ISO 8601"),
        ({"expires_in_days": 3, "expires_at": "2099-01-01T00:00:00Z"}, "not both"),
    ]:
        res = http.post("/api/auth/tokens", json={"name": "x", **bad}, headers=bearer(token))
        assert res.status_code == 422, bad
        assert expected in str(res.json()["error"]["detail"]), res.json()

    raw, row = service.create_api_token(db, user, "old")
    row.expires_at = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)
    db.commit()
    refused = http.get("/api/auth/me", headers=bearer(raw))
    assert refused.status_code == 401
    assert "token expired" in refused.json()["error"]["message"]


def test_active_tokens_per_user_are_capped(http: httpx.Client, db: Session) -> None:
    user = make_user(db, "tutor")
    token = token_for(db, user)  # 1 of 20
    _, expired = service.create_api_token(db, user, "expired")  # does not count
    expired.expires_at = dt.datetime.now(dt.UTC) - dt.timedelta(days=1)
    db.commit()
    for k in range(19):
        res = http.post("/api/auth/tokens", json={"name": f"t{k}"}, headers=bearer(token))
        assert res.status_code == 201
    over = http.post("/api/auth/tokens", json={"name": "one-too-many"}, headers=bearer(token))
    assert over.status_code == 409
    assert "20 active API tokens" in over.json()["error"]["message"]
    assert over.json()["error"]["detail"] == {"active_tokens": 20, "limit": 20}
    assert http.delete(f"/api/auth/tokens/{res.json()['id']}", headers=bearer(token)).is_success
    again = http.post("/api/auth/tokens", json={"name": "replacement"}, headers=bearer(token))
    assert again.status_code == 201


def test_password_change_needs_the_current_password_and_a_new_one(
    http: httpx.Client, db: Session
) -> None:
    user = make_user(db, "tutor")
    csrf = login(http, user.username)
    headers = {"X-CSRF-Token": csrf}
    short = http.post(
        "/api/auth/password",
        json={"current_password": PASSWORD, "new_password": "short"},
        headers=headers,
    )
    assert short.status_code == 422
    same = http.post(
        "/api/auth/password",
        json={"current_password": PASSWORD, "new_password": PASSWORD},
        headers=headers,
    )
    assert same.status_code == 422 and "current one" in same.json()["error"]["message"]
    no_csrf = http.post(
        "/api/auth/password",
        json={"current_password": PASSWORD, "new_password": "a-new-long-password"},
    )
    assert no_csrf.status_code == 403 and "X-CSRF-Token" in no_csrf.json()["error"]["message"]
    assert http.get("/api/auth/me").status_code == 200
