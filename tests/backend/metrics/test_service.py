"""The metrics' counts give the same numbers on SQLite and PostgreSQL."""

from __future__ import annotations

import datetime as dt

import pytest

from backend import migrate
from backend.db import make_engine, make_session_factory
from backend.metrics import service
from backend.queue.models import QueueEntry
from backend.seed import seed_tasks
from tests.factories import make_episode, make_user


def test_the_same_counts_on_sqlite_and_postgresql(any_database_url: str) -> None:
    migrate.upgrade(any_database_url)
    engine = make_engine(any_database_url)
    db = make_session_factory(engine)()
    try:
        seed_tasks(db)
        db.commit()
        now = dt.datetime(2026, 3, 1, 12, tzinfo=dt.UTC)
        make_episode(db, duration_s=12.5)
        make_episode(db, duration_s=7.5)
        make_episode(db, mode="policy", status="recording", outcome=None)
        db.add(
            QueueEntry(
                user_id=make_user(db, "tutor").id,
                tasks=[],
                status="waiting",
                created_at=now - dt.timedelta(seconds=42),
            )
        )
        db.commit()

        episodes = service.episodes_by_mode_and_status(db)
        assert episodes[("teleop", "finished")] == (2, pytest.approx(20.0, abs=1e-3))
        assert episodes[("policy", "recording")] == (1, 0.0)
        assert episodes[("supervised", "finished")] == (0, 0.0)
        assert service.queue_waiting(db, now) == (1, pytest.approx(42.0, abs=1e-3))
        labels = service.labels_by_kind(db, now)
        assert set(labels) == {"mcq", "quality", "thumbs", "markers", "comparison"}
        assert all(counts == (0, 0) for counts in labels.values())
        assert service.jobs_by_kind_and_state(db)[("train", "queued")] == 0
    finally:
        db.close()
        engine.dispose()
