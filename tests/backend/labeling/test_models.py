"""The database itself keeps one current label per labeler and item, on SQLite and
PostgreSQL alike; the rubrics are seeded by the migration-built schema."""

from __future__ import annotations

import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from backend import migrate
from backend.db import make_engine, make_session_factory, session_scope, utcnow
from backend.fleet.service import get_task_by_name
from backend.labeling.models import ComparisonLabel, QualityLabel, Rubric
from backend.labeling.pairing import pair_key
from backend.seed import seed_tasks
from tests.factories import make_episode, make_user


def test_a_second_current_label_of_one_item_is_refused_by_the_database(
    any_database_url: str,
) -> None:
    migrate.upgrade(any_database_url)
    engine = make_engine(any_database_url)
    factory = make_session_factory(engine)
    try:
        for db in session_scope(factory):
            seed_tasks(db)
            assert db.scalar(select(func.count()).select_from(Rubric)) == 3
            labeler = make_user(db, "labeler").id
            a, b = make_episode(db).id, make_episode(db).id
            db.add(
                QualityLabel(
                    episode_id=a, labeler_id=labeler, quality="good", superseded_at=utcnow()
                )
            )
            db.add(QualityLabel(episode_id=a, labeler_id=labeler, quality="bad"))
            pair = {
                "task_id": get_task_by_name(db, "pick_place").id,
                "left_episode_id": a,
                "right_episode_id": b,
                "pair_key": pair_key(a, b),
                "winner": "left",
                "labeler_id": labeler,
            }
            db.add(ComparisonLabel(**pair))
        with pytest.raises(IntegrityError), factory() as db:
            db.add(QualityLabel(episode_id=a, labeler_id=labeler, quality="medium"))
            db.commit()
        with pytest.raises(IntegrityError), factory() as db:
            db.add(ComparisonLabel(**{**pair, "winner": "tie"}))
            db.commit()
    finally:
        engine.dispose()
