"""The body of the ``velocity_normalization`` job: episodes from the database, a dataset out.

It re-fetches the episode rows the job was submitted with, their subtask markers (labelers'
corrections > tutor's presses > detections, as the reward job chooses them) and the reward
artifact the job was given, builds the dataset in a staging folder (`build_vn_dataset`),
and hands `run_job` a publish step that renames the folder into
``{artifacts_dir}/datasets/{dataset_id}`` and registers its ``dataset`` row in the same
transaction that marks the job succeeded.

Rewards: a ``rewards`` artifact computed for this very dataset (a re-run of the job after a
reward job over its dataset) is joined on the dataset's frames; otherwise the artifact the
job was submitted with, computed at the recorded frames, is read at the selected frames.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from backend.datasets import service as datasets_service
from backend.db import session_scope
from backend.episodes.models import Episode
from backend.fleet.models import Task
from backend.rewards.assemble import EpisodeInputs, chosen_markers
from backend.rewards.models import RewardArtifact
from backend.rewards.repository import load_markers
from workers.datasets.frame_labels import RewardTracks, read_reward_tracks
from workers.datasets.publish import dataset_id_for, make_durable, publish_dir, staging_dir
from workers.datasets.vn_dataset import DatasetBuild, EpisodeSource, Progress, build_vn_dataset
from workers.runtime import JobContext, JobInputError, JobOutcome
from workers.vn import VNParams

DATASETS_SUBDIR = "datasets"
_ID_CHUNK = 500


def episode_sources(
    db: Session, storage_dir: Path, episode_ids: list[str]
) -> tuple[list[EpisodeSource], list[dict[str, str]]]:
    """Files, trim windows and modes of the episodes, in the given order, and those that
    have gone (with why). ``Episode.file_path`` is relative to the storage dir; one that
    leads outside it is refused.
    """
    root = storage_dir.resolve()
    found: dict[str, tuple[str | None, float | None, float | None, str | None]] = {}
    columns = (Episode.id, Episode.file_path, Episode.trim_start_s, Episode.trim_end_s)
    for start in range(0, len(episode_ids), _ID_CHUNK):
        rows = db.execute(
            select(*columns, Episode.mode).where(
                Episode.id.in_(episode_ids[start : start + _ID_CHUNK]),
                Episode.deleted_at.is_(None),
            )
        )
        found.update({row[0]: (row[1], row[2], row[3], row[4]) for row in rows})
    sources, gone = [], []
    for episode_id in episode_ids:
        relative, start_s, end_s, mode = found.get(episode_id, (None, None, None, None))
        if relative is None:
            gone.append({"episode_id": episode_id, "reason": "episode deleted or has no file"})
            continue
        path = (root / relative).resolve()
        if not path.is_relative_to(root):
            gone.append({"episode_id": episode_id, "reason": "file path outside the storage"})
            continue
        sources.append(EpisodeSource(episode_id, path, start_s, end_s, mode))
    return sources, gone


def episode_markers(
    db: Session, task_id: int, subtasks: list[str], episode_ids: list[str]
) -> dict[str, dict[int, float]]:
    """Each episode's chosen markers ``{subtask index: t_s}`` (`chosen_markers`)."""
    episodes = {e: EpisodeInputs(e) for e in episode_ids}
    load_markers(db, task_id, subtasks, episodes)
    return {e: chosen_markers(inputs, len(subtasks))[0] for e, inputs in episodes.items()}


def _reward_artifact(
    db: Session, dataset_id: str, given: str | None
) -> tuple[str, str, str] | None:
    """(id, path, "recorded" | "dataset") of the artifact the dataset's rewards come from."""
    artifact = _pick_artifact(db, dataset_id, given)
    if artifact is None:
        return None
    return artifact.id, artifact.path, "recorded" if artifact.dataset_id is None else "dataset"


