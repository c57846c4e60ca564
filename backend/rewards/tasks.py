"""Debounced reward jobs: labels that change within ``reward_debounce_s`` of each other
make one reward job for their task, run once that time has passed.

After a label's transaction commits, `RewardJobScheduler.schedule` sets the Redis key
``rewards:debounce:{task_id}`` if it is absent, with the debounce as its lifetime. Whoever
sets it creates a queued ``rewards`` job (its own short transaction) and sends it with that
delay; later changes find the key and add nothing, since the job reads the labels when it
starts, after the key has expired. A change after that sets the key again. The job is
an ordinary job: listed by ``GET /api/jobs``, re-sent by the reconciler if its message is
lost. When Redis does not answer, nothing is scheduled and the rewards stay stale until
the next change or a job run on demand.
"""

from __future__ import annotations

import datetime as dt
import logging
import uuid
from typing import Any

import redis
from sqlalchemy.orm import Session, sessionmaker

from backend.db import session_scope, utcnow
from backend.jobs.dispatch import send_job
from backend.jobs.models import Job, JobKind, JobStatus
from backend.rewards.schemas import RewardJobParams
from backend.rewards.service import prepare_reward_params

log = logging.getLogger(__name__)


def debounce_key(task_id: int) -> str:
    return f"rewards:debounce:{task_id}"


class RewardJobScheduler:
    """Schedules one reward job per task and debounce window (module docstring)."""

    def __init__(
        self,
        client: redis.Redis,
        celery_app: Any,
        sessions: sessionmaker[Session],
        debounce_s: float,
    ) -> None:
        self.client = client
        self.celery_app = celery_app
        self.sessions = sessions
        self.debounce_s = debounce_s

    def schedule(self, task_id: int, task: str) -> str | None:
        """Make the task's debounced reward job unless one is pending; returns its id."""
        key = debounce_key(task_id)
        try:
            if not self.client.set(key, "1", nx=True, px=max(1, int(self.debounce_s * 1000))):
                return None
        except redis.RedisError as exc:
            log.warning("reward job for task %s not scheduled: Redis said %s", task, exc)
            return None
        try:
            job_id = self._create(task)
        except Exception:
            log.warning("could not create the reward job of task %s", task, exc_info=True)
            self._forget(key)
            return None
        try:
            send_job(self.celery_app, job_id, JobKind.rewards.value, countdown_s=self.debounce_s)
        except Exception:
            # The row is queued; the reconciler sends it once it looks lost.
            log.warning("could not send reward job %s; the reconciler will", job_id, exc_info=True)
        return job_id

    def _create(self, task: str) -> str:
        job_id = str(uuid.uuid4())
        for db in session_scope(self.sessions):
            now = utcnow()
            params = prepare_reward_params(db, RewardJobParams(task=task))
            db.add(
                Job(
                    id=job_id,
                    kind=JobKind.rewards.value,
                    status=JobStatus.queued,
                    params={**params, "trigger": "labels changed"},
                    created_by_id=None,
                    created_at=now,
                    # Counted as sent when it is due, so the reconciler does not send it
                    # again before then.
                    heartbeat_at=now + dt.timedelta(seconds=self.debounce_s),
                    message=f"queued: runs {self.debounce_s:g} s after the first label change",
                )
            )
        return job_id

    def _forget(self, key: str) -> None:
        try:
            self.client.delete(key)
        except redis.RedisError:
            log.warning("debounce key %s stays until it expires", key)
