"""Labeled episodes for the reward job tests: recorded files, people, labels over HTTP."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import httpx
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.config import Settings
from backend.fleet.service import ensure_robot, get_task_by_name
from tests.factories import bearer, make_user, token_for
from tests.workers.support import record_episodes

TASK = "pick_place"


@dataclass(frozen=True)
class People:
    """API headers per role (two labelers by default) and the tutor's account."""

    admin: dict[str, str]
    supervisor: dict[str, str]
    tutor: dict[str, str]
    tutor_user: User
    labelers: list[dict[str, str]]


def people(db: Session, labelers: int = 2) -> People:
    tutor = make_user(db, "tutor")
    return People(
        admin=bearer(token_for(db, make_user(db, "admin"))),
        supervisor=bearer(token_for(db, make_user(db, "supervisor"))),
        tutor=bearer(token_for(db, tutor)),
        tutor_user=tutor,
        labelers=[bearer(token_for(db, make_user(db, "labeler"))) for _ in range(labelers)],
    )


def recorded_episodes(
    db: Session, settings: Settings, crew: People, n: int, seed: int = 0
) -> list[str]:
    """``n`` recorded synthetic demonstrations (about 24 s at 50 Hz) of pick_place by the
    crew's tutor, registered as finished episodes."""
    ensure_robot(db, "s00r00", 0)
    db.commit()
    task = get_task_by_name(db, TASK)
    return record_episodes(db, settings, task, crew.tutor_user, n, seed=seed)


def post(
    http: httpx.Client, url: str, headers: dict[str, str], body: dict[str, Any]
) -> dict[str, Any]:
    res = http.post(url, headers=headers, json=body)
    assert res.status_code == 201, res.text
    return dict(res.json())


def rubric(http: httpx.Client, headers: dict[str, str]) -> dict[str, Any]:
    res = http.get(f"/api/tasks/{TASK}/rubric", headers=headers)
    assert res.status_code == 200, res.text
    return dict(res.json())


def quality(http: httpx.Client, who: dict[str, str], episode: str, value: str) -> dict[str, Any]:
    return post(http, f"/api/episodes/{episode}/labels/quality", who, {"quality": value})


def compare(
    http: httpx.Client, who: dict[str, str], left: str, right: str, winner: str
) -> dict[str, Any]:
    body = {"left_episode_id": left, "right_episode_id": right, "winner": winner}
    return post(http, "/api/comparisons", who, body)


def submit_job(
    http: httpx.Client, admin: dict[str, str], kind: str, params: dict[str, Any]
) -> dict[str, Any]:
    return post(http, "/api/jobs", admin, {"kind": kind, "params": params})
