"""Episode endpoints: search, detail, download, rendered videos, soft delete and trim."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Query
from fastapi.responses import FileResponse

from backend.auth.dependencies import AdminOnly, AnyUser
from backend.auth.models import Role
from backend.dependencies import SessionDep, SettingsDep
from backend.episodes import service
from backend.episodes.schemas import CameraName, EpisodePublic, EpisodesPublic, EpisodeTrim
from kit.errors import Forbidden, NotFound
from kit.pagination import PageParams, page_params
from kit.schemas import DbId, IsoDatetime

router = APIRouter(prefix="/api", tags=["episodes"])
Page = Annotated[PageParams, Depends(page_params)]
STAFF_ROLES = {Role.admin.value, Role.labeler.value, Role.supervisor.value}
NAMES_ROLES = {Role.admin.value, Role.supervisor.value}


def _sees_all(roles: list[str]) -> bool:
    return bool(STAFF_ROLES.intersection(roles))


@router.get(
    "/episodes",
    response_model=EpisodesPublic,
    responses={403: {"description": "deleted=true from a caller who is not an admin"}},
)
def list_episodes(
    principal: AnyUser,
    db: SessionDep,
    page: Page,
    task: str | None = None,
    tutor_id: DbId | None = None,
    robot_id: str | None = None,
    outcome: Literal["success", "failure", "discard"] | None = None,
    mode: Literal["teleop", "policy", "supervised"] | None = None,
    policy_id: Annotated[
        str | None, Query(min_length=1, max_length=36, description="policy episodes of it")
    ] = None,
    status: Literal["recording", "finished", "recovered", "failed", "discarded"] | None = None,
    started_after: Annotated[IsoDatetime | None, Query(description="ISO 8601")] = None,
    started_before: Annotated[IsoDatetime | None, Query(description="ISO 8601")] = None,
    deleted: Annotated[
        bool, Query(description="true: only soft-deleted episodes (admins only)")
    ] = False,
) -> EpisodesPublic:
    """Tutors see their own episodes; labelers, supervisors and admins see every episode.
    Soft-deleted episodes are left out; admins list them with ``deleted=true``."""
    if deleted and Role.admin.value not in principal.user.roles:
        raise Forbidden(
            "only admins can list deleted episodes", detail={"expected": "deleted=false"}
        )
    if not _sees_all(principal.user.roles):
        tutor_id = principal.user.id
    # Labelers label blind: only those who manage tutors (or the tutor, of their own) see names.
    names = bool(NAMES_ROLES.intersection(principal.user.roles)) or not _sees_all(
        principal.user.roles
    )
    items, total = service.list_episodes(
        db,
        service.EpisodeFilter(
            task=task,
            tutor_id=tutor_id,
            robot_id=robot_id,
            outcome=outcome,
            mode=mode,
            policy_id=policy_id,
            status=status,
            started_after=started_after,
            started_before=started_before,
            deleted=deleted,
        ),
        limit=page.limit,
        offset=page.offset,
        tutor_names=names,
    )
    return EpisodesPublic(items=items, total=total)


def _visible(principal: AnyUser, episode_tutor: int | None, episode_id: str) -> None:
    if not _sees_all(principal.user.roles) and episode_tutor != principal.user.id:
        raise NotFound(f"no episode with id {episode_id!r}")


@router.get("/episodes/{episode_id}", response_model=EpisodePublic)
def get_episode(
    episode_id: str, principal: AnyUser, db: SessionDep, settings: SettingsDep
) -> EpisodePublic:
    """The episode, with ``videos`` (camera → URL) once a render job has rendered it."""
    episode, _ = service.get_episode(db, episode_id)
    _visible(principal, episode.tutor_id, episode_id)
    public = service.episode_public(db, episode_id)
    public.videos = service.episode_videos(settings.artifacts_dir, episode_id)
    return public


@router.get("/episodes/{episode_id}/file", response_class=FileResponse)
def download_episode(
    episode_id: str, principal: AnyUser, db: SessionDep, settings: SettingsDep
) -> FileResponse:
    """The MCAP file, streamed. Looked up by id: no client path ever reaches the filesystem."""
    episode, _ = service.get_episode(db, episode_id)
    _visible(principal, episode.tutor_id, episode_id)
    path = service.episode_file(settings.storage_dir, episode)
    return FileResponse(
        path,
        media_type="application/x-mcap",
        filename=f"{episode.id}.mcap",
        headers={"X-Checksum-SHA256": episode.sha256 or ""},
    )


@router.get(
    "/episodes/{episode_id}/videos/{camera}",
    response_class=FileResponse,
    responses={200: {"content": {"video/mp4": {}}, "description": "the rendered MP4"}},
)
def stream_video(
    episode_id: str, camera: CameraName, principal: AnyUser, db: SessionDep, settings: SettingsDep
) -> FileResponse:
    """A camera of the episode rendered by a render job, as MP4 (byte ranges served, so a
    browser can seek). 404 until that camera has been rendered."""
    episode, _ = service.get_episode(db, episode_id)
    _visible(principal, episode.tutor_id, episode_id)
    path = service.video_file(settings.artifacts_dir, episode, camera)
    return FileResponse(path, media_type="video/mp4", filename=f"{episode.id}-{camera}.mp4")


@router.delete("/episodes/{episode_id}", response_model=EpisodePublic)
def delete_episode(episode_id: str, _: AdminOnly, db: SessionDep) -> EpisodePublic:
    """Soft delete: hidden from every other endpoint (detail and file answer 404) and from
    labeling; the file is kept. Deleting again answers the same."""
    episode, _task = service.get_episode(db, episode_id, include_deleted=True)
    service.soft_delete(db, episode)
    return service.episode_public(db, episode_id, include_deleted=True)


@router.post("/episodes/{episode_id}/trim", response_model=EpisodePublic)
def trim_episode(episode_id: str, body: EpisodeTrim, _: AdminOnly, db: SessionDep) -> EpisodePublic:
    episode, _task = service.get_episode(db, episode_id)
    service.trim(db, episode, body.start_s, body.end_s)
    return service.episode_public(db, episode_id)
