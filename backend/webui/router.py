"""Page routes: each serves one static page of ``webui/``; the page's script signs in and
calls the API, so the pages themselves hold no data and need no server-side checks.

The API reference (``/docs``, ``/redoc``) is served the same way, from the Swagger UI and
ReDoc bundles vendored under ``webui/vendor/``, so it works without reaching a CDN.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

WEBUI_DIR = Path(__file__).resolve().parent.parent.parent / "webui"
router = APIRouter(tags=["pages"], include_in_schema=False)


def _page(name: str) -> FileResponse:
    return FileResponse(WEBUI_DIR / name, headers={"Cache-Control": "no-cache"})


@router.get("/tutor")
def tutor_home() -> FileResponse:
    """Join or leave the queue, the current robot, my episodes."""
    return _page("tutor.html")


@router.get("/teleop")
def teleop() -> FileResponse:
    """Drive the assigned robot: 3D view, keyboard, gamepad and gizmo input."""
    return _page("teleop.html")


@router.get("/supervise")
def supervise() -> FileResponse:
    """Deployed robots live, needs-help alerts, take over and hand back (supervisors)."""
    return _page("supervise.html")


@router.get("/admin")
def admin_dashboard() -> FileResponse:
    """The factory at a glance: fleet, throughput, queue, people, jobs, labeling (admins)."""
    return _page("admin.html")


@router.get("/users")
def users() -> FileResponse:
    """Users: create accounts, change roles, deactivate, list and revoke API tokens (admins)."""
    return _page("users.html")


@router.get("/robots")
def robots() -> FileResponse:
    """The fleet for supervisors, each robot with a link to its read-only view."""
    return _page("robots.html")


@router.get("/robots/{robot_id}")
def robot_view(robot_id: str) -> FileResponse:
    """A read-only 3D view of one robot (supervisors and admins)."""
    return _page("robot.html")


@router.get("/episodes")
def episodes() -> FileResponse:
    """Every episode for labelers, supervisors and admins; a tutor sees their own."""
    return _page("episodes.html")


@router.get("/episodes/{episode_id}/replay")
def episode_replay(episode_id: str) -> FileResponse:
    """One episode's replay: the robot and objects in 3D, the timeline, the camera."""
    return _page("replay.html")


@router.get("/label")
def label_home() -> FileResponse:
    """The labeler's home: the queue and my progress per task and kind, my recent labels."""
    return _page("label.html")


@router.get("/label/episode/{episode_id}")
def label_episode(episode_id: str) -> FileResponse:
    """Label one episode: its replay with the rubric, thumbs, quality and subtask markers."""
    return _page("label-episode.html")


@router.get("/label/compare")
def label_compare() -> FileResponse:
    """Compare two episodes of a task side by side, blind, and pick the better one."""
    return _page("label-compare.html")


@router.get("/labelers")
def labelers() -> FileResponse:
    """Quality control: each labeler's pace and agreement, Krippendorff's α per kind."""
    return _page("labelers.html")


@router.get("/leaderboards")
def leaderboards() -> FileResponse:
    """Tutors per task and labelers, with their drift; a tutor or labeler sees their own."""
    return _page("leaderboards.html")


@router.get("/rewards")
def rewards() -> FileResponse:
    """Rewards per task: R's distribution, the rating ladder, value curves, one track."""
    return _page("rewards.html")


@router.get("/policies")
def policies() -> FileResponse:
    """Trained policies: loss curves, evaluations, download; training for admins."""
    return _page("policies.html")


@router.get("/docs")
def swagger_ui() -> FileResponse:
    """The API reference in Swagger UI (try requests from the page)."""
    return _page("docs.html")


@router.get("/redoc")
def redoc() -> FileResponse:
    """The API reference in ReDoc (one long, searchable page)."""
    return _page("redoc.html")


@router.get("/favicon.ico")
def favicon() -> FileResponse:
    """The site icon, for clients that ask for it by the conventional name."""
    return FileResponse(
        WEBUI_DIR / "favicon.svg",
        media_type="image/svg+xml",
        headers={"Cache-Control": "public, max-age=86400"},
    )
