"""Throughput over time: robot-hours, demonstration-hours, episodes and success per bucket.

One GROUP BY over the window's episodes does the work in the database: each episode counts
in the bucket it started in (an episode lasts minutes, a bucket an hour or a day). Time in
seconds since the epoch is dialect-specific, so it is built by ``epoch_s`` alone.
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any

from sqlalchemy import ColumnElement, Float, case, cast, func, select
from sqlalchemy.orm import Session

from backend.admin import schemas as s
from backend.episodes.models import Episode, EpisodeMode, EpisodeStatus
from backend.fleet.models import Task

BUCKET_S: dict[str, int] = {"hour": 3600, "day": 86400}
MAX_BUCKETS = 24 * 31


def epoch_s(column: Any, dialect: str) -> ColumnElement[float]:
    """``column`` (a UTC datetime) as UNIX time in [s], on SQLite and PostgreSQL."""
    if dialect == "sqlite":
        # SQLite stores the naive UTC value as text; julianday parses it to fractional days.
        return (func.julianday(column) - 2440587.5) * 86400.0
    return cast(func.extract("epoch", column), Float)


def window(now: dt.datetime, hours: int, bucket: str) -> tuple[dt.datetime, int, int]:
    """(start of the first bucket, bucket length [s], number of buckets): buckets are aligned
    to UTC hours or days, and the last one holds ``now``."""
    size = BUCKET_S[bucket]
    end_s = (math.floor(now.timestamp() / size) + 1) * size
    count = max(1, math.ceil(hours * 3600 / size))
    return dt.datetime.fromtimestamp(end_s - count * size, dt.UTC), size, count


def throughput(db: Session, now: dt.datetime, hours: int, bucket: str) -> s.Throughput:
    since, size, count = window(now, hours, bucket)
    start = since.timestamp()
    dialect = db.get_bind().dialect.name
    started = epoch_s(Episode.started_at, dialect)
    index = cast(func.floor((started - start) / size), Float).label("bucket")
    ended = Episode.ended_at.is_not(None)
    duration = case((ended, epoch_s(Episode.ended_at, dialect) - started), else_=0.0)
    demo = (Episode.mode == EpisodeMode.teleop) & (Episode.status != EpisodeStatus.discarded)
    rows = db.execute(
        select(
            index,
            Episode.task_id,
            Episode.mode,
            func.count(),
            func.sum(duration),
            func.sum(case((demo, duration), else_=0.0)),
            func.sum(case((Episode.outcome.is_not(None), 1), else_=0)),
            func.sum(case((Episode.outcome == "success", 1), else_=0)),
        )
        .where(
            Episode.started_at >= since,
            Episode.started_at <= now,
            Episode.deleted_at.is_(None),
        )
        .group_by(index, Episode.task_id, Episode.mode)
    ).all()
    names = dict(db.execute(select(Task.id, Task.name)).all())
    robot_s = [0.0] * count
    demo_s = [0.0] * count
    episodes = [0] * count
    judged = [0] * count
    successes = [0] * count
    by_task_mode: dict[tuple[str, str], list[int]] = {}
    for raw, task_id, mode, n, total_s, demo_total_s, outcomes, wins in rows:
        k = min(count - 1, max(0, int(raw)))
        robot_s[k] += float(total_s or 0.0)
        demo_s[k] += float(demo_total_s or 0.0)
        episodes[k] += int(n)
        judged[k] += int(outcomes or 0)
        successes[k] += int(wins or 0)
        key = (names.get(task_id, str(task_id)), mode)
        by_task_mode.setdefault(key, [0] * count)[k] += int(n)
    return s.Throughput(
        bucket=bucket,  # type: ignore[arg-type]
        bucket_s=size,
        since=since,
        until=since + dt.timedelta(seconds=size * count),
        starts=[start + k * size for k in range(count)],
        robot_hours=[round(v / 3600, 4) for v in robot_s],
        demo_hours=[round(v / 3600, 4) for v in demo_s],
        episodes=episodes,
        success_rate=[
            round(w / j, 4) if j else None for w, j in zip(successes, judged, strict=True)
        ],
        by_task_mode=[
            s.TaskModeSeries(task=task, mode=mode, episodes=series)
            for (task, mode), series in sorted(by_task_mode.items())
        ],
    )
