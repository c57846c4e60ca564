"""Read-only access to the episodes' terminal rewards (``backend.rewards``' table)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.fleet.models import Task
from backend.rewards.models import EpisodeReward


def episode_rewards(db: Session, task: Task | None) -> dict[str, tuple[float | None, bool]]:
    """Per episode (of ``task``, or of every task) that has a reward row: its latest R
    (None until computed) and whether labels changed since (stale)."""
    query = select(EpisodeReward.episode_id, EpisodeReward.reward, EpisodeReward.stale)
    if task is not None:
        query = query.where(EpisodeReward.task_id == task.id)
    return {episode_id: (reward, bool(stale)) for episode_id, reward, stale in db.execute(query)}
