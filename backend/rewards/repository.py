"""Reading and writing the reward tables, shared by the API and the reward jobs.

Upserts use the dialect's ``INSERT … ON CONFLICT`` (SQLite and PostgreSQL both have it),
so two transactions that meet a missing row at once cannot both insert it.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import case, func, or_, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from backend.db import utcnow
from backend.episodes.models import Episode, SubtaskMarker
from backend.labeling.models import (
    ComparisonLabel,
    MarkerLabel,
    McqLabel,
    QualityLabel,
    Rubric,
    ThumbsLabel,
)
from backend.labeling.validation import LABELABLE
from backend.rewards.assemble import EpisodeInputs
from backend.rewards.fusion import DEFAULT_WEIGHTS
from backend.rewards.models import (
    EpisodeRating,
    EpisodeReward,
    RatingMethod,
    RewardArtifact,
    RewardWeights,
)
from backend.rewards.ratings import PRIOR_SIGMA, Rating

# Rows per multi-row statement (well under SQLite's 32 766 bound parameters).
_CHUNK = 500


def _insert(db: Session, model: Any) -> Any:
    """The dialect's INSERT construct for ``model`` (it has ``on_conflict_do_*``)."""
    if db.get_bind().dialect.name == "postgresql":
        return postgresql.insert(model)
    return sqlite.insert(model)


# --- weights -------------------------------------------------------------------------------


def current_weights(
    db: Session, task_id: int
) -> tuple[int, dict[str, float], RewardWeights | None]:
    """The task's current weights: (version, weights, row); version 1 with the unit weights
    and no row when no version was stored."""
    row = db.scalar(
        select(RewardWeights)
        .where(RewardWeights.task_id == task_id)
        .order_by(RewardWeights.version.desc())
        .limit(1)
    )
    if row is None:
        return 1, dict(DEFAULT_WEIGHTS), None
    return row.version, dict(row.weights), row


def weight_versions(db: Session, task_id: int) -> list[RewardWeights]:
    """Every stored version of the task's weights, newest first."""
    return list(
        db.scalars(
            select(RewardWeights)
            .where(RewardWeights.task_id == task_id)
            .order_by(RewardWeights.version.desc())
        )
    )


# --- stale flags ---------------------------------------------------------------------------


def mark_stale(db: Session, task_id: int, episode_ids: Iterable[str]) -> None:
    """The episodes' rewards are out of date: ``stale`` set and ``revision`` bumped, the row
    created (R null) where there is none. One statement, in the caller's transaction."""
    now = utcnow()
    rows = [
        {"episode_id": e, "task_id": task_id, "stale": True, "revision": 1, "changed_at": now}
        for e in sorted(set(episode_ids))
    ]
    if not rows:
        return
    stmt = _insert(db, EpisodeReward).values(rows)
    stmt = stmt.on_conflict_do_update(
        index_elements=[EpisodeReward.episode_id],
        set_={"stale": True, "revision": EpisodeReward.revision + 1, "changed_at": now},
    )
    db.execute(stmt)


