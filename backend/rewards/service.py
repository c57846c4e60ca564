"""Reward rules for the API: the rating ladder, versioned weights, episode rewards with
their track, the artifact registry, and the params of the two reward jobs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.datasets import service as datasets_service
from backend.episodes.models import Episode
from backend.fleet import service as fleet_service
from backend.fleet.models import Task
from backend.rewards import repository, updates
from backend.rewards import schemas as s
from backend.rewards.fusion import DEFAULT_WEIGHTS
from backend.rewards.models import EpisodeRating, EpisodeReward, RewardArtifact, RewardWeights
from backend.rewards.ratings import rescale
from kit.errors import Conflict, NotFound
from kit.pagination import PageParams

# The ladder's interval: ±1.96 standard errors (95 % under a normal posterior).
INTERVAL_Z = 1.96


# --- job params ----------------------------------------------------------------------------


def prepare_reward_params(db: Session, params: s.RewardJobParams) -> dict[str, Any]:
    """Resolve a ``rewards`` job's task or dataset; returns what the job row stores.

    Raises:
        NotFound: an unknown task or dataset.
    """
    stored = params.model_dump(mode="json")
    if params.dataset_id is not None:
        dataset = datasets_service.get_dataset(db, params.dataset_id)
        task = db.get(Task, dataset.task_id)
        assert task is not None  # a dataset's task is a foreign key
        stored.update(dataset_path=dataset.path)
    else:
        assert params.task is not None
        task = fleet_service.get_task_by_name(db, params.task)
    stored.update(task=task.name, task_id=task.id)
    return stored


def prepare_refit_params(db: Session, params: s.RatingRefitParams) -> dict[str, Any]:
    """Resolve a ``rating_refit`` job's task. Raises NotFound for an unknown task."""
    task = fleet_service.get_task_by_name(db, params.task)
    return {"task": task.name, "task_id": task.id}


# --- ratings -------------------------------------------------------------------------------


def ratings_ladder(
    db: Session, task: Task, page: PageParams, *, with_tutor: bool
) -> s.RatingsPublic:
    """The task's rated episodes, strongest first (``tutor_id`` only ``with_tutor``)."""
    base = (
        select(EpisodeRating, Episode.tutor_id)
        .join(Episode, Episode.id == EpisodeRating.episode_id)
        .where(EpisodeRating.task_id == task.id, Episode.deleted_at.is_(None))
    )
    total = db.scalar(select(func.count()).select_from(base.subquery())) or 0
    rows = db.execute(
        base.order_by(EpisodeRating.mu.desc(), EpisodeRating.episode_id)
        .limit(page.limit)
        .offset(page.offset)
    ).all()
    items = []
    for k, (rating, tutor_id) in enumerate(rows):
        spread = INTERVAL_Z * rating.sigma
        low, mid, high = rescale(np.array([rating.mu - spread, rating.mu, rating.mu + spread]))
        items.append(
            s.RatingEntry(
                episode_id=rating.episode_id,
                rank=page.offset + k + 1,
                mu=rating.mu,
                sigma=rating.sigma,
                score=float(mid),
                score_low=float(low),
                score_high=float(high),
                comparisons=rating.comparisons,
                method=rating.method,  # type: ignore[arg-type]
                updated_at=rating.updated_at,
                tutor_id=tutor_id if with_tutor else None,
            )
        )
    return s.RatingsPublic(task=task.name, items=items, total=total)


# --- weights -------------------------------------------------------------------------------


def _version_public(row: RewardWeights) -> s.RewardWeightsVersion:
    return s.RewardWeightsVersion(
        version=row.version,
        weights=dict(row.weights),
        created_by=row.created_by,
        created_at=row.created_at,
    )


def weights_public(db: Session, task: Task) -> s.RewardWeightsPublic:
    """The task's current weights and every stored version."""
    version, weights, row = repository.current_weights(db, task.id)
    return s.RewardWeightsPublic(
        task=task.name,
        version=version,
        weights=weights,
        created_by=row.created_by if row is not None else None,
        created_at=row.created_at if row is not None else None,
        versions=[_version_public(r) for r in repository.weight_versions(db, task.id)],
    )


def create_weights(
    db: Session, task: Task, body: s.RewardWeightsCreate, user_id: int
) -> s.RewardWeightsPublic:
    """Store the next version of the task's weights. Existing rewards keep the version they
    were computed with and turn stale; the debounced reward job recomputes them.

    Raises:
        Conflict: another version was stored at the same moment; send it again.
    """
    version, _, row = repository.current_weights(db, task.id)
    if row is None:
        # The implicit unit weights become the stored version 1 they stood for.
        unit = dict(DEFAULT_WEIGHTS)
        db.add(RewardWeights(task_id=task.id, version=1, weights=unit, created_by=None))
    db.add(
        RewardWeights(
            task_id=task.id,
            version=version + 1,
            weights={"mcq": body.mcq, "comparison": body.comparison, "quality": body.quality},
            created_by=user_id,
        )
    )
    try:
        db.flush()
    except IntegrityError as exc:
        raise Conflict(
            f"another weights version of {task.name} was stored at the same moment; send again"
        ) from exc
    updates.weights_changed(db, task.id, task.name)
    return weights_public(db, task)


