"""The fleet bus's typed contract: control requests, events and the state message.

Every producer builds one of these models and every consumer parses into one, instead of
reading dicts with ``.get()``. Parsing checks shapes and types (a field missing, of the
wrong type, or not part of the message); rules that need the robot or the world (a task's
name, a seed's range, who owns a robot) stay with the code that applies the message.

A stream entry is ``{"kind": <kind>, "body": <JSON object>}`` (`to_fields`); `parse_control`
and `parse_event` turn one back into its model, or raise `ContractError` naming the kind,
the field and what was expected. A consumer logs, counts and acknowledges such an entry and
goes on with the next: one bad message never stops a shard or the API's consumer.

The ``state`` message is published 5,000 times a second at full load, so it stays a plain
dict encoded by orjson; `StateMessage` types it for readers at no cost to the publisher.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Literal, TypedDict

import orjson
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

Outcome = Literal["success", "failure", "discard"]
OUTCOMES: tuple[str, ...] = ("success", "failure", "discard")
Mode = Literal["teleop", "policy"]
NonEmpty = Annotated[str, Field(min_length=1)]


class ContractError(ValueError):
    """A bus message that does not follow the contract; the message says what was expected."""


class _Message(BaseModel):
    # Strict: "5" is not a seed. Frozen: a parsed request is a fact, not a scratchpad.
    model_config = ConfigDict(strict=True, frozen=True, extra="forbid")


# ---------------------------------------------------------------------- control requests


class Assign(_Message):
    """Give the robot to a session and lay out ``task`` (None parks the objects)."""

    kind: Literal["assign"] = "assign"
    task: str | None
    seed: int | None = None
    session: str | None = None
    tutor_id: int | None = None
    mode: Mode = "teleop"


class Release(_Message):
    """Take the robot from its session (and from a deployed policy)."""

    kind: Literal["release"] = "release"
    session: str | None = None
    reason: str | None = None


class StartEpisode(_Message):
    kind: Literal["start_episode"] = "start_episode"
    session: str | None = None
    episode_id: str | None = None


class StopEpisode(_Message):
    kind: Literal["stop_episode"] = "stop_episode"
    outcome: Outcome = "success"
    reason: str | None = None


class MarkSubtask(_Message):
    kind: Literal["mark_subtask"] = "mark_subtask"
    name: str | None = None


class Camera(_Message):
    """Turn a robot's camera stream on (ranges are checked by `sim_fleet.cameras`) or off."""

    kind: Literal["camera"] = "camera"
    enabled: bool = True
    cameras: list[str] | None = None
    rate_hz: float = 10.0
    width: int = 128
    height: int = 128
    depth: bool = False


class Reset(_Message):
    """Home pose and a new layout; ``task`` left out keeps the robot's, None parks."""

    kind: Literal["reset"] = "reset"
    task: str | None = None
    seed: int | None = None
    reason: str | None = None

    @property
    def keeps_task(self) -> bool:
        return "task" not in self.model_fields_set


class LoadPolicy(_Message):
    kind: Literal["load_policy"] = "load_policy"
    session: NonEmpty
    policy_id: NonEmpty
    version: str | int | None = None
    task: str | None = None


class Hold(_Message):
    kind: Literal["hold"] = "hold"


class Takeover(_Message):
    kind: Literal["takeover"] = "takeover"
    session: NonEmpty
    supervisor_id: int | None = None
    reason: str | None = None
    alarm_id: int | None = None


class Handback(_Message):
    kind: Literal["handback"] = "handback"
    session: str | None
    action: Literal["resume", "end"]
    outcome: Outcome | None = "failure"

    @model_validator(mode="after")
    def _outcome_to_end_with(self) -> Handback:
        if self.action == "end" and self.outcome is None:
            raise ValueError(f"action 'end' needs an outcome, one of {OUTCOMES}")
        return self


