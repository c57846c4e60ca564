"""The 3D view through the API: access check, the viewer's page, and its WebSocket relay.

``GET /api/viewer/{robot_id}`` tells a page whether the caller drives or watches the robot.
``GET /viewer/{robot_id}/`` serves viser's web client (embedded by the teleop and robot
pages); the client opens ``/viewer/{robot_id}`` on the same origin, where the user's session
is checked again before the socket is relayed to the viewer process with a fresh ticket.
"""

from __future__ import annotations

import gzip
import html
import importlib.util
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Depends, Request, WebSocket
from fastapi.responses import HTMLResponse, Response
from starlette.concurrency import run_in_threadpool

from backend.auth.dependencies import Principal, RoleGuard, resolve_principal
from backend.auth.models import Role
from backend.auth.revocation import Credential
from backend.dependencies import RedisDep, SessionDep
from backend.teleop.lifetime import SocketLifetime
from backend.viewer import service
from backend.viewer.proxy import relay
from backend.viewer.schemas import ViewerAccess
from kit.errors import DFactoryError, Forbidden, Unavailable
from kit.security_headers import content_security_policy
from viewer import tickets

router = APIRouter(prefix="/api", tags=["viewer"])
client_router = APIRouter(tags=["viewer"])
# Tutors (for their own robot), supervisors and admins; the service narrows it per robot.
ViewerUser = Annotated[Principal, Depends(RoleGuard(Role.tutor, Role.supervisor))]
CLOSE_CODES = {401: 4401, 403: 4403, 404: 4404, 503: 4503}
# viser's single-file client unpacks itself: an inline loader instantiates a WebAssembly
# zstd decoder and injects the app as an inline module and inline styles; the app starts
# workers from blob: and data: URLs, and the embind glue of its WebAssembly modules builds
# functions with Function(). Nothing comes from another origin, and only the teleop and
# robot pages of this origin may frame it.
CLIENT_POLICY = content_security_policy(
    default_src="'self'",
    script_src="'self' 'unsafe-inline' 'unsafe-eval'",
    style_src="'self' 'unsafe-inline'",
    img_src="'self' data: blob:",
    font_src="'self' data:",
    connect_src="'self' data: blob:",
    worker_src="'self' blob: data:",
    frame_ancestors="'self'",
    object_src="'none'",
    base_uri="'none'",
    form_action="'self'",
)
# The refusal page in the frame: one inline style attribute, no scripts.
ERROR_PAGE_POLICY = content_security_policy(
    default_src="'none'", style_src="'unsafe-inline'", frame_ancestors="'self'", base_uri="'none'"
)


def client_path(robot_id: str) -> str:
    return f"/viewer/{quote(robot_id, safe='')}/"


@router.get("/viewer/{robot_id}", response_model=ViewerAccess)
def viewer_access(
    robot_id: str, principal: ViewerUser, db: SessionDep, redis_client: RedisDep
) -> ViewerAccess:
    """Whether the caller drives (assigned tutor) or watches (supervisor, admin) the robot."""
    access = service.view_access(db, redis_client, principal.user, robot_id)
    return ViewerAccess(
        robot_id=robot_id,
        shard=access.shard,
        mode=access.mode,
        client_path=client_path(robot_id),
        viewer_online=service.viewer_for(redis_client, access.shard) is not None,
    )


def _authorize(
    connection: Request | WebSocket, robot_id: str
) -> tuple[service.Access, Credential, str]:
    """Check the session and the robot; returns the access, the credential and the viewer's URL.

    Raises:
        DFactoryError: 401/403/404 as for ``GET /api/viewer/{robot_id}``, 503 without viewer.
    """
    app = connection.app
    with app.state.session_factory() as db:
        principal: Principal = resolve_principal(db, connection, check_csrf=False)
        roles = set(principal.user.roles)
        if not roles & {Role.tutor.value, Role.supervisor.value, Role.admin.value}:
            raise Forbidden("the 3D view needs the tutor, supervisor or admin role")
        access = service.view_access(db, app.state.redis, principal.user, robot_id)
        credential = principal.credential
        db.commit()
    viewer = service.viewer_for(app.state.redis, access.shard)
    if viewer is None:
        raise Unavailable(f"no viewer process serves shard {access.shard}; start `dfactory viewer`")
    return access, credential, viewer.url


@lru_cache(maxsize=1)
def _client_html() -> tuple[bytes, bytes]:
    """viser's single-file web client, plain and gzipped (found without importing viser)."""
    spec = importlib.util.find_spec("viser")
    if spec is None or not spec.submodule_search_locations:
        raise Unavailable("the viser package is not installed")
    page = Path(next(iter(spec.submodule_search_locations))) / "client" / "build" / "index.html"
    raw = page.read_bytes()
    return raw, gzip.compress(raw, compresslevel=6)


def _error_page(exc: DFactoryError) -> HTMLResponse:
    hint = '<a href="/" target="_top">Sign in</a>' if exc.status_code == 401 else ""
    body = (
        "<!doctype html><meta charset=utf-8><title>viewer</title>"
        '<body style="font:15px system-ui;color:#1d232b;padding:24px">'
        f"<p>{html.escape(exc.message)}</p>{hint}</body>"
    )
    return HTMLResponse(
        body, status_code=exc.status_code, headers={"Content-Security-Policy": ERROR_PAGE_POLICY}
    )


@client_router.get("/viewer/{robot_id}/", include_in_schema=False, response_model=None)
async def viewer_client(robot_id: str, request: Request) -> Response:
    try:
        await run_in_threadpool(_authorize, request, robot_id)
    except DFactoryError as exc:
        return _error_page(exc)
    raw, packed = _client_html()
    headers: dict[str, Any] = {
        "Cache-Control": "private, max-age=300",
        "Content-Security-Policy": CLIENT_POLICY,
    }
    if "gzip" in request.headers.get("accept-encoding", ""):
        headers.update({"Content-Encoding": "gzip", "Vary": "Accept-Encoding"})
        return Response(packed, media_type="text/html; charset=utf-8", headers=headers)
    return Response(raw, media_type="text/html; charset=utf-8", headers=headers)


@client_router.websocket("/viewer/{robot_id}")
async def viewer_socket(websocket: WebSocket, robot_id: str) -> None:
    try:
        access, credential, viewer_url = await run_in_threadpool(_authorize, websocket, robot_id)
    except DFactoryError as exc:
        # Accept first so the client sees the close code and reason, not a bare HTTP 403.
        await websocket.accept()
        await websocket.close(code=CLOSE_CODES.get(exc.status_code, 4400), reason=exc.message)
        return
    ticket = tickets.mint(
        websocket.app.state.settings.secret_key, robot_id, credential.user_id, access.mode
    )
    # The view closes (4401) when the credential that opened it ends; a driving view also
    # (4403) when the robot is released, so it never outlives the tutor's turn.
    lifetime = SocketLifetime(
        websocket, credential, drives_robot=robot_id if access.mode == "drive" else None
    )
    await lifetime.start()
    try:
        await relay(websocket, f"{viewer_url}/?ticket={ticket}", lifetime)
    finally:
        await lifetime.stop()
