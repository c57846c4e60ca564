"""Messages of the tutor WebSocket (docs/protocol.md), validated by these models.

A message is checked in full before anything acts on it: a refused command reaches neither
Redis nor the shard, so it changes no state (the shard checks again on its side).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, TypeAdapter, model_validator

# Sequence numbers stay below 2^53: they come back to the page in every ``state`` as JSON,
# and a JavaScript number holds integers exactly only up to there.
MAX_SEQ = 2**53 - 1
# Shorter quaternions are refused: their direction is noise, not an orientation.
MIN_QUATERNION_NORM = 1e-6


def unit_quaternions(value: list[list[float]]) -> list[list[float]]:
    """Each (w, x, y, z) scaled to unit length; a zero one is refused."""
    unit = []
    for arm, quat in enumerate(value):
        norm = math.hypot(*quat)  # no overflow for large components, unlike a sum of squares
        if not norm >= MIN_QUATERNION_NORM:
            raise ValueError(
                f"quaternion {arm} has zero length; expected a unit quaternion (w, x, y, z)"
            )
        unit.append([c / norm for c in quat])
    return unit


Vec3x2 = Annotated[
    list[Annotated[list[float], Field(min_length=3, max_length=3)]],
    Field(min_length=2, max_length=2),
]
Quat2 = Annotated[
    list[Annotated[list[float], Field(min_length=4, max_length=4)]],
    Field(min_length=2, max_length=2),
    AfterValidator(unit_quaternions),
]
GripperPair = Annotated[
    list[Annotated[float, Field(ge=0.0, le=1.0)]],
    Field(min_length=2, max_length=2, description="0 closed … 1 open"),
]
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


COMMAND_PARTS = ("pos", "quat", "gripper", "active", "dpos", "hand_pos", "hand_quat", "clutch")
# Per command kind: the fields it needs (any one of them for ``target``) and may carry.
KIND_FIELDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "target": (("pos", "quat", "gripper"), ("pos", "quat", "gripper", "active")),
    "delta": (("dpos",), ("dpos", "gripper", "active")),
    "hand": (("hand_pos", "hand_quat"), ("hand_pos", "hand_quat", "clutch", "gripper")),
}


class CommandMessage(_Message):
    """One arm command; see docs/protocol.md for the kinds. Quaternions come out normalized."""

    type: Literal["command"]
    seq: int = Field(ge=0, le=MAX_SEQ, description="increasing; 0 to 2^53-1")
    t_client: float = Field(description="client clock in [ms]")
    kind: Literal["target", "delta", "hand"]
    pos: Vec3x2 | None = None
    quat: Quat2 | None = None
    gripper: GripperPair | None = None
    active: BoolPair | None = None
    dpos: Vec3x2 | None = None
    hand_pos: Vec3x2 | None = None
    hand_quat: Quat2 | None = None
    clutch: BoolPair | None = None

    @model_validator(mode="after")
    def _fields_of_kind(self) -> CommandMessage:
        needed, allowed = KIND_FIELDS[self.kind]
        given = {name for name in COMMAND_PARTS if getattr(self, name) is not None}
        if stray := sorted(given - set(allowed)):
            raise ValueError(
                f"{stray} do not belong to a {self.kind!r} command; it takes {list(allowed)}"
            )
        if self.kind == "target":
            if not given & set(needed):
                raise ValueError(f"a 'target' command needs at least one of {list(needed)}")
        elif missing := [name for name in needed if name not in given]:
            raise ValueError(f"a {self.kind!r} command needs {missing}")
        return self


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