ControlRequest = Annotated[
    Assign
    | Release
    | StartEpisode
    | StopEpisode
    | MarkSubtask
    | Camera
    | Reset
    | LoadPolicy
    | Hold
    | Takeover
    | Handback,
    Field(discriminator="kind"),
]
CONTROL_KINDS: tuple[str, ...] = (
    "assign",
    "release",
    "start_episode",
    "stop_episode",
    "mark_subtask",
    "camera",
    "reset",
    "load_policy",
    "hold",
    "takeover",
    "handback",
)

# ---------------------------------------------------------------------- events


class _Event(_Message):
    # Events are facts a shard (possibly of another version) has already acted on: fields
    # this side does not know are ignored rather than losing the event.
    model_config = ConfigDict(strict=True, frozen=True, extra="ignore")


class DetectedSubtask(_Event):
    name: str
    t_s: float


class TutorMarker(_Event):
    name: str | None
    t_s: float
    index: int
    source: Literal["tutor"] = "tutor"


class EpisodeStarted(_Event):
    kind: Literal["episode_started"] = "episode_started"
    episode_id: NonEmpty
    robot_id: NonEmpty
    task: NonEmpty
    seed: int
    started_at: float
    tutor_id: int | None = None
    session: str | None = None
    mode: Mode = "teleop"
    policy_id: str | None = None
    policy_version: str | None = None


class EpisodeFinished(_Event):
    """An episode ended; ``file_path`` is None for a discarded one (no file kept)."""

    kind: Literal["episode_finished"] = "episode_finished"
    episode_id: NonEmpty
    robot_id: NonEmpty
    task: str | None = None
    seed: int | None = None
    tutor_id: int | None = None
    session: str | None = None
    mode: Literal["teleop", "policy", "supervised"] = "teleop"
    policy_id: str | None = None
    policy_version: str | None = None
    outcome: Outcome | None = None
    reason: str | None = None
    success_detected: bool = False
    subtasks_detected: list[DetectedSubtask] = []
    subtask_markers: list[TutorMarker] = []
    ended_at: float | None = None
    file_path: str | None = None
    bytes: int | None = None
    sha256: str | None = None
    frame_count: int = 0
    duration_s: float | None = None
    # Motion statistics the shard computed from the frames it recorded.
    motion: dict[str, Any] | None = None


class EpisodeRecovered(_Event):
    """A partial file of an earlier run, closed on start-up; ``metadata`` is the file's."""

    kind: Literal["episode_recovered"] = "episode_recovered"
    episode_id: NonEmpty
    file_path: str
    bytes: int
    sha256: str
    frame_count: int
    duration_s: float
    outcome: Outcome | None = None
    metadata: dict[str, str] = {}


class Fault(_Event):
    """What went wrong on a robot; ``request`` names the control request that caused it."""

    kind: Literal["fault"] = "fault"
    robot_id: NonEmpty
    reason: str
    at: float | None = None  # Unix time [s]; the reader's clock when left out
    request: str | None = None
    state: str | None = None


class NeedsHelp(_Event):
    kind: Literal["needs_help"] = "needs_help"
    robot_id: NonEmpty
    episode_id: NonEmpty
    reason: str
    task: str | None = None
    detail: dict[str, Any] | str | None = None
    urgency: float = 0.0
    t_s: float = 0.0
    at: float | None = None


class Intervention(_Event):
    kind: Literal["intervention"] = "intervention"
    robot_id: NonEmpty
    episode_id: str | None
    phase: Literal["start", "end"]
    t_s: float
    session: str
    at: float | None = None
    supervisor_id: int | None = None
    reason: str | None = None
    alarm_id: int | None = None
    action: Literal["resume", "end"] | None = None
    outcome: Outcome | None = None


Event = Annotated[
    EpisodeStarted | EpisodeFinished | EpisodeRecovered | Fault | NeedsHelp | Intervention,
    Field(discriminator="kind"),
]
EVENT_KINDS: tuple[str, ...] = (
    "episode_started",
    "episode_finished",
    "episode_recovered",
    "fault",
    "needs_help",
    "intervention",
)

_CONTROL: TypeAdapter[ControlRequest] = TypeAdapter(ControlRequest)
_EVENT: TypeAdapter[Event] = TypeAdapter(Event)

# ---------------------------------------------------------------------- state


