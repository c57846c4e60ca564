"""Bad input gets a JSON error naming the field and the expected form, and changes nothing."""

from __future__ import annotations

import contextlib
import json
import select
import socket
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis
from sqlalchemy import select as sql_select
from sqlalchemy.orm import Session

from backend import migrate
from backend.auth.models import ApiToken, User
from backend.config import Settings
from backend.db import make_engine, make_session_factory
from backend.fleet.models import Robot
from backend.fleet.service import ensure_robot
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


def test_unknown_json_fields_are_refused(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "tutor"))
    res = http.post("/api/auth/tokens", json={"name": "x", "colour": "red"}, headers=bearer(token))
    assert res.status_code == 422
    body = res.json()["error"]
    assert body["code"] == "invalid_input"
    assert body["detail"][0]["field"] == "body.colour"
    assert len(http.get("/api/auth/tokens", headers=bearer(token)).json()) == 1


def test_wrong_type_names_field_and_expected_form(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.get("/api/users?limit=many", headers=bearer(token))
    assert res.status_code == 422
    detail = res.json()["error"]["detail"][0]
    assert detail["field"] == "query.limit"
    assert "integer" in detail["message"]


def test_openapi_docs_are_served(http: httpx.Client) -> None:
    assert http.get("/docs").status_code == 200
    spec = http.get("/openapi.json").json()
    assert "/api/health" in spec["paths"]


# ----------------------------------------------------------------- bounded ids (no 500)

BEYOND_64_BITS = 2**70  # 1180591620717411303424: SQLite's driver raises OverflowError


@pytest.mark.parametrize(
    ("method", "url", "body", "field"),
    [
        ("GET", f"/api/users?offset={BEYOND_64_BITS}", None, "query.offset"),
        ("GET", f"/api/episodes?tutor_id={BEYOND_64_BITS}", None, "query.tutor_id"),
        ("GET", f"/api/users/{BEYOND_64_BITS}", None, "path.user_id"),
        ("DELETE", f"/api/auth/tokens/{BEYOND_64_BITS}", None, "path.token_id"),
        ("POST", "/api/auth/tokens", {"name": "x", "user_id": BEYOND_64_BITS}, "body.user_id"),
    ],
)
def test_ids_beyond_64_bits_are_refused(
    http: httpx.Client, db: Session, method: str, url: str, body: Any, field: str
) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.request(method, url, json=body, headers=bearer(token))
    assert res.status_code == 422, res.text
    detail = res.json()["error"]["detail"][0]
    assert detail["field"] == field
    assert str(2**63 - 1) in detail["message"]
    tokens = http.get("/api/auth/tokens", headers=bearer(token)).json()
    assert [t["revoked_at"] for t in tokens] == [None]


def test_job_params_with_an_id_beyond_64_bits_are_refused(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    params = {"task": "pick_place", "tutor_id": BEYOND_64_BITS}
    res = http.post(
        "/api/jobs",
        json={"kind": "velocity_normalization", "params": params},
        headers=bearer(token),
    )
    assert res.status_code == 422, res.text
    assert http.get("/api/jobs", headers=bearer(token)).json()["total"] == 0


def test_ints_do_not_take_fractions(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.post("/api/auth/tokens", json={"name": "x", "user_id": 1.5}, headers=bearer(token))
    assert res.status_code == 422
    assert res.json()["error"]["detail"][0]["field"] == "body.user_id"


def test_non_finite_numbers_are_refused(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.post(
        "/api/episodes/any/trim",
        content=b'{"start_s": 0, "end_s": Infinity}',
        headers={**bearer(token), "Content-Type": "application/json"},
    )
    assert res.status_code == 422
    assert res.json()["error"]["detail"][0]["field"] == "body.end_s"


# ----------------------------------------------------------------- strict flags and dates


def test_flags_take_only_booleans(http: httpx.Client, db: Session) -> None:
    admin = token_for(db, make_user(db, "admin"))
    user = make_user(db, "tutor")
    ensure_robot(db, "s00-r000", 0)
    db.commit()
    for url, body in (
        (f"/api/users/{user.id}", {"is_active": 0}),
        (f"/api/users/{user.id}", {"is_active": "false"}),
        ("/api/robots/s00-r000", {"maintenance": 0}),
    ):
        res = http.patch(url, json=body, headers=bearer(admin))
        assert res.status_code == 422, (url, body, res.text)
        detail = res.json()["error"]["detail"][0]
        assert detail["field"] == f"body.{next(iter(body))}"
        assert "boolean" in detail["message"]
    db.expire_all()
    assert db.get(User, user.id).is_active is True  # type: ignore[union-attr]
    assert db.get(Robot, "s00-r000").maintenance is False  # type: ignore[union-attr]
    res = http.patch(f"/api/users/{user.id}", json={"is_active": False}, headers=bearer(admin))
    assert res.status_code == 200 and res.json()["is_active"] is False


def test_query_dates_take_only_iso_8601(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.get("/api/episodes?started_before=0.5", headers=bearer(token))
    assert res.status_code == 422
    detail = res.json()["error"]["detail"][0]
    assert detail["field"] == "query.started_before"
    assert "ISO 8601" in detail["message"] and "'0.5'" in detail["message"]
    ok = http.get("/api/episodes?started_before=2024-05-01T12:00:00Z", headers=bearer(token))
    assert ok.status_code == 200


# ----------------------------------------------------------------- request body size limit


def _raw_request(api: ApiServer, head: str) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", api.port), timeout=10)
    sock.sendall(head.replace("\n", "\r\n").encode())
    return sock


def _read_response(sock: socket.socket) -> tuple[int, dict[str, Any]]:
    """The status and JSON body the server sent before it closed the connection."""
    data = b""
    with contextlib.suppress(ConnectionResetError):  # the unread rest of the upload
        while chunk := sock.recv(65536):
            data += chunk
    sock.close()
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body)


def test_declared_oversized_body_is_refused_unread(api: ApiServer, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    sock = _raw_request(
        api,
        "POST /api/auth/tokens HTTP/1.1\nHost: test\n"
        f"Authorization: Bearer {token}\nContent-Type: application/json\n"
        f"Content-Length: {64 * 1024 * 1024}\n\n",
    )
    sock.sendall(b'{"name": "' + b"x" * 1024)  # 1 KiB of the 64 MiB announced
    status, body = _read_response(sock)
    assert status == 413
    assert body["error"]["code"] == "too_large"
    assert body["error"]["detail"] == {"max_bytes": 1024 * 1024}
    assert len(_tokens(db)) == 1


def test_streamed_oversized_body_is_refused_past_the_limit(api: ApiServer, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    sock = _raw_request(
        api,
        "POST /api/auth/tokens HTTP/1.1\nHost: test\n"
        f"Authorization: Bearer {token}\nContent-Type: application/json\n"
        "Transfer-Encoding: chunked\n\n",
    )
    chunk = b" " * 65536
    for _ in range(64):  # up to 4 MiB, never the final chunk: the body never ends
        if select.select([sock], [], [], 0.01)[0]:
            break  # the server has answered
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            sock.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
    status, body = _read_response(sock)
    assert status == 413
    assert body["error"]["code"] == "too_large"
    assert len(_tokens(db)) == 1


def test_small_bodies_pass_the_limit(http: httpx.Client, db: Session) -> None:
    token = token_for(db, make_user(db, "admin"))
    res = http.post("/api/auth/tokens", json={"name": "n" * 100}, headers=bearer(token))
    assert res.status_code == 201


def _tokens(db: Session) -> list[ApiToken]:
    db.expire_all()
    return list(db.scalars(sql_select(ApiToken)))


# ----------------------------------------------------------------- router errors


def test_wrong_method_lists_every_method_of_the_path(http: httpx.Client) -> None:
    res = http.request("OPTIONS", "/api/users")
    assert res.status_code == 405
    assert res.headers["allow"] == "GET, POST"
    assert res.json()["error"]["code"] == "method_not_allowed"
    assert http.put("/api/users/1").headers["allow"] == "GET, PATCH"


def test_unknown_path_answers_in_the_error_format(http: httpx.Client) -> None:
    res = http.get("/api/no-such-thing")
    assert res.status_code == 404
    assert res.json()["error"]["code"] == "not_found"


# ----------------------------------------------------------------- values PostgreSQL refuses


@pytest.mark.postgres
@pytest.mark.parametrize("any_database_url", ["postgresql"], indirect=True)
def test_nul_characters_are_refused_on_postgresql(
    any_database_url: str, redis_url: str, redis_client: redis.Redis, tmp_path: Path
) -> None:
    migrate.upgrade(any_database_url)
    engine = make_engine(any_database_url)
    db = make_session_factory(engine)()
    token = token_for(db, make_user(db, "admin"))
    settings = Settings(
        environment="test",
        database_url=any_database_url,
        redis_url=redis_url,
        storage_dir=tmp_path / "storage",
    )
    user = {"username": "nul", "password": "p" * 8, "roles": ["tutor"], "display_name": "a\0b"}
    try:
        with ApiServer(settings) as api, httpx.Client(base_url=api.url) as http:
            for res in (
                http.get("/api/tasks/a%00b", headers=bearer(token)),
                http.post("/api/users", json=user, headers=bearer(token)),
            ):
                assert res.status_code == 422, res.text
                assert "NUL" in res.json()["error"]["message"]
            assert http.get("/api/users", headers=bearer(token)).json()["total"] == 1
    finally:
        db.close()
        engine.dispose()
