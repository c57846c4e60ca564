"""Episode queries: filtered listing, detail, the file a download may serve, and the
rendered videos (`render` jobs: submission and the files they leave)."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.db import utcnow
from backend.episodes.models import Episode, SubtaskMarker
from backend.episodes.schemas import (
    CAMERAS,
    EpisodePublic,
    RenderJobParams,
    SubtaskMarkerPublic,
)
from backend.fleet.models import Task
from kit.errors import InvalidInput, NotFound

AnySelect = TypeVar("AnySelect", bound="Select[*tuple[Any, ...]]")
# Rendered videos live in {artifacts_dir}/renders/{episode_id}/{camera}.mp4.
RENDERS_SUBDIR = "renders"


@dataclass(frozen=True)
class EpisodeFilter:
    task: str | None = None
    tutor_id: int | None = None
    robot_id: str | None = None
    outcome: str | None = None
    mode: str | None = None
    policy_id: str | None = None
    status: str | None = None
    started_after: dt.datetime | None = None
    started_before: dt.datetime | None = None
    # False: live episodes only; True: soft-deleted ones only.
    deleted: bool = False


def filter_episodes(query: AnySelect, f: EpisodeFilter) -> AnySelect:
    """Narrow any query over ``episode`` by the filter (no join needed)."""
    if f.task is not None:
        query = query.where(Episode.task_id.in_(select(Task.id).where(Task.name == f.task)))
    if f.tutor_id is not None:
        query = query.where(Episode.tutor_id == f.tutor_id)
    if f.robot_id is not None:
        query = query.where(Episode.robot_id == f.robot_id)
    if f.outcome is not None:
        query = query.where(Episode.outcome == f.outcome)
    if f.mode is not None:
        query = query.where(Episode.mode == f.mode)
    if f.policy_id is not None:
        query = query.where(Episode.policy_id == f.policy_id)
    if f.status is not None:
        query = query.where(Episode.status == f.status)
    if f.started_after is not None:
        query = query.where(Episode.started_at >= f.started_after)
    if f.started_before is not None:
        query = query.where(Episode.started_at < f.started_before)
    if f.deleted:
        query = query.where(Episode.deleted_at.is_not(None))
    else:
        query = query.where(Episode.deleted_at.is_(None))
    return query


def duration_s(episode: Episode) -> float | None:
    """Recorded length in [s], None while recording."""
    if episode.ended_at is None:
        return None
    return (episode.ended_at - episode.started_at).total_seconds()


def to_public(
    episode: Episode, task: str, markers: list[SubtaskMarker], tutor_name: str | None = None
) -> EpisodePublic:
    duration = duration_s(episode)
    return EpisodePublic(
        id=episode.id,
        robot_id=episode.robot_id,
        task=task,
        tutor_id=episode.tutor_id,
        tutor_name=tutor_name,
        mode=episode.mode,
        policy_id=episode.policy_id,
        policy_version=episode.policy_version,
        status=episode.status,
        outcome=episode.outcome,
        seed=episode.seed,
        started_at=episode.started_at,
        ended_at=episode.ended_at,
        duration_s=duration,
        bytes=episode.bytes,
        sha256=episode.sha256,
        frame_count=episode.frame_count,
        summary=episode.summary,
        markers=[SubtaskMarkerPublic.model_validate(m) for m in markers],
        trim_start_s=episode.trim_start_s,
        trim_end_s=episode.trim_end_s,
        deleted=episode.deleted_at is not None,
        download_url=f"/api/episodes/{episode.id}/file" if episode.file_path else None,
    )


def _markers(db: Session, ids: list[str]) -> dict[str, list[SubtaskMarker]]:
    found: dict[str, list[SubtaskMarker]] = {i: [] for i in ids}
    if ids:
        query = select(SubtaskMarker).where(SubtaskMarker.episode_id.in_(ids))
        for marker in db.scalars(query.order_by(SubtaskMarker.source, SubtaskMarker.index)):
            found[marker.episode_id].append(marker)
    return found


def _tutor_names(db: Session, tutor_ids: set[int]) -> dict[int, str]:
    if not tutor_ids:
        return {}
    query = select(User.id, User.username).where(User.id.in_(tutor_ids))
    return {user_id: username for user_id, username in db.execute(query).all()}


def list_episodes(
    db: Session, f: EpisodeFilter, *, limit: int, offset: int, tutor_names: bool = False
) -> tuple[list[EpisodePublic], int]:
    """A page of the episodes ``f`` selects, newest first, and their total; with
    ``tutor_names`` each carries its tutor's username."""
    base = select(Episode, Task.name).join(Task, Task.id == Episode.task_id)
    query = filter_episodes(base, f)
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = db.execute(
        query.order_by(Episode.started_at.desc(), Episode.id).limit(limit).offset(offset)
    ).all()
    markers = _markers(db, [row[0].id for row in rows])
    names = (
        _tutor_names(db, {ep.tutor_id for ep, _ in rows if ep.tutor_id is not None})
        if tutor_names
        else {}
    )
    items = [
        to_public(ep, task, markers[ep.id], None if ep.tutor_id is None else names.get(ep.tutor_id))
        for ep, task in rows
    ]
    return items, total