class StateMessage(TypedDict):
    """The ``state`` message of one robot (docs/protocol.md); arrays are float32 lists."""

    type: Literal["state"]
    robot_id: str
    state: str
    task: str | None
    episode_id: str | None
    t_s: float
    seq: int
    t_client: float
    t_server: float
    subtasks_done: list[bool]
    success: bool
    rejected: int
    error: str | None


# ---------------------------------------------------------------------- codecs


def _explain(kind: str, exc: ValidationError) -> ContractError:
    """One line per problem: the field's path, what was wrong, the value (shortened)."""
    problems = []
    for error in exc.errors(include_url=False):
        where = ".".join(str(part) for part in error["loc"][1:]) or "body"
        value = repr(error.get("input"))[:40]
        problems.append(f"{where}: {error['msg']} (got {value})")
    return ContractError(f"{kind}: " + "; ".join(problems))


def _kind_and_body(fields: Mapping[Any, Any], known: tuple[str, ...]) -> tuple[str, Any]:
    raw_kind, raw_body = fields.get(b"kind", fields.get("kind")), fields.get(b"body")
    if raw_body is None:
        raw_body = fields.get("body")
    kind = raw_kind.decode(errors="replace") if isinstance(raw_kind, bytes) else raw_kind
    if kind not in known:
        raise ContractError(f"unknown kind {kind!r:.40}; expected one of {known}")
    if raw_body is None:
        raise ContractError(f"{kind}: the entry has no body")
    try:
        body = orjson.loads(raw_body)
    except orjson.JSONDecodeError as exc:
        raise ContractError(f"{kind}: the body is not JSON ({exc})") from None
    if not isinstance(body, dict):
        raise ContractError(f"{kind}: the body is not a JSON object")
    return kind, body


def control_from_body(kind: str, body: Mapping[str, Any]) -> ControlRequest:
    """A control request from its kind and body fields.

    Raises:
        ContractError: unknown kind, or a field missing, unknown or of the wrong type.
    """
    if kind not in CONTROL_KINDS:
        raise ContractError(f"unknown control kind {kind!r:.40}; expected one of {CONTROL_KINDS}")
    try:
        return _CONTROL.validate_python({**body, "kind": kind})
    except ValidationError as exc:
        raise _explain(kind, exc) from None


def event_from_body(kind: str, body: Mapping[str, Any]) -> Event:
    """An event from its kind and body fields (unknown fields are ignored).

    Raises:
        ContractError: unknown kind, or a field missing or of the wrong type.
    """
    if kind not in EVENT_KINDS:
        raise ContractError(f"unknown event kind {kind!r:.40}; expected one of {EVENT_KINDS}")
    try:
        return _EVENT.validate_python({**body, "kind": kind})
    except ValidationError as exc:
        raise _explain(kind, exc) from None


def parse_control(fields: Mapping[Any, Any]) -> ControlRequest:
    """A ``robot:{id}:control`` stream entry (bytes keys as redis-py returns them).

    Raises:
        ContractError: naming the kind, the field and what was expected.
    """
    kind, body = _kind_and_body(fields, CONTROL_KINDS)
    return control_from_body(kind, body)


def parse_event(fields: Mapping[Any, Any]) -> Event:
    """A ``fleet:events`` stream entry (bytes keys as redis-py returns them).

    Raises:
        ContractError: naming the kind, the field and what was expected.
    """
    kind, body = _kind_and_body(fields, EVENT_KINDS)
    return event_from_body(kind, body)


def to_fields(message: ControlRequest | Event) -> dict[str, bytes]:
    """The stream entry of a control request or an event: its kind and its JSON body."""
    body = message.model_dump(mode="json", exclude={"kind"}, exclude_unset=False)
    if isinstance(message, Reset) and message.keeps_task:
        del body["task"]  # left out, not None: None would park the objects
    return {"kind": message.kind.encode(), "body": orjson.dumps(body)}


def body_of(message: ControlRequest | Event) -> dict[str, Any]:
    """A message's fields as a JSON-ready dict (what listeners and logs receive)."""
    return message.model_dump(mode="json", exclude={"kind"})
