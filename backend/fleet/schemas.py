"""Robot and task bodies."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from backend.kit.schemas import ReadSchema, WriteSchema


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


class RobotsPublic(ReadSchema):
    items: list[RobotPublic]
    total: int
    online: int


class RobotUpdate(WriteSchema):
    maintenance: bool | None = None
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
