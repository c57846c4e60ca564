"""Leaderboard endpoints: tutors per task, and labelers, with the drift of their numbers.

Supervisors and admins see every row; a tutor sees their own tutor rows and a labeler their
own labeler row, with the medians of everyone's rows to compare against (no names).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query

from backend.auth.dependencies import Principal, RoleGuard
from backend.auth.models import Role
from backend.db import utcnow
from backend.dependencies import SessionDep
from backend.labeling.service import task_named
from backend.leaderboards import schemas as s
from backend.leaderboards import service
from backend.leaderboards.dependencies import MomentStoreDep

router = APIRouter(prefix="/api/leaderboards", tags=["leaderboards"])
TutorBoardReader = Annotated[Principal, Depends(RoleGuard(Role.tutor, Role.supervisor))]
LabelerBoardReader = Annotated[Principal, Depends(RoleGuard(Role.labeler, Role.supervisor))]
SEES_ALL = frozenset({Role.supervisor.value, Role.admin.value})
NO_TASK: dict[int | str, dict[str, Any]] = {404: {"description": "no task of that name"}}
TaskQuery = Annotated[
    str | None, Query(max_length=64, description="a task name, e.g. pick_place; none: every task")
]
WindowQuery = Annotated[
    int, Query(ge=1, le=365, description="the recent window [days] drift compares with before")
]


def _only(principal: Principal) -> int | None:
    return None if SEES_ALL.intersection(principal.user.roles) else principal.user.id


@router.get("/tutors", response_model=s.TutorLeaderboardPublic, responses=NO_TASK)
def tutors(
    principal: TutorBoardReader,
    db: SessionDep,
    moments: MomentStoreDep,
    task: TaskQuery = None,
    window_days: WindowQuery = 7,
) -> s.TutorLeaderboardPublic:
    """Per tutor and task: episodes, mean R, success rate, median time of a successful
    episode, episodes per hour at a robot, fumbles and thumbs-downs, and the drift of R and
    success over the last ``window_days`` against before. A tutor gets their own rows."""
    row = task_named(db, task) if task else None
    return service.tutor_leaderboard(
        db, moments, row, window_days, only=_only(principal), now=utcnow()
    )


@router.get("/labelers", response_model=s.LabelerLeaderboardPublic, responses=NO_TASK)
def labelers(
    principal: LabelerBoardReader,
    db: SessionDep,
    task: TaskQuery = None,
    window_days: WindowQuery = 7,
) -> s.LabelerLeaderboardPublic:
    """Per labeler: labels, pace, agreement with gold and with the other labelers (all
    kinds together), and their drift over the last ``window_days`` against before. A
    labeler gets their own row."""
    row = task_named(db, task) if task else None
    return service.labeler_leaderboard(db, row, window_days, only=_only(principal), now=utcnow())
