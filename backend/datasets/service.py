"""Dataset rules: which episodes a VN job reads, and the registry of published datasets."""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.datasets.models import Dataset
from backend.datasets.schemas import VNJobParams
from backend.episodes.models import Episode, EpisodeStatus
from backend.episodes.service import EpisodeFilter, filter_episodes
from backend.fleet import service as fleet_service
from backend.rewards.models import RewardArtifact
from kit.errors import InvalidInput, NotFound
from kit.pagination import PageParams

# Episodes a dataset may be built from: complete files, not discarded or deleted.
USABLE_STATUSES = (EpisodeStatus.finished, EpisodeStatus.recovered)
_FILTERS = ("tutor_id", "robot_id", "outcome", "started_after", "started_before", "limit")


def prepare_vn_params(db: Session, params: VNJobParams) -> dict[str, Any]:
    """Check a VN job's task and episode filter and resolve the filter to episode ids
    (of the episodes recorded in one of ``params.modes``).

    Returns the params to store on the job: the request with defaults filled in,
    ``task_id``, a dataset ``name``, ``episode_ids`` in start order and the
    ``reward_artifact_id`` its frames take rewards from (`reward_artifact_for`).
    Raises NotFound for an unknown task, reward artifact or episode ids that are not usable
    episodes of the task, InvalidInput when the filter matches no episode or the artifact
    is not one of the task's at its recorded frames.
    """
    task = fleet_service.get_task_by_name(db, params.task)
    query = select(Episode.id).where(
        Episode.task_id == task.id,
        Episode.status.in_(USABLE_STATUSES),
        Episode.deleted_at.is_(None),
        Episode.file_path.is_not(None),
        Episode.mode.in_(params.modes),
    )
    if params.episode_ids is not None:
        query = query.where(Episode.id.in_(params.episode_ids))
    query = filter_episodes(
        query,
        EpisodeFilter(
            tutor_id=params.tutor_id,
            robot_id=params.robot_id,
            outcome=params.outcome,
            started_after=params.started_after,
            started_before=params.started_before,
        ),
    )
    query = query.order_by(Episode.started_at, Episode.id).limit(params.limit)
    episode_ids = list(db.scalars(query))
    usable = (
        f"finished or recovered episodes of task {task.name!r} that have a file "
        f"and mode {' or '.join(params.modes)}"
    )
    only_ids = all(getattr(params, name) is None for name in _FILTERS)
    if params.episode_ids is not None and only_ids:
        missing = sorted(set(params.episode_ids) - set(episode_ids))
        if missing:
            raise NotFound(
                f"{len(missing)} of the episode_ids are not {usable}: {missing[:10]}",
                detail={"field": "params.episode_ids", "missing": missing[:100]},
            )
    if not episode_ids:
        given = params.model_dump(mode="json", include={"episode_ids", "modes", *_FILTERS})
        raise InvalidInput(
            f"the episode filter matches none of the {usable}",
            detail={"filter": {k: v for k, v in given.items() if v is not None}},
        )
    artifact = reward_artifact_for(db, task.id, params.reward_artifact_id)
    stored = params.model_dump(mode="json")
    label = "VN" if params.selection == "vn" else "uniform"
    stored.update(
        task=task.name,
        task_id=task.id,
        name=params.name or f"{task.name} {label} {stored['vn']['rate_hz']:g} Hz",
        episode_ids=episode_ids,
        reward_artifact_id=None if artifact is None else artifact.id,
    )
    return stored


def reward_artifact_for(
    db: Session, task_id: int, artifact_id: str | None
) -> RewardArtifact | None:
    """The rewards artifact a new dataset of the task takes its reward track from: the one
    given, else the task's newest one computed at the recorded frames (None: there is none).

    Raises NotFound for an unknown id, InvalidInput for an artifact of another task or one
    computed at a dataset's frames.
    """
    if artifact_id is None:
        return db.scalar(
            select(RewardArtifact)
            .where(RewardArtifact.task_id == task_id, RewardArtifact.dataset_id.is_(None))
            .order_by(RewardArtifact.created_at.desc(), RewardArtifact.id)
            .limit(1)
        )
    artifact = db.get(RewardArtifact, artifact_id)
    if artifact is None:
        raise NotFound(
            f"no reward artifact with id {artifact_id!r}",
            detail={"field": "params.reward_artifact_id"},
        )
    if artifact.task_id != task_id:
        raise InvalidInput(
            f"reward artifact {artifact_id} is of another task",
            detail={"field": "params.reward_artifact_id", "expected": "an artifact of the task"},
        )
    if artifact.dataset_id is not None:
        raise InvalidInput(
            f"reward artifact {artifact_id} was computed at dataset {artifact.dataset_id}'s "
            "frames; a new dataset needs one computed at the recorded frames",
            detail={
                "field": "params.reward_artifact_id",
                "expected": "a rewards job of the task (params.task), not of a dataset",
            },
        )
    return artifact


def register_dataset(
    db: Session,
    *,
    dataset_id: str,
    job_id: str,
    name: str,
    task_id: int,
    episode_count: int,
    frame_count: int,
    path: str,
    manifest: dict[str, Any],
) -> Dataset:
    """Insert the dataset of ``job_id``, or update it when the job published one before."""
    dataset = db.scalar(select(Dataset).where(Dataset.job_id == job_id))
    if dataset is None:
        dataset = Dataset(id=dataset_id, job_id=job_id)
        db.add(dataset)
    dataset.name = name
    dataset.task_id = task_id
    dataset.episode_count = episode_count
    dataset.frame_count = frame_count
    dataset.path = path
    dataset.manifest = manifest
    db.flush()
    return dataset


def get_dataset(db: Session, dataset_id: str) -> Dataset:
    """Raises NotFound when there is no dataset with that id."""
    dataset = db.get(Dataset, dataset_id)
    if dataset is None:
        raise NotFound(f"no dataset with id {dataset_id!r}")
    return dataset


def list_datasets(
    db: Session, page: PageParams, *, task: str | None = None, job_id: str | None = None
) -> tuple[list[Dataset], int]:
    """Datasets, newest first, optionally of one task (by name) or one job."""
    query = select(Dataset)
    if task is not None:
        query = query.where(Dataset.task_id == fleet_service.get_task_by_name(db, task).id)
    if job_id is not None:
        query = query.where(Dataset.job_id == job_id)
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = db.scalars(
        query.order_by(Dataset.created_at.desc(), Dataset.id).limit(page.limit).offset(page.offset)
    )
    return list(rows), total
