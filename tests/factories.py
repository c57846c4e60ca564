"""Small factories that build test data through the same services the API uses."""

from __future__ import annotations

import itertools

import httpx
from sqlalchemy.orm import Session

from backend.auth import service as auth_service
from backend.auth.models import User

PASSWORD = "correct-horse-battery"
_counter = itertools.count(1)


def make_user(db: Session, *roles: str, username: str | None = None) -> User:
    user = auth_service.create_user(
        db, username=username or f"user{next(_counter)}", password=PASSWORD, roles=list(roles)
    )
    db.commit()
    return user


def token_for(db: Session, user: User) -> str:
    raw, _ = auth_service.create_api_token(db, user, "test")
    db.commit()
    return raw


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def login(client: httpx.Client, username: str, password: str = PASSWORD) -> str:
    """Log in through the browser flow; returns the CSRF token (cookies stay on the client)."""
    res = client.post("/api/auth/login", json={"username": username, "password": password})
    res.raise_for_status()
    return str(res.json()["csrf_token"])
