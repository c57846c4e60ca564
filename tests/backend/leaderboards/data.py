"""A small, known data set for the leaderboards: three tutors, two labelers, one person who
is both, with numbers worked out by hand in the tests that use it."""

from __future__ import annotations

import datetime as dt
import uuid
from dataclasses import dataclass
from typing import Any

import httpx
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.episodes.models import Episode
from backend.fleet.service import get_task_by_name
from backend.queue.models import SessionStatus, TeleopSession
from backend.rewards.models import EpisodeReward
from tests.factories import bearer, make_episode, make_user, token_for

DAY = dt.timedelta(days=1)


@dataclass(frozen=True)
class Board:
    """Who is in the data set (their API headers by username) and the episodes of note."""

    users: dict[str, User]
    headers: dict[str, dict[str, str]]
    ada_episodes: list[str]  # ada's three counted pick_place episodes, oldest first


def _episode(
    db: Session,
    tutor: User,
    started: dt.datetime,
    duration_s: float,
    detected: bool,
    *,
    task: str = "pick_place",
    outcome: str = "success",
    status: str = "finished",
    mode: str = "teleop",
    session_id: str | None = None,
    reward: float | None = None,
    stale: bool = False,
) -> Episode:
    episode = make_episode(
        db,
        task=task,
        tutor_id=tutor.id,
        status=status,
        outcome=outcome,
        duration_s=duration_s,
        started_at=started,
        mode=mode,
        summary={"duration_s": duration_s, "success_detected": detected},
    )
    if session_id is not None:
        episode.session_id = session_id
    if reward is not None:
        db.add(
            EpisodeReward(
                episode_id=episode.id,
                task_id=episode.task_id,
                reward=reward,
                stale=stale,
                computed_at=started + dt.timedelta(days=1),
            )
        )
    db.commit()
    return episode


def _session(db: Session, tutor: User, started: dt.datetime, hours: float) -> str:
    session = TeleopSession(
        id=uuid.uuid4().hex,
        user_id=tutor.id,
        robot_id="s00-r000",
        task_id=get_task_by_name(db, "pick_place").id,
        status=SessionStatus.ended,
        started_at=started,
        ended_at=started + dt.timedelta(hours=hours),
    )
    db.add(session)
    db.commit()
    return session.id


def _post(http: httpx.Client, path: str, headers: dict[str, str], body: dict[str, Any]) -> None:
    res = http.post(path, json=body, headers=headers)
    assert res.status_code == 201, res.text


def build_board(db: Session, http: httpx.Client, now: dt.datetime) -> Board:
    """The data set, relative to ``now``:

    - ada, pick_place, no teleop session: 20 s success (R 8), 30 s success (R 6), 10 s that
      she called a success but the simulator did not (R 1, stale) (3, 2 and 1 days ago);
      also a deleted, a discarded, a still-recording and a policy episode, none of which
      count;
    - bob, pick_place: 40 s and 60 s successes (R 9 and 7) 20 days ago in a one-hour
      session; handover: a 30 s failure 20 days ago, no session, no R;
    - carl, pick_place: six 10 s successes (R 8) in the last week, six 10 s failures (R 2)
      20–25 days ago (his success rate and R drifted up);
    - lou and lena (labelers) judge ada's first episode: quality good and bad (gold: good),
      thumbs down, down, up at 2, 5, 8 s and down at 2.3 s;
    - tess is a tutor and a labeler, with no episodes and no labels.
    """
    users = {
        name: make_user(db, role, username=name)
        for name, role in (
            ("ada", "tutor"),
            ("bob", "tutor"),
            ("carl", "tutor"),
            ("lou", "labeler"),
            ("lena", "labeler"),
            ("sue", "supervisor"),
            ("root", "admin"),
        )
    }
    users["tess"] = make_user(db, "tutor", "labeler", username="tess")
    headers = {name: bearer(token_for(db, user)) for name, user in users.items()}
    ada, bob, carl = users["ada"], users["bob"], users["carl"]

    counted = [
        _episode(db, ada, now - 3 * DAY, 20.0, True, reward=8.0),
        _episode(db, ada, now - 2 * DAY, 30.0, True, reward=6.0),
        _episode(db, ada, now - 1 * DAY, 10.0, False, reward=1.0, stale=True),
    ]
    deleted = _episode(db, ada, now - 1 * DAY, 99.0, True)
    deleted.deleted_at = now
    db.commit()
    _episode(db, ada, now - DAY, 99.0, True, status="discarded", outcome="discard")
    _episode(db, ada, now - DAY, 99.0, True, status="recording")
    _episode(db, ada, now - DAY, 99.0, True, mode="policy")

    session = _session(db, bob, now - 20 * DAY, 1.0)
    _episode(db, bob, now - 20 * DAY, 40.0, True, session_id=session, reward=9.0)
    later = now - 20 * DAY + dt.timedelta(minutes=5)
    _episode(db, bob, later, 60.0, True, session_id=session, reward=7.0)
    _episode(
        db, bob, now - 20 * DAY, 30.0, False, task="handover", outcome="failure", status="failed"
    )

    for day in range(6):
        recent = now - (day + 1) * DAY + dt.timedelta(hours=1)
        _episode(db, carl, recent, 10.0, True, reward=8.0)
        _episode(db, carl, now - (day + 20) * DAY, 10.0, False, outcome="failure", reward=2.0)

    first = counted[0].id
    lou, lena = headers["lou"], headers["lena"]
    _post(http, f"/api/episodes/{first}/labels/quality", lou, {"quality": "good"})
    _post(http, f"/api/episodes/{first}/labels/quality", lena, {"quality": "bad"})
    events = [(2.0, False), (5.0, False), (8.0, True)]
    _post(
        http,
        f"/api/episodes/{first}/labels/thumbs",
        lou,
        {"events": [{"t_s": t, "up": up} for t, up in events]},
    )
    _post(
        http,
        f"/api/episodes/{first}/labels/thumbs",
        lena,
        {"events": [{"t_s": 2.3, "up": False}]},
    )
    _post(
        http,
        f"/api/episodes/{first}/gold",
        headers["root"],
        {"kind": "quality", "expected": {"quality": "good"}},
    )
    return Board(users, headers, [e.id for e in counted])
