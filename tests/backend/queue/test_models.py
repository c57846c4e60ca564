"""The queue's tables keep one active session per robot, on SQLite and PostgreSQL."""

from __future__ import annotations

import datetime as dt
import uuid

import pytest
from sqlalchemy import select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend import migrate
from backend.db import make_engine, make_session_factory, session_scope
from backend.fleet.service import ensure_robot, get_task_by_name
from backend.queue.models import SessionStatus, TeleopSession
from backend.seed import seed_tasks
from tests.factories import make_user


def _active_session(db: Session, user_id: int, robot_id: str) -> TeleopSession:
    return TeleopSession(
        id=uuid.uuid4().hex,
        user_id=user_id,
        robot_id=robot_id,
        task_id=get_task_by_name(db, "pick_place").id,
    )


def test_the_database_refuses_a_second_active_session_on_one_robot(
    any_database_url: str,
) -> None:
    migrate.upgrade(any_database_url)
    engine = make_engine(any_database_url)
    factory = make_session_factory(engine)
    try:
        for db in session_scope(factory):
            seed_tasks(db)
            ensure_robot(db, "s00-r000", 0)
            users = [make_user(db, "tutor") for _ in range(3)]
            ended = _active_session(db, users[0].id, "s00-r000")
            ended.status = SessionStatus.ended
            db.add_all([ended, _active_session(db, users[1].id, "s00-r000")])
        with pytest.raises(IntegrityError), factory() as db:
            db.add(_active_session(db, users[2].id, "s00-r000"))
            db.commit()
    finally:
        engine.dispose()


def test_upgrading_a_database_with_two_active_sessions_on_a_robot_keeps_the_newest(
    any_database_url: str,
) -> None:
    migrate.upgrade(any_database_url, "0004")
    engine = make_engine(any_database_url)
    factory = make_session_factory(engine)
    started = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    try:
        # Written in SQL: the models describe the schema after the upgrade, not before.
        for db in session_scope(factory):
            seed_tasks(db)
            users = [make_user(db, "tutor").id for _ in range(2)]
            db.execute(
                text(
                    "INSERT INTO robot (id, shard, maintenance, allowed_tasks, created_at) "
                    "VALUES ('s00-r000', 0, false, '[]', :at)"
                ),
                {"at": started},
            )
            task_id = get_task_by_name(db, "pick_place").id
            for k, user_id in enumerate(users):
                db.execute(
                    text(
                        "INSERT INTO teleop_session (id, user_id, robot_id, task_id, status, "
                        "started_at, episodes) VALUES (:id, :user, 's00-r000', :task, "
                        "'active', :at, 0)"
                    ),
                    {
                        "id": f"s{k}",
                        "user": user_id,
                        "task": task_id,
                        "at": started + dt.timedelta(seconds=k),
                    },
                )
        migrate.upgrade(any_database_url)
        with factory() as db:
            rows = db.execute(
                select(TeleopSession.id, TeleopSession.status, TeleopSession.end_reason).order_by(
                    TeleopSession.id
                )
            ).all()
            assert [tuple(r) for r in rows] == [
                ("s0", "ended", "duplicate active session"),
                ("s1", "active", None),
            ]
            assert db.execute(text("SELECT count(*) FROM teleop_session")).scalar() == 2
    finally:
        engine.dispose()
