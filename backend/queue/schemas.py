"""Queue bodies."""

from __future__ import annotations

from pydantic import Field

from kit.schemas import ReadSchema, WriteSchema


class QueueJoin(WriteSchema):
    tasks: list[str] = Field(default_factory=list, description="acceptable tasks; [] = any")


class SessionInfo(ReadSchema):
    id: str
    robot_id: str
    task: str


class QueueStatusPublic(ReadSchema):
    status: str = Field(description="waiting, assigned, left, expired or none")
    position: int | None = None
    estimated_wait_s: float | None = None
    tasks: list[str] = Field(default_factory=list)
    session: SessionInfo | None = None


class QueueEntryPublic(ReadSchema):
    id: int
    user_id: int
    tasks: list[str]
    status: str
    position: int | None


class QueueOverview(ReadSchema):
    waiting: list[QueueEntryPublic]
    sessions: list[SessionInfo]
