"""Replay endpoints: the workcell model, an episode's replay payload and its camera frames.

Replays are read from the episode files (never from the fleet shards) and built once per
file (``ReplayStore``); every later open is a file read. Responses carry an ETag, and a
client that sends it back in ``If-None-Match`` gets 304 with no body.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response

from backend.auth.dependencies import AnyUser
from backend.dependencies import SessionDep, SettingsDep
from backend.episodes import service as episodes
from backend.fleet.models import Task
from backend.replay.dependencies import ReplayStoreDep
from backend.replay.schemas import REPLAY_PAYLOAD_DOC, ReplayModel
from backend.replay.service import BuiltReplay, ReplayStore, check_replayable

router = APIRouter(prefix="/api", tags=["replay"])

MODEL_CACHE_CONTROL = "public, max-age=3600"
# Visibility can change (an episode deleted), so a client asks again on every open; the
# ETag makes the repeat a 304.
PAYLOAD_CACHE_CONTROL = "private, no-cache"
# A camera frame of a file never changes; the URL does not name the file, so not forever.
CAMERA_CACHE_CONTROL = "private, max-age=3600"
NOT_MODIFIED: dict[int | str, dict[str, Any]] = {
    304: {"description": "the client's copy (If-None-Match) is current"}
}
MAX_FRAME = 2**31 - 1


def _matches(request: Request, etag: str) -> bool:
    """Whether ``If-None-Match`` names ``etag`` (weak or strong) or is ``*``."""
    header = request.headers.get("if-none-match")
    if not header:
        return False
    tags = {tag.strip().removeprefix("W/") for tag in header.split(",")}
    return "*" in tags or etag in tags


def _not_modified(etag: str, cache_control: str) -> Response:
    return Response(status_code=304, headers={"ETag": etag, "Cache-Control": cache_control})


def _accepts_gzip(request: Request) -> bool:
    encodings = request.headers.get("accept-encoding", "")
    for part in encodings.split(","):
        name, _, params = part.strip().partition(";")
        if name.strip() in ("gzip", "*") and params.replace(" ", "") not in ("q=0", "q=0.0"):
            return True
    return False


@router.get(
    "/replay/model",
    response_model=ReplayModel,
    responses=NOT_MODIFIED,
)
def replay_model(_: AnyUser, request: Request) -> Response:
    """The Sonny workcell as the replay player draws it: bodies, joints, geoms, the objects,
    the ghost and camera presets. The same for every episode of this code version."""
    from backend.replay.model import fleet_model_etag, fleet_model_json

    etag = fleet_model_etag()
    if _matches(request, etag):
        return _not_modified(etag, MODEL_CACHE_CONTROL)
    return Response(
        fleet_model_json(),
        media_type="application/json",
        headers={"ETag": etag, "Cache-Control": MODEL_CACHE_CONTROL},
    )


def _built_replay(
    episode_id: str, principal: AnyUser, db: SessionDep, settings: SettingsDep, store: ReplayStore
) -> BuiltReplay:
    episode, _task = episodes.get_episode(db, episode_id)
    check_replayable(episode, principal.user.roles, principal.user.id)
    path = episodes.episode_file(settings.storage_dir, episode)

    def subtasks() -> list[str]:
        task = db.get(Task, episode.task_id)
        return list(task.subtasks) if task is not None else []

    return store.ensure(episode.id, path, subtasks)


@router.get(
    "/episodes/{episode_id}/replay",
    response_class=Response,
    responses={
        200: {
            "description": REPLAY_PAYLOAD_DOC,
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
        },
        **NOT_MODIFIED,
        409: {"description": "the episode is still recording, or its file cannot be read"},
    },
)
def episode_replay(
    episode_id: str,
    principal: AnyUser,
    db: SessionDep,
    settings: SettingsDep,
    store: ReplayStoreDep,
    request: Request,
    blind: Annotated[
        bool, Query(description="true: without the tutor and the outcome (comparisons)")
    ] = False,
) -> Response:
    """The episode's replay, read from its file: frame times, joint positions, object poses,
    targets and grippers per frame, and its events, subtask markers and cameras. Labelers,
    supervisors and admins replay every episode, a tutor their own."""
    built = _built_replay(episode_id, principal, db, settings, store)
    etag = built.etag(blind)
    if _matches(request, etag):
        return _not_modified(etag, PAYLOAD_CACHE_CONTROL)
    gzipped = _accepts_gzip(request)
    headers = {"ETag": etag, "Cache-Control": PAYLOAD_CACHE_CONTROL, "Vary": "Accept-Encoding"}
    if gzipped:
        headers["Content-Encoding"] = "gzip"
    return Response(
        store.payload(built, blind=blind, gzipped=gzipped),
        media_type="application/octet-stream",
        headers=headers,
    )


@router.get(
    "/episodes/{episode_id}/replay/camera/{name}",
    response_class=Response,
    responses={
        200: {
            "description": "the camera frame (JPEG, or the format it was recorded in)",
            "content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}},
        },
        **NOT_MODIFIED,
        409: {"description": "the episode is still recording, or its file cannot be read"},
    },
)
def episode_camera_frame(
    episode_id: str,
    name: str,
    principal: AnyUser,
    db: SessionDep,
    settings: SettingsDep,
    store: ReplayStoreDep,
    request: Request,
    frame: Annotated[
        int, Query(ge=0, le=MAX_FRAME, description="replay frame; the nearest camera frame")
    ] = 0,
) -> Response:
    """The recorded image of camera ``name`` nearest in time to replay frame ``frame``
    (the replay payload lists the cameras and their frame times)."""
    built = _built_replay(episode_id, principal, db, settings, store)
    image = store.camera_image(built, name, frame)
    etag = f'"{built.digest[:16]}-{name}-{image.index}"'
    if _matches(request, etag):
        return _not_modified(etag, CAMERA_CACHE_CONTROL)
    return Response(
        image.data,
        media_type=f"image/{image.format}",
        headers={"ETag": etag, "Cache-Control": CAMERA_CACHE_CONTROL},
    )