def _pick_artifact(db: Session, dataset_id: str, given: str | None) -> RewardArtifact | None:
    own = db.scalar(
        select(RewardArtifact)
        .where(RewardArtifact.dataset_id == dataset_id)
        .order_by(RewardArtifact.created_at.desc(), RewardArtifact.id)
        .limit(1)
    )
    if own is not None:
        return own
    if given is None:
        return None
    artifact = db.get(RewardArtifact, given)
    if artifact is None:
        raise JobInputError(f"reward artifact {given} no longer exists")
    return artifact


def _reward_tracks(
    storage_dir: Path, artifact: tuple[str, str, str] | None, episode_ids: list[str]
) -> RewardTracks | None:
    if artifact is None:
        return None
    artifact_id, path, frames = artifact
    root = storage_dir.resolve()
    folder = (root / path).resolve()
    if not folder.is_relative_to(root):
        raise JobInputError(f"reward artifact {artifact_id} lies outside the storage")
    try:
        return read_reward_tracks(folder, artifact_id, frames, episode_ids)
    except (OSError, ValueError) as exc:
        raise JobInputError(f"reward artifact {artifact_id} cannot be read: {exc}") from None


def build_dataset(
    sessions: sessionmaker[Session],
    storage_dir: Path,
    params: Mapping[str, Any],
    out_dir: Path,
    *,
    dataset_id: str,
    job_id: str,
    progress: Progress,
) -> tuple[DatasetBuild, list[EpisodeSource]]:
    """Build the dataset of a VN job's ``params`` (as `prepare_vn_params` stored them) into
    the empty folder ``out_dir``; returns the build and the episodes it read. Raises what
    `build_vn_dataset` raises, and JobInputError when the task or every episode is gone."""
    vn_params = VNParams.from_dict(params["vn"])
    episode_ids = list(params["episode_ids"])
    for db in session_scope(sessions):
        sources, gone = episode_sources(db, storage_dir, episode_ids)
        task = db.get(Task, int(params["task_id"]))
        if task is None:
            raise JobInputError(f"task {params.get('task')!r} no longer exists")
        subtasks = list(task.subtasks)
        markers = episode_markers(db, task.id, subtasks, [s.episode_id for s in sources])
        artifact = _reward_artifact(db, dataset_id, params.get("reward_artifact_id"))
    if not sources:
        raise JobInputError(f"all {len(gone)} episodes of the job are gone: {gone[:3]}")
    rewards = _reward_tracks(storage_dir, artifact, episode_ids)
    progress(0.0, f"reading {len(sources)} episodes")
    build = build_vn_dataset(
        sources,
        vn_params,
        out_dir,
        name=params["name"],
        task=params["task"],
        dataset_id=dataset_id,
        job_id=job_id,
        progress=progress,
        skipped=gone,
        selection=str(params.get("selection", "vn")),
        subtasks=subtasks,
        markers=markers,
        rewards=rewards,
    )
    return build, sources


def run_vn_job(ctx: JobContext) -> JobOutcome:
    """Build the job's dataset; see the module docstring. Raises what the build raises."""
    params = ctx.params
    dataset_id = dataset_id_for(ctx.job_id)
    root = ctx.settings.artifacts_dir / DATASETS_SUBDIR
    staging = staging_dir(root, dataset_id, ctx.attempt)
    try:
        build, _sources = build_dataset(
            ctx.sessions,
            ctx.settings.storage_dir,
            params,
            staging,
            dataset_id=dataset_id,
            job_id=ctx.job_id,
            progress=ctx.report,
        )
        # Before the final transaction, so the job row is locked only for the rename.
        make_durable(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / dataset_id
    relative = final.relative_to(ctx.settings.storage_dir).as_posix()

    def publish(db: Session) -> None:
        publish_dir(staging, final)
        datasets_service.register_dataset(
            db,
            dataset_id=dataset_id,
            job_id=ctx.job_id,
            name=params["name"],
            task_id=int(params["task_id"]),
            episode_count=build.episode_count,
            frame_count=build.frame_count,
            path=relative,
            manifest=build.manifest,
        )

    result = {**build.result, "path": relative}
    return JobOutcome(
        result=result,
        publish=publish,
        discard=lambda: shutil.rmtree(staging, ignore_errors=True),
    )
