"""Small factories that build test data through the same services the API uses."""

from __future__ import annotations

import datetime as dt
import itertools
import uuid
from typing import Any

import httpx
from sqlalchemy.orm import Session

from backend.auth import service as auth_service
from backend.auth.models import User
from backend.episodes.models import Episode
from backend.fleet.service import ensure_robot, get_task_by_name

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


def make_episode(
    db: Session,
    *,
    task: str = "pick_place",
    tutor_id: int | None = None,
    status: str = "finished",
    outcome: str | None = "success",
    duration_s: float = 10.0,
    started_at: dt.datetime | None = None,
    mode: str = "teleop",
    robot_id: str = "s00-r000",
    summary: dict[str, Any] | None = None,
) -> Episode:
    """A registered episode row (no file) of ``task``, ``duration_s`` long; committed."""
    ensure_robot(db, robot_id, 0)
    started = started_at or dt.datetime(2026, 1, 1, tzinfo=dt.UTC) + dt.timedelta(
        seconds=next(_counter)
    )
    episode = Episode(
        id=uuid.uuid4().hex,
        robot_id=robot_id,
        task_id=get_task_by_name(db, task).id,
        tutor_id=tutor_id,
        mode=mode,
        status=status,
        outcome=outcome,
        started_at=started,
        ended_at=None if status == "recording" else started + dt.timedelta(seconds=duration_s),
        frame_count=int(duration_s * 50),
        summary=summary if summary is not None else {"duration_s": duration_s},
    )
    db.add(episode)
    db.commit()
    return episode
