"""Robot and task bodies."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field, StrictBool

from kit.schemas import ReadSchema, WriteSchema


class RobotFault(ReadSchema):
    """The last ``fault`` the robot's shard reported."""

    at: dt.datetime
    reason: str


class RobotPublic(ReadSchema):
    id: str
    shard: int
    online: bool
    state: str = Field(description="idle, resetting, teleop, policy, hold, fault or offline")
    task: str | None
    maintenance: bool
    allowed_tasks: list[str]
    heartbeat_age_s: float | None
    detail: dict[str, Any] = Field(default_factory=dict)
    last_fault: RobotFault | None = Field(
        default=None, description="the shard's last fault report for this robot, if any"
    )


class RobotsPublic(ReadSchema):
    items: list[RobotPublic]
    total: int
    online: int


class ShardPublic(ReadSchema):
    """A fleet shard as it last reported itself (``fleet:shards``, once a second)."""

    shard: int
    online: bool
    pid: int | None = Field(description="the shard's process id; null except for admins")
    robots: int
    driven: int = Field(description="robots in teleop, policy or hold")
    heartbeat_age_s: float
    ticks: int
    real_time_factor: float | None = Field(
        default=None,
        description="sim seconds run per wall second over the last second (1.0: real time; "
        "less: the shard's ticks fall behind; null before its first full second)",
    )
    timing_ms: dict[str, float] = Field(
        default_factory=dict,
        description="tick_p50/p99 (duration), late_p50/p99 (start against schedule), "
        "publish_after_p50/p99 (how far into a tick states go out), command_age_p50/p99 "
        "(API publish to the tick that applied it), phase_<name> (mean per tick), in ms, "
        "over the last second",
    )


class RobotUpdate(WriteSchema):
    maintenance: StrictBool | None = None
    allowed_tasks: list[str] | None = Field(
        default=None, description="task names this robot may run; [] means all"
    )


class TaskPublic(ReadSchema):
    id: int
    name: str
    title: str
    instructions: str
    subtasks: list[str]
    rubric: list[dict[str, Any]]
    nominal_duration_s: float
    arms: int