def get_episode(
    db: Session, episode_id: str, *, include_deleted: bool = False
) -> tuple[Episode, str]:
    """The episode and its task name.

    Raises:
        NotFound: no such episode, or it is soft-deleted (unless `include_deleted`).
    """
    query = (
        select(Episode, Task.name)
        .join(Task, Task.id == Episode.task_id)
        .where(Episode.id == episode_id)
    )
    if not include_deleted:
        query = query.where(Episode.deleted_at.is_(None))
    row = db.execute(query).first()
    if row is None:
        raise NotFound(f"no episode with id {episode_id!r}")
    return row[0], row[1]


def episode_public(db: Session, episode_id: str, *, include_deleted: bool = False) -> EpisodePublic:
    episode, task = get_episode(db, episode_id, include_deleted=include_deleted)
    return to_public(episode, task, _markers(db, [episode_id])[episode_id])


def episode_file(storage_dir: Path, episode: Episode) -> Path:
    """The episode's file on disk, resolved inside the storage dir.

    Raises:
        NotFound: the episode has no file, or the stored path escapes the storage dir.
    """
    if not episode.file_path:
        raise NotFound(f"episode {episode.id} has no file (status {episode.status})")
    root = storage_dir.resolve()
    path = (root / episode.file_path).resolve()
    if not path.is_relative_to(root) or not path.is_file():
        raise NotFound(f"the file of episode {episode.id} is missing")
    return path


def soft_delete(db: Session, episode: Episode) -> None:
    episode.deleted_at = episode.deleted_at or utcnow()
    db.flush()


def trim(db: Session, episode: Episode, start_s: float, end_s: float) -> None:
    duration = duration_s(episode)
    if duration is not None and start_s >= duration:
        raise InvalidInput(
            f"start_s {start_s} is past the episode's end",
            detail={"expected": f"0 <= start_s < {duration:.3f}"},
        )
    episode.trim_start_s, episode.trim_end_s = start_s, end_s
    db.flush()


def video_url(episode_id: str, camera: str) -> str:
    return f"/api/episodes/{episode_id}/videos/{camera}"


def _renders_dir(artifacts_dir: Path, episode_id: str) -> Path | None:
    root = (artifacts_dir / RENDERS_SUBDIR).resolve()
    folder = (root / episode_id).resolve()
    return folder if folder.parent == root else None


def episode_videos(artifacts_dir: Path, episode_id: str) -> dict[str, str]:
    """Camera → URL of each rendered video of the episode (empty when none)."""
    folder = _renders_dir(artifacts_dir, episode_id)
    if folder is None:
        return {}
    return {
        camera: video_url(episode_id, camera)
        for camera in CAMERAS
        if (folder / f"{camera}.mp4").is_file()
    }


def video_file(artifacts_dir: Path, episode: Episode, camera: str) -> Path:
    """The rendered MP4 of ``camera``.

    Raises:
        NotFound: that camera of the episode has not been rendered (submit a render job).
    """
    folder = _renders_dir(artifacts_dir, episode.id)
    path = folder / f"{camera}.mp4" if folder is not None else None
    if path is None or not path.is_file():
        raise NotFound(
            f"episode {episode.id} has no {camera} video; render it with a render job",
            detail={"expected": f"one of {sorted(episode_videos(artifacts_dir, episode.id))}"},
        )
    return path


def prepare_render_params(db: Session, params: RenderJobParams) -> dict[str, Any]:
    """What a render job's row stores. Raises NotFound (no such episode) or InvalidInput
    (the episode has no file yet)."""
    episode, _task = get_episode(db, params.episode_id)
    if not episode.file_path:
        raise InvalidInput(
            f"episode {episode.id} has no file (status {episode.status}); "
            "render it once it has finished",
            detail={"expected": "an episode with a recorded file"},
        )
    return {
        "episode_id": episode.id,
        "file_path": episode.file_path,
        "cameras": list(params.cameras),
        "fps": params.fps,
        "width": params.width,
        "height": params.height,
    }
