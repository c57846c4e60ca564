"""What a label submit changes for rewards, in the label's own transaction.

- `comparison_judged`: the two episodes' ratings move online (openskill, in logits), so
  active pairing and the ladder follow every comparison at once. A labeler who judges the
  same pair again moves them again on top; the batch re-fit (``rating_refit`` job, and the
  reward job's own re-fit) counts current comparisons only.
- `labels_changed` (and `weights_changed` for a task's new weights): the episodes'
  rewards are marked stale (one upsert) and, once the transaction has committed, a
  debounced reward job for the task is scheduled (``backend.rewards.tasks``), when the
  request set up a scheduler (``backend.rewards.dependencies``).

Both are a few short statements: on SQLite the label's write transaction holds the one
write lock, so nothing slow happens here.
"""

from __future__ import annotations

import functools

from sqlalchemy.orm import Session

from backend.db import utcnow
from backend.dependencies import on_commit
from backend.rewards import repository
from backend.rewards.models import RatingMethod
from backend.rewards.ratings import Rating, as_winner, update_online

# Where a request's reward-job scheduler sits in its session's ``info``.
SCHEDULER_KEY = "rewards.scheduler"
_SCHEDULED_KEY = "rewards.scheduled"


def comparison_judged(db: Session, task_id: int, left: str, right: str, winner: str) -> None:
    """Move the ratings of ``left`` and ``right`` by one comparison (after the label is
    flushed, so the comparison counts include it)."""
    rows = repository.locked_ratings(db, task_id, [left, right])
    a, b = rows[left], rows[right]
    new_a, new_b = update_online(Rating(a.mu, a.sigma), Rating(b.mu, b.sigma), as_winner(winner))
    now = utcnow()
    for row, rating in ((a, new_a), (b, new_b)):
        row.mu, row.sigma = rating.mu, rating.sigma
        row.comparisons = repository.current_comparison_count(db, row.episode_id)
        row.method = RatingMethod.online.value
        row.revision += 1
        row.updated_at = now
    db.flush()


def labels_changed(db: Session, task_id: int, task: str, episode_ids: list[str]) -> None:
    """The episodes' labels changed: their rewards are stale, and the task's reward job is
    scheduled after the commit (once per task and request)."""
    repository.mark_stale(db, task_id, episode_ids)
    _schedule(db, task_id, task)


def _schedule(db: Session, task_id: int, task: str) -> None:
    scheduler = db.info.get(SCHEDULER_KEY)
    scheduled: set[int] = db.info.setdefault(_SCHEDULED_KEY, set())
    if scheduler is None or task_id in scheduled:
        return
    scheduled.add(task_id)
    on_commit(db, functools.partial(scheduler.schedule, task_id, task))


def weights_changed(db: Session, task_id: int, task: str) -> None:
    """The task's weights have a new version: every reward of the task is stale, and the
    task's reward job is scheduled after the commit."""
    repository.mark_task_stale(db, task_id)
    _schedule(db, task_id, task)