# --- episode rewards -----------------------------------------------------------------------


def _track(storage_dir: Path, artifact: RewardArtifact, episode_id: str) -> s.RewardTrack | None:
    import pyarrow.parquet as pq

    path = (storage_dir / artifact.path / "rewards.parquet").resolve()
    if not path.is_file() or not path.is_relative_to(storage_dir.resolve()):
        return None
    table = pq.read_table(
        path,
        columns=["frame_index", "t_s", "r_prog", "r"],
        filters=[("episode_id", "==", episode_id)],
    )
    if table.num_rows == 0:
        return None
    return s.RewardTrack(
        artifact_id=artifact.id,
        dataset_id=artifact.dataset_id,
        frame_index=table["frame_index"].to_pylist(),
        t_s=table["t_s"].to_pylist(),
        r_prog=table["r_prog"].to_pylist(),
        r=table["r"].to_pylist(),
    )


def episode_reward(
    db: Session, episode: Episode, task: str, storage_dir: Path, *, with_track: bool
) -> s.EpisodeRewardPublic:
    """The episode's latest R, breakdown and staleness, and its track from the artifact
    that computed it (``with_track``)."""
    row = db.get(EpisodeReward, episode.id)
    if row is None:
        return s.EpisodeRewardPublic(
            episode_id=episode.id,
            task=task,
            reward=None,
            stale=False,
            computed_at=None,
            weights_version=None,
            breakdown=None,
            track=None,
        )
    track = None
    if with_track and row.artifact_id is not None and row.reward is not None:
        artifact = db.get(RewardArtifact, row.artifact_id)
        if artifact is not None:
            track = _track(storage_dir, artifact, episode.id)
    return s.EpisodeRewardPublic(
        episode_id=episode.id,
        task=task,
        reward=row.reward,
        stale=row.stale,
        computed_at=row.computed_at,
        weights_version=row.weights_version,
        breakdown=row.breakdown,
        track=track,
    )


def list_rewards(
    db: Session, task: Task, page: PageParams, *, stale: bool | None = None
) -> s.EpisodeRewardsPublic:
    """The task's episode rewards, highest R first (not yet computed last)."""
    query = (
        select(EpisodeReward)
        .join(Episode, Episode.id == EpisodeReward.episode_id)
        .where(EpisodeReward.task_id == task.id, Episode.deleted_at.is_(None))
    )
    if stale is not None:
        query = query.where(EpisodeReward.stale.is_(stale))
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = db.scalars(
        query.order_by(
            EpisodeReward.reward.is_(None), EpisodeReward.reward.desc(), EpisodeReward.episode_id
        )
        .limit(page.limit)
        .offset(page.offset)
    )
    items = [s.EpisodeRewardSummary.model_validate(r) for r in rows]
    return s.EpisodeRewardsPublic(task=task.name, items=items, total=total)


# --- artifacts -----------------------------------------------------------------------------


def artifact_public(row: RewardArtifact) -> s.RewardArtifactPublic:
    return s.RewardArtifactPublic(
        id=row.id,
        job_id=row.job_id,
        task_id=row.task_id,
        dataset_id=row.dataset_id,
        path=row.path,
        episode_count=row.episode_count,
        frame_count=row.frame_count,
        weights_version=row.weights_version,
        manifest=row.manifest,
        created_at=row.created_at,
        files=list(s.ARTIFACT_FILES),
    )


def get_artifact(db: Session, artifact_id: str) -> RewardArtifact:
    """Raises NotFound when there is no reward artifact with that id."""
    row = db.get(RewardArtifact, artifact_id)
    if row is None:
        raise NotFound(f"no reward artifact with id {artifact_id!r}")
    return row


def list_artifacts(
    db: Session, page: PageParams, *, task: Task | None = None, job_id: str | None = None
) -> s.RewardArtifactsPublic:
    """Reward artifacts, newest first, of one task or one job."""
    query = select(RewardArtifact)
    if task is not None:
        query = query.where(RewardArtifact.task_id == task.id)
    if job_id is not None:
        query = query.where(RewardArtifact.job_id == job_id)
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = db.scalars(
        query.order_by(RewardArtifact.created_at.desc(), RewardArtifact.id)
        .limit(page.limit)
        .offset(page.offset)
    )
    return s.RewardArtifactsPublic(items=[artifact_public(r) for r in rows], total=total)


def artifact_file(storage_dir: Path, row: RewardArtifact, name: str) -> Path:
    """The path of one of the artifact's files (``schemas.ARTIFACT_FILES``).

    Raises:
        NotFound: an unknown name, or the file is gone.
    """
    if name not in s.ARTIFACT_FILES:
        raise NotFound(f"no file {name!r}", detail={"expected": list(s.ARTIFACT_FILES)})
    root = storage_dir.resolve()
    path = (root / row.path / name).resolve()
    if not path.is_relative_to(root) or not path.is_file():
        raise NotFound(f"reward artifact {row.id} has no {name} on disk")
    return path
