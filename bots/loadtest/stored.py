"""What the platform stored of a load test: read through the API and the database.

`wait_for_jobs` waits for the submitted jobs to end; `read_platform` waits (up to a grace
period) for every recorded episode to be registered, then reads the `PlatformRecord` and
the times [s since the run started] at which episodes ended and labels were made, for the
report's throughput plots.
"""

from __future__ import annotations

import datetime as dt
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from bots.loadtest.ledger import JobRecord, PlatformRecord

__all__ = ["PlatformTimes", "read_platform", "wait_for_jobs"]

TERMINAL = ("succeeded", "failed", "cancelled")
JOBS_PAGE = 200


@dataclass
class PlatformTimes:
    """When, in [s] since the run started, the recorded episodes ended and labels were made."""

    episodes_ended_s: list[float] = field(default_factory=list)
    labels_made_s: list[float] = field(default_factory=list)


def _list_jobs(http: httpx.Client) -> list[dict[str, Any]]:
    items: list[dict[str, Any]] = []
    offset = 0
    while True:
        res = http.get("/api/jobs", params={"limit": JOBS_PAGE, "offset": offset})
        res.raise_for_status()
        page = res.json()
        items += page["items"]
        offset += len(page["items"])
        if not page["items"] or offset >= page["total"]:
            return items


def wait_for_jobs(http: httpx.Client, job_ids: Sequence[str], timeout_s: float) -> None:
    """Return once every job in job_ids has ended, or after timeout_s [s]."""
    deadline = time.monotonic() + timeout_s
    pending = set(job_ids)
    while pending and time.monotonic() < deadline:
        for job_id in list(pending):
            res = http.get(f"/api/jobs/{job_id}")
            if res.status_code == 200 and res.json()["status"] in TERMINAL:
                pending.discard(job_id)
        if pending:
            time.sleep(1.0)


def _since(stamp: dt.datetime, started_at: dt.datetime) -> float:
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=dt.UTC)
    return (stamp - started_at).total_seconds()


def _stored_episodes(db: Session, recorded: Sequence[str]) -> dict[str, dt.datetime]:
    from backend.episodes.models import Episode

    rows = db.execute(
        select(Episode.id, Episode.ended_at).where(
            Episode.id.in_(list(recorded)),
            Episode.ended_at.is_not(None),
            Episode.file_path.is_not(None),
        )
    ).all()
    return {episode_id: ended for episode_id, ended in rows if ended is not None}


def _ended_episodes(db: Session, in_flight: Sequence[str]) -> set[str]:
    """Of `in_flight`, the episodes the registry shows ended, in any state."""
    from backend.episodes.models import Episode, EpisodeStatus

    return set(
        db.scalars(
            select(Episode.id).where(
                Episode.id.in_(list(in_flight)),
                Episode.ended_at.is_not(None),
                Episode.status != EpisodeStatus.recording,
            )
        )
    )


def _recovered_episodes(db: Session, started_at: dt.datetime) -> int:
    from backend.episodes.models import Episode, EpisodeStatus

    count = db.scalar(
        select(func.count()).where(
            Episode.started_at >= started_at, Episode.status == EpisodeStatus.recovered
        )
    )
    return int(count or 0)


def read_platform(
    database_url: str,
    http: httpx.Client,
    *,
    started_at: dt.datetime,
    recorded: Sequence[str],
    in_flight: Sequence[str] = (),
    labelers: Sequence[str],
    supervisors: Sequence[str],
    job_ids: Sequence[str],
    grace_s: float,
) -> tuple[PlatformRecord, PlatformTimes]:
    """The platform's side of the ledger (module docstring); `started_at` is the run's
    start (aware, UTC), `recorded` the acknowledged episodes and `in_flight` those driven
    without an acknowledgement, `labelers` and `supervisors` the bots' usernames."""
    from backend.auth.models import User
    from backend.datasets.models import Dataset
    from backend.db import make_engine, make_session_factory
    from backend.labeling import models as labels
    from backend.rewards.models import RewardArtifact
    from backend.supervision.models import Intervention

    tables: dict[str, type[labels._Label]] = {
        "mcq": labels.McqLabel,
        "quality": labels.QualityLabel,
        "thumbs": labels.ThumbsLabel,
        "markers": labels.MarkerLabel,
        "comparison": labels.ComparisonLabel,
    }
    record, times = PlatformRecord(), PlatformTimes()
    engine = make_engine(database_url)
    try:
        factory = make_session_factory(engine)
        deadline = time.monotonic() + grace_s
        while True:
            with factory() as db:
                stored = _stored_episodes(db, recorded)
                ended = _ended_episodes(db, in_flight)
            complete = len(stored) >= len(set(recorded)) and len(ended) >= len(set(in_flight))
            if complete or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        record.episodes_stored = set(stored)
        record.episodes_ended = ended
        with factory() as db:
            record.episodes_recovered = _recovered_episodes(db, started_at)
        times.episodes_ended_s = sorted(_since(t, started_at) for t in stored.values())
        with factory() as db:
            names = dict(
                db.execute(
                    select(User.id, User.username).where(
                        User.username.in_([*labelers, *supervisors])
                    )
                ).all()
            )
            labeler_ids = [i for i, n in names.items() if n in set(labelers)]
            for kind, table in tables.items():
                rows = db.execute(
                    select(table.labeler_id, table.created_at).where(
                        table.labeler_id.in_(labeler_ids), table.created_at >= started_at
                    )
                ).all()
                for labeler_id, created in rows:
                    record.labels_stored[(names[labeler_id], kind)] += 1
                    times.labels_made_s.append(_since(created, started_at))
            supervisor_ids = [i for i, n in names.items() if n in set(supervisors)]
            record.interventions_stored = [
                (episode_id, action)
                for episode_id, action in db.execute(
                    select(Intervention.episode_id, Intervention.action).where(
                        Intervention.supervisor_id.in_(supervisor_ids),
                        Intervention.started_at >= started_at,
                        Intervention.action.is_not(None),
                    )
                ).all()
                if action is not None
            ]
            results: Counter[str] = Counter()
            for job_column in (Dataset.job_id, RewardArtifact.job_id):
                for job_id, count in db.execute(
                    select(job_column, func.count())
                    .where(job_column.in_(list(job_ids)))
                    .group_by(job_column)
                ).all():
                    results[job_id] += int(count)
    finally:
        engine.dispose()
    times.labels_made_s.sort()
    wanted = set(job_ids)
    for item in _list_jobs(http):
        record.jobs_listed.append(str(item["id"]))
        if item["id"] in wanted:
            record.jobs[item["id"]] = JobRecord(
                str(item["status"]), int(item["attempts"]), results[item["id"]]
            )
    return record, times
