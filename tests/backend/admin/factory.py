"""A small factory floor for the dashboard's tests: robots live in the registry, episodes by
task and mode in the last hours, jobs in every state, queue waits and one label."""

from __future__ import annotations

import datetime as dt
import uuid
from dataclasses import dataclass

import redis
from sqlalchemy.orm import Session

from backend.db import utcnow
from backend.jobs.models import Job
from backend.labeling.models import QualityLabel
from backend.queue.models import QueueEntry
from sim_fleet import bus
from tests.factories import make_episode, make_user

# Robot id → (state, task, mode) as a shard would publish it.
ROBOTS = {
    "s00-r000": ("teleop", "pick_place", "teleop"),
    "s00-r001": ("policy", "handover", "policy"),
    "s00-r002": ("resetting", None, None),
    "s00-r003": ("fault", None, None),
}
# No robot is idle: the API's matcher would give it to the waiting tutor.


@dataclass(frozen=True)
class Floor:
    now: dt.datetime
    episode_ids: list[str]
    failed_job_id: str


def publish_robots(client: redis.Redis) -> None:
    for robot_id, (state, task, mode) in ROBOTS.items():
        episode = {"episode_id": uuid.uuid4().hex, "episode_t_s": 12.5} if mode else {}
        client.hset(
            bus.ROBOTS_KEY,
            robot_id,
            bus.encode_registry_entry(0, state, task, mode=mode, **episode),
        )


def _job(db: Session, status: str, **fields: object) -> Job:
    job = Job(id=str(uuid.uuid4()), kind="rewards", status=status, params={}, **fields)
    db.add(job)
    return job


def build_floor(db: Session, client: redis.Redis) -> Floor:
    """Episodes of the last 3 hours: 3 pick_place teleop (2 successes, 60 s each), 1
    discarded teleop (30 s), 2 handover policy (1 success, 120 s each); 2 running/queued
    jobs, 2 failed (one today, one 2 days ago), 1 succeeded; 3 queue waits of 10, 20 and
    60 s in the last hour and 1 tutor waiting; 1 quality label."""
    now = utcnow()
    hour = now.replace(minute=0, second=0, microsecond=0)
    # Starts well inside the current hour's predecessors, so buckets are known.
    at = [hour - dt.timedelta(hours=2, minutes=-5 - k) for k in range(6)]
    ids = [
        make_episode(db, task="pick_place", duration_s=60, started_at=at[0]).id,
        make_episode(db, task="pick_place", duration_s=60, started_at=at[1]).id,
        make_episode(db, task="pick_place", duration_s=60, started_at=at[2], outcome="failure").id,
        make_episode(
            db,
            task="pick_place",
            duration_s=30,
            started_at=at[3],
            status="discarded",
            outcome=None,
        ).id,
        make_episode(
            db,
            task="handover",
            mode="policy",
            duration_s=120,
            started_at=at[4],
            robot_id="s00-r001",
        ).id,
        make_episode(
            db,
            task="handover",
            mode="policy",
            duration_s=120,
            started_at=at[5],
            robot_id="s00-r001",
            outcome="failure",
        ).id,
    ]
    _job(db, "running", progress=0.4, message="rating", started_at=now)
    _job(db, "queued")
    failed = _job(db, "failed", error="boom: no episodes", finished_at=now - dt.timedelta(hours=1))
    _job(db, "failed", error="old", finished_at=now - dt.timedelta(days=2))
    _job(db, "succeeded", progress=1.0, finished_at=now - dt.timedelta(hours=2))
    tutor = make_user(db, "tutor")
    waiting = make_user(db, "tutor")
    for wait_s in (10, 20, 60):
        db.add(
            QueueEntry(
                user_id=tutor.id,
                status="assigned",
                created_at=now - dt.timedelta(minutes=30, seconds=wait_s),
                assigned_at=now - dt.timedelta(minutes=30),
            )
        )
    db.add(QueueEntry(user_id=waiting.id, created_at=now - dt.timedelta(seconds=45)))
    labeler = make_user(db, "labeler")
    db.add(QualityLabel(episode_id=ids[0], labeler_id=labeler.id, quality="good"))
    db.commit()
    publish_robots(client)
    return Floor(now=now, episode_ids=ids, failed_job_id=failed.id)
