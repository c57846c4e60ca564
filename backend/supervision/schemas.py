"""Supervision requests and views: alerts, takeover, hand-back, interventions."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import Field

from kit.schemas import DbId, ReadSchema, WriteSchema


class AlertPublic(ReadSchema):
    id: int
    robot_id: str
    episode_id: str
    reason: str
    detail: dict[str, Any]
    urgency: float = Field(description="0 to 1, higher is more urgent")
    t_s: float = Field(description="episode time of the alarm in [s]")
    raised_at: dt.datetime
    resolved_at: dt.datetime | None
    resolved_by: int | None
    resolution: str | None


class AlertsPublic(ReadSchema):
    items: list[AlertPublic]
    total: int


class TakeoverRequest(WriteSchema):
    alarm_id: DbId | None = Field(
        default=None, description="the alert being answered; resolved by the takeover"
    )
    reason: str | None = Field(
        default=None, max_length=200, description="why, when no alert names it"
    )


class TakeoverResult(ReadSchema):
    robot_id: str
    episode_id: str
    task: str
    session_id: str = Field(description="the teleop session the supervisor drives it with")
    intervention_id: int


class HandbackRequest(WriteSchema):
    action: Literal["resume", "end"] = Field(
        description="resume: the policy drives on from here; end: the episode ends"
    )
    outcome: Literal["success", "failure", "discard"] = Field(
        default="failure", description="the ended episode's outcome (action end only)"
    )


class InterventionPublic(ReadSchema):
    id: int
    episode_id: str
    robot_id: str
    supervisor_id: int | None
    session_id: str
    alarm_id: int | None
    reason: str
    started_at: dt.datetime
    ended_at: dt.datetime | None
    start_t_s: float | None
    end_t_s: float | None
    action: str | None


class InterventionsPublic(ReadSchema):
    items: list[InterventionPublic]
    total: int


class SupervisedRobot(ReadSchema):
    robot_id: str
    online: bool
    state: str = Field(description="the robot's state: policy, hold, teleop (taken over), ...")
    task: str
    policy_id: str
    version: str
    episode_id: str | None
    episode_t_s: float | None = Field(description="time into the episode in [s]")
    subtasks_done: int | None
    subtasks_total: int | None
    runner: str | None = Field(description="the policy runner driving it, None when none")
    taken_over_by: int | None = Field(description="the supervisor driving it (user id)")
    alert: AlertPublic | None = Field(description="its most urgent open alert")


class SupervisedRobotsPublic(ReadSchema):
    items: list[SupervisedRobot]
    total: int