def mark_task_stale(db: Session, task_id: int) -> int:
    """Every computed reward of the task is out of date (new weights); returns how many."""
    result = db.execute(
        update(EpisodeReward)
        .where(EpisodeReward.task_id == task_id)
        .values(stale=True, revision=EpisodeReward.revision + 1, changed_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    return int(getattr(result, "rowcount", 0) or 0)


# --- ratings -------------------------------------------------------------------------------


def current_comparison_count(db: Session, episode_id: str) -> int:
    """Current comparisons (any labeler) the episode takes part in."""
    query = select(func.count()).where(
        ComparisonLabel.superseded_at.is_(None),
        or_(
            ComparisonLabel.left_episode_id == episode_id,
            ComparisonLabel.right_episode_id == episode_id,
        ),
    )
    return int(db.scalar(query) or 0)


def locked_ratings(
    db: Session, task_id: int, episode_ids: Sequence[str]
) -> dict[str, EpisodeRating]:
    """The episodes' rating rows, created at the prior where missing, locked for update
    (PostgreSQL; SQLite's writer already holds the whole file)."""
    now = utcnow()
    rows = [
        {
            "task_id": task_id,
            "episode_id": e,
            "mu": 0.0,
            "sigma": PRIOR_SIGMA,
            "comparisons": 0,
            "method": RatingMethod.online.value,
            "revision": 0,
            "updated_at": now,
        }
        for e in episode_ids
    ]
    db.execute(_insert(db, EpisodeRating).values(rows).on_conflict_do_nothing())
    found = db.scalars(
        select(EpisodeRating)
        .where(EpisodeRating.episode_id.in_(episode_ids))
        .with_for_update()
        .execution_options(populate_existing=True)
    )
    return {row.episode_id: row for row in found}


def ratings_of(db: Session, episode_ids: Sequence[str]) -> dict[str, Rating]:
    """The stored ratings of those episodes that have one."""
    out: dict[str, Rating] = {}
    for start in range(0, len(episode_ids), _CHUNK):
        chunk = episode_ids[start : start + _CHUNK]
        query = select(EpisodeRating.episode_id, EpisodeRating.mu, EpisodeRating.sigma).where(
            EpisodeRating.episode_id.in_(chunk)
        )
        out.update({e: Rating(mu, sigma) for e, mu, sigma in db.execute(query)})
    return out


@dataclass(frozen=True)
class RefitRow:
    """A re-fit rating to store, and the revision of the row it was computed over (None:
    the episode had no row)."""

    episode_id: str
    rating: Rating
    comparisons: int
    seen_revision: int | None


def store_refit(db: Session, task_id: int, rows: Sequence[RefitRow]) -> tuple[int, int]:
    """Overwrite ratings with re-fit ones (method "bt"), except where an online update
    arrived after the re-fit read the row: that row keeps its newer value, and the next
    re-fit includes it. Returns (stored, kept)."""
    now = utcnow()
    stored = 0
    for start in range(0, len(rows), _CHUNK):
        chunk = rows[start : start + _CHUNK]
        ids = [r.episode_id for r in chunk]
        current = dict(
            db.execute(
                select(EpisodeRating.episode_id, EpisodeRating.revision).where(
                    EpisodeRating.episode_id.in_(ids)
                )
            ).all()
        )
        fresh = [r for r in chunk if current.get(r.episode_id) == r.seen_revision]
        values = [
            {
                "task_id": task_id,
                "episode_id": r.episode_id,
                "mu": r.rating.mu,
                "sigma": r.rating.sigma,
                "comparisons": r.comparisons,
                "method": RatingMethod.bt.value,
                "revision": (r.seen_revision or 0) + 1,
                "updated_at": now,
            }
            for r in fresh
        ]
        if not values:
            continue
        stmt = _insert(db, EpisodeRating).values(values)
        # The conflict update applies only where the revision is still the one read.
        stmt = stmt.on_conflict_do_update(
            index_elements=[EpisodeRating.episode_id],
            set_={
                "mu": stmt.excluded.mu,
                "sigma": stmt.excluded.sigma,
                "comparisons": stmt.excluded.comparisons,
                "method": stmt.excluded.method,
                "revision": stmt.excluded.revision,
                "updated_at": stmt.excluded.updated_at,
            },
            where=EpisodeRating.revision == stmt.excluded.revision - 1,
        )
        db.execute(stmt)
        stored += len(values)
    return stored, len(rows) - stored


# --- what a reward job reads ---------------------------------------------------------------


@dataclass
class TaskInputs:
    """Everything a reward job reads for one task, in one pass."""

    task_id: int
    subtasks: list[str]
    episodes: dict[str, EpisodeInputs]
    rubrics: dict[int, list[dict[str, Any]]]
    # Every current comparison of the task: (label id, left, right, winner).
    comparisons: list[tuple[int, str, str, str]]
    ratings: dict[str, tuple[Rating, int, int]]  # episode → (rating, comparisons, revision)


def task_comparisons(db: Session, task_id: int) -> list[tuple[int, str, str, str]]:
    """Every current comparison of the task: (label id, left, right, winner), by id."""
    query = (
        select(
            ComparisonLabel.id,
            ComparisonLabel.left_episode_id,
            ComparisonLabel.right_episode_id,
            ComparisonLabel.winner,
        )
        .where(ComparisonLabel.task_id == task_id, ComparisonLabel.superseded_at.is_(None))
        .order_by(ComparisonLabel.id)
    )
    return [(i, left, right, winner) for i, left, right, winner in db.execute(query)]


def task_ratings(db: Session, task_id: int) -> dict[str, tuple[Rating, int, int]]:
    """The task's stored ratings: {episode: (rating, comparisons, revision)}."""
    query = select(
        EpisodeRating.episode_id,
        EpisodeRating.mu,
        EpisodeRating.sigma,
        EpisodeRating.comparisons,
        EpisodeRating.revision,
    ).where(EpisodeRating.task_id == task_id)
    return {e: (Rating(mu, sigma), int(n), int(rev)) for e, mu, sigma, n, rev in db.execute(query)}


def _for_task(model: Any, task_id: int) -> Any:
    return (
        select(model)
        .join(Episode, Episode.id == model.episode_id)
        .where(model.superseded_at.is_(None), Episode.task_id == task_id)
    )


def load_markers(
    db: Session, task_id: int, subtasks: Sequence[str], episodes: dict[str, EpisodeInputs]
) -> None:
    """Fill in the markers of ``episodes`` (episodes of the task): the labelers' current
    markers labels, the tutor's presses and the simulator's detections (by subtask index)."""
    for k in db.scalars(_for_task(MarkerLabel, task_id)):
        if k.episode_id in episodes:
            episodes[k.episode_id].markers.append((k.id, list(k.markers)))
    markers = db.execute(
        select(
            SubtaskMarker.episode_id,
            SubtaskMarker.name,
            SubtaskMarker.index,
            SubtaskMarker.t_s,
            SubtaskMarker.source,
        )
        .join(Episode, Episode.id == SubtaskMarker.episode_id)
        .where(Episode.task_id == task_id)
        .order_by(SubtaskMarker.t_s)
    )
    for e, name, index, t_s, source in markers:
        if e not in episodes:
            continue
        if source == "sim":
            # Detections are stored by ordinal; the task's subtask list gives the index.
            k = subtasks.index(name) if name in subtasks else int(index)
            episodes[e].detected_markers.setdefault(k, float(t_s))
        else:
            episodes[e].tutor_markers.setdefault(int(index), float(t_s))


def load_task_inputs(
    db: Session, task_id: int, subtasks: Sequence[str], episode_ids: Sequence[str] | None = None
) -> TaskInputs:
    """The labels of the task's labelable episodes (or of ``episode_ids`` among them).

    The ``episode_reward`` revisions are read first: a label committed after that read
    shows as a newer revision at publication, so its episode stays stale even when its
    label was read too (READ COMMITTED sees later commits from one statement to the next).
    """
    revisions = dict(
        db.execute(
            select(EpisodeReward.episode_id, EpisodeReward.revision).where(
                EpisodeReward.task_id == task_id
            )
        ).all()
    )
    query = select(
        Episode.id, Episode.file_path, Episode.trim_start_s, Episode.trim_end_s, Episode.tutor_id
    ).where(
        Episode.task_id == task_id,
        Episode.deleted_at.is_(None),
        Episode.status.in_([s.value for s in LABELABLE]),
    )
    wanted = None if episode_ids is None else set(episode_ids)
    episodes: dict[str, EpisodeInputs] = {}
    for e, path, start_s, end_s, tutor in db.execute(
        query.order_by(Episode.started_at, Episode.id)
    ):
        if wanted is None or e in wanted:
            episodes[e] = EpisodeInputs(
                e, path, start_s, end_s, tutor, revision=revisions.get(e, 0)
            )

    def rows(model: Any) -> list[Any]:
        return [r for r in db.scalars(_for_task(model, task_id)) if r.episode_id in episodes]

    for m in rows(McqLabel):
        episodes[m.episode_id].mcq.append((m.id, m.rubric_id, dict(m.answers), float(m.score)))
    for q in rows(QualityLabel):
        episodes[q.episode_id].quality.append((q.id, q.quality))
    for t in rows(ThumbsLabel):
        episodes[t.episode_id].thumbs.append((t.id, list(t.events)))
    rubric_ids = {rubric for ep in episodes.values() for _, rubric, _, _ in ep.mcq}
    rubrics = {
        r.id: list(r.questions) for r in db.scalars(select(Rubric).where(Rubric.id.in_(rubric_ids)))
    }
    comparisons = task_comparisons(db, task_id)
    for i, left, right, _ in comparisons:
        for e in (left, right):
            if e in episodes:
                episodes[e].comparison_ids.append(i)
    load_markers(db, task_id, subtasks, episodes)
    ratings = task_ratings(db, task_id)
    return TaskInputs(task_id, list(subtasks), episodes, rubrics, comparisons, ratings)


# --- what a reward job publishes -----------------------------------------------------------


@dataclass(frozen=True)
class RewardRow:
    """One episode's computed reward, as the job publishes it."""

    episode_id: str
    reward: float | None
    breakdown: dict[str, Any]
    snapshot_hash: str
    seen_revision: int


def register_artifact(db: Session, artifact: RewardArtifact) -> RewardArtifact:
    """Insert the artifact of its job, or update the one an earlier attempt registered."""
    row = db.scalar(select(RewardArtifact).where(RewardArtifact.job_id == artifact.job_id))
    if row is None:
        db.add(artifact)
        db.flush()
        return artifact
    for name in ("task_id", "dataset_id", "path", "episode_count", "frame_count"):
        setattr(row, name, getattr(artifact, name))
    row.weights_version = artifact.weights_version
    row.manifest = artifact.manifest
    db.flush()
    return row


def store_rewards(
    db: Session,
    task_id: int,
    rows: Sequence[RewardRow],
    *,
    weights_version: int,
    artifact_id: str,
    computed_at: dt.datetime,
) -> int:
    """Upsert the episodes' rewards. ``stale`` is cleared only where the row's revision is
    still the one the job read; returns how many are left stale (changed meanwhile)."""
    for start in range(0, len(rows), _CHUNK):
        values = [
            {
                "episode_id": r.episode_id,
                "task_id": task_id,
                "reward": r.reward,
                "breakdown": r.breakdown,
                "weights_version": weights_version,
                "snapshot_hash": r.snapshot_hash,
                "artifact_id": artifact_id,
                "computed_at": computed_at,
                "stale": False,
                "revision": r.seen_revision,
            }
            for r in rows[start : start + _CHUNK]
        ]
        stmt = _insert(db, EpisodeReward).values(values)
        stmt = stmt.on_conflict_do_update(
            index_elements=[EpisodeReward.episode_id],
            set_={
                "reward": stmt.excluded.reward,
                "breakdown": stmt.excluded.breakdown,
                "weights_version": stmt.excluded.weights_version,
                "snapshot_hash": stmt.excluded.snapshot_hash,
                "artifact_id": stmt.excluded.artifact_id,
                "computed_at": stmt.excluded.computed_at,
                "stale": case(
                    (EpisodeReward.revision == stmt.excluded.revision, False), else_=True
                ),
            },
        )
        db.execute(stmt)
    ids = [r.episode_id for r in rows]
    left = 0
    for start in range(0, len(ids), _CHUNK):
        left += int(
            db.scalar(
                select(func.count()).where(
                    EpisodeReward.episode_id.in_(ids[start : start + _CHUNK]),
                    EpisodeReward.stale.is_(True),
                )
            )
            or 0
        )
    return left
