"""Dependencies of the routes that change labels or weights: the request's session gets the
app's reward-job scheduler, so `backend.rewards.updates` can schedule the debounced
reward job after the commit (``APIRouter(dependencies=[RewardJobsOnCommit])``)."""

from __future__ import annotations

from fastapi import Depends, Request

from backend.dependencies import RedisDep, SessionDep, SettingsDep
from backend.jobs.dependencies import CeleryDep
from backend.rewards.tasks import RewardJobScheduler
from backend.rewards.updates import SCHEDULER_KEY


def reward_jobs_on_commit(
    request: Request,
    db: SessionDep,
    client: RedisDep,
    celery_app: CeleryDep,
    settings: SettingsDep,
) -> None:
    """Give the request's session the app's `RewardJobScheduler` (made on first use)."""
    scheduler: RewardJobScheduler | None = getattr(request.app.state, "reward_jobs", None)
    if scheduler is None:
        scheduler = RewardJobScheduler(
            client, celery_app, request.app.state.session_factory, settings.reward_debounce_s
        )
        request.app.state.reward_jobs = scheduler
    db.info[SCHEDULER_KEY] = scheduler


RewardJobsOnCommit = Depends(reward_jobs_on_commit)
