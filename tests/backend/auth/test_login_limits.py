"""Login abuse over real HTTP: limits per address and per username, forwarded headers only
from trusted proxies, and password hashing that cannot starve other requests."""

from __future__ import annotations

import secrets
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import redis
from sqlalchemy.orm import Session

from backend.config import Settings
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer


@pytest.fixture()
def server_with(settings: Settings, redis_client: redis.Redis) -> Iterator[Any]:
    """Start the API with some settings changed: ``server_with(login_…=…)``."""
    servers: list[ApiServer] = []

    def start(**changes: Any) -> ApiServer:
        server = ApiServer(settings.model_copy(update=changes)).__enter__()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.__exit__(None, None, None)


def _attempt(client: httpx.Client, headers: dict[str, str] | None = None) -> httpx.Response:
    """A login with a random username (no such user) and a wrong password."""
    body = {"username": f"nobody-{secrets.token_hex(4)}", "password": "guess"}
    return client.post("/api/auth/login", json=body, headers=headers)


def test_many_usernames_from_one_address_are_limited(server_with: Any) -> None:
    server = server_with(login_attempts_per_ip_per_minute=6)
    with httpx.Client(base_url=server.url, timeout=10) as client:
        codes = [_attempt(client).status_code for _ in range(7)]
        assert codes == [401] * 6 + [429]
        limited = _attempt(client)
    assert limited.status_code == 429
    assert "from your address" in limited.json()["error"]["message"]
    assert 1 <= int(limited.headers["Retry-After"]) <= 60


def test_a_forged_forwarded_for_does_not_dodge_the_limit(server_with: Any) -> None:
    server = server_with(login_attempts_per_ip_per_minute=6)
    with httpx.Client(base_url=server.url, timeout=10) as client:
        codes = [
            _attempt(client, {"X-Forwarded-For": f"203.0.113.{k}"}).status_code for k in range(1, 8)
        ]
    assert codes == [401] * 6 + [429]


def test_forwarded_for_from_a_trusted_proxy_names_the_client(server_with: Any) -> None:
    server = server_with(login_attempts_per_ip_per_minute=3, trusted_proxies=["127.0.0.1"])
    first = {"X-Forwarded-For": "203.0.113.7"}
    with httpx.Client(base_url=server.url, timeout=10) as client:
        assert [_attempt(client, first).status_code for _ in range(4)] == [401] * 3 + [429]
        other = _attempt(client, {"X-Forwarded-For": "203.0.113.8"})
    assert other.status_code == 401, "another client behind the same proxy has its own count"


def test_logins_flooding_in_leave_other_requests_prompt(server_with: Any, db: Session) -> None:
    """40 clients log in with random usernames without pause; another user's REST calls
    still answer, and the excess logins are told to come back (503 with Retry-After)."""
    token = token_for(db, make_user(db, "labeler"))
    server = server_with(
        login_attempts_per_ip_per_minute=100_000, login_hash_slots=1, login_hash_wait_s=0.2
    )
    stop = threading.Event()
    answers: Counter[tuple[int, str | None]] = Counter()

    def flood() -> None:
        with httpx.Client(base_url=server.url, timeout=30) as client:
            while not stop.is_set():
                res = _attempt(client)
                answers[res.status_code, res.headers.get("Retry-After")] += 1

    flooders = [threading.Thread(target=flood, daemon=True) for _ in range(40)]
    for thread in flooders:
        thread.start()
    latencies = []
    try:
        time.sleep(0.5)
        with httpx.Client(base_url=server.url, timeout=30) as client:
            for _ in range(15):
                start = time.monotonic()
                assert client.get("/api/auth/me", headers=bearer(token)).status_code == 200
                latencies.append(time.monotonic() - start)
                time.sleep(0.1)
    finally:
        stop.set()
        for thread in flooders:
            thread.join(timeout=30)
    assert max(latencies) < 2.0, f"REST calls took up to {max(latencies):.2f} s: {latencies}"
    assert {code for code, _ in answers} <= {401, 503}, answers
    assert answers[503, "1"] > 0, f"no login was turned away: {answers}"
