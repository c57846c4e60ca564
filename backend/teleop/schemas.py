"""Messages of the tutor WebSocket (docs/protocol.md), validated by these models."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

Vec3x2 = Annotated[
    list[Annotated[list[float], Field(min_length=3, max_length=3)]],
    Field(min_length=2, max_length=2),
]
Vec4x2 = Annotated[
    list[Annotated[list[float], Field(min_length=4, max_length=4)]],
    Field(min_length=2, max_length=2),
]
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
BoolPair = Annotated[list[bool], Field(min_length=2, max_length=2)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class JoinMessage(_Message):
    type: Literal["join"]
    tasks: list[str] = Field(default_factory=list)


class LeaveMessage(_Message):
    type: Literal["leave"]


class StartMessage(_Message):
    type: Literal["start"]


class ReleaseMessage(_Message):
    type: Literal["release"]


class DiscardMessage(_Message):
    type: Literal["discard"]


class SubtaskMessage(_Message):
    type: Literal["subtask"]
    name: str | None = Field(default=None, max_length=64)


class FinishMessage(_Message):
    type: Literal["finish"]
    outcome: Literal["success", "failure"]


class PingMessage(_Message):
    type: Literal["ping"]
    t_client: float = 0.0


class CommandMessage(_Message):
    """One arm command; see docs/protocol.md for the kinds."""

    type: Literal["command"]
    seq: int = Field(ge=0)
    t_client: float = Field(description="client clock in [ms]")
    kind: Literal["target", "delta", "hand"]
    pos: Vec3x2 | None = None
    quat: Vec4x2 | None = None
    gripper: Pair | None = None
    active: BoolPair | None = None
    dpos: Vec3x2 | None = None
    hand_pos: Vec3x2 | None = None
    hand_quat: Vec4x2 | None = None
    clutch: BoolPair | None = None


ClientMessage = Annotated[
    JoinMessage
    | LeaveMessage
    | StartMessage
    | ReleaseMessage
    | DiscardMessage
    | SubtaskMessage
    | FinishMessage
    | PingMessage
    | CommandMessage,
    Field(discriminator="type"),
]
client_message = TypeAdapter(ClientMessage)
