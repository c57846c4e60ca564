"""The overview and throughput queries on both databases the project supports."""

from __future__ import annotations

import pytest
import redis

from backend import migrate
from backend.admin import service, throughput
from backend.db import make_engine, make_session_factory
from backend.seed import seed_tasks
from tests.backend.admin.factory import build_floor


def test_the_same_numbers_on_sqlite_and_postgresql(
    any_database_url: str, redis_client: redis.Redis
) -> None:
    migrate.upgrade(any_database_url)
    engine = make_engine(any_database_url)
    db = make_session_factory(engine)()
    try:
        seed_tasks(db)
        db.commit()
        floor = build_floor(db, redis_client)
        series = throughput.throughput(db, floor.now, 6, "hour")
        assert sum(series.episodes) == 6
        assert sum(series.robot_hours) == pytest.approx(450 / 3600, abs=1e-3)
        assert sum(series.demo_hours) == pytest.approx(180 / 3600, abs=1e-3)
        overview = service.overview(db, redis_client, 3.0, {})
        assert (overview.labeling.episodes, overview.labeling.labeled) == (5, 1)
        assert (overview.jobs.running, overview.jobs.failed_24h) == (1, 1)
        assert overview.queue.wait_p50_s == pytest.approx(20, abs=0.01)
        assert overview.queue.waiting == 1
    finally:
        db.close()
        engine.dispose()
