"""The fleet bus: Redis key names and message codecs shared by shards, API and workers.

| key                   | kind                 | semantics                                   |
| --------------------- | -------------------- | ------------------------------------------- |
| ``fleet:robots``      | hash id → JSON       | registry; heartbeat older than 3 s = offline |
| ``fleet:shards``      | hash shard → JSON    | shard registry (pid, robots, heartbeat)      |
| ``robot:{id}:cmd``    | pub/sub, msgpack     | teleop/policy commands, latest wins          |
| ``robot:{id}:state``  | pub/sub, JSON        | robot state, latest wins, carries last seq   |
| ``robot:{id}:control``| stream               | reliable control-plane requests              |
| ``robot:{id}:ctl``    | pub/sub, empty       | "a control request is waiting" (a hint)      |
| ``fleet:events``      | stream, group ``api``| episode_started/finished, fault, needs_help  |
| ``fleet:robot-free``  | pub/sub, robot id    | a robot became idle with no session (a hint) |

Latest-wins traffic is pub/sub (a late message is worthless); anything whose loss would
lose data goes through a stream and is acknowledged after its effect is committed.

A shard reads a robot's control stream in the tick after its ``ctl`` hint, and every stream
every few ticks in case a hint was lost, rather than all of them on every tick.

A state is already the ``state`` message tutors receive (docs/protocol.md), JSON with its
arrays as float32, so the API forwards its bytes to browsers without decoding them.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import orjson

from sim_fleet import contract

ROBOTS_KEY = "fleet:robots"
# Wakes the queue's matcher; it also runs periodically, so a lost hint only delays a match.
ROBOT_FREE_CHANNEL = "fleet:robot-free"
SHARDS_KEY = "fleet:shards"
EVENTS_STREAM = "fleet:events"
EVENTS_GROUP = "api"
# Bounded so a long-running fleet cannot fill Redis; far above any consumer's lag.
EVENTS_MAXLEN = 100_000
CONTROL_MAXLEN = 1_000
HEARTBEAT_TIMEOUT_S = 3.0

ROBOT_STATES = ("idle", "resetting", "teleop", "policy", "hold", "fault")
# The kinds of events and control requests; their fields are `sim_fleet.contract`'s.
EVENT_KINDS = contract.EVENT_KINDS
CONTROL_KINDS = contract.CONTROL_KINDS


def robot_id(shard: int, index: int) -> str:
    """Fleet-unique robot id: shard number and index within the shard, e.g. ``s00-r007``."""
    return f"s{shard:02d}-r{index:03d}"


def cmd_channel(rid: str) -> str:
    return f"robot:{rid}:cmd"


def state_channel(rid: str) -> str:
    return f"robot:{rid}:state"


def control_stream(rid: str) -> str:
    return f"robot:{rid}:control"


def control_hint_channel(rid: str) -> str:
    return f"robot:{rid}:ctl"


def send_control(client: Any, rid: str, kind: str, **body: Any) -> None:
    """Append a control request to the robot's stream, then hint its shard to read it.

    Args:
        client: a synchronous redis-py client.

    Raises:
        ContractError: the request does not follow `sim_fleet.contract` (nothing is sent).
    """
    fields = encode_control(kind, **body)
    pipe = client.pipeline(transaction=False)
    pipe.xadd(control_stream(rid), fields, maxlen=CONTROL_MAXLEN, approximate=True)  # type: ignore[arg-type]
    pipe.publish(control_hint_channel(rid), b"")
    pipe.execute()


def pack(message: dict[str, Any]) -> bytes:
    return msgpack.packb(message, use_bin_type=True)  # type: ignore[no-any-return]


def encode_state(message: dict[str, Any]) -> bytes:
    """A ``state`` message as JSON; numpy arrays are written as lists."""
    return orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)


def decode_state(payload: bytes) -> dict[str, Any]:
    value = orjson.loads(payload)
    if not isinstance(value, dict):
        raise ValueError("state message is not an object")
    return value


def unpack(payload: bytes) -> dict[str, Any]:
    value = msgpack.unpackb(payload, raw=False)
    if not isinstance(value, dict):
        raise ValueError("bus message is not a map")
    return value


@dataclass(frozen=True)
class RegistryEntry:
    """One robot as the registry shows it."""

    robot_id: str
    shard: int
    state: str
    task: str | None
    heartbeat_at: float
    extra: dict[str, Any]

    def online(self, now_s: float | None = None, timeout_s: float = HEARTBEAT_TIMEOUT_S) -> bool:
        return (now_s if now_s is not None else time.time()) - self.heartbeat_at <= timeout_s


def encode_registry_entry(shard: int, state: str, task: str | None, **extra: Any) -> bytes:
    return orjson.dumps(
        {"shard": shard, "state": state, "task": task, "heartbeat_at": time.time(), **extra}
    )


def decode_registry(raw: Mapping[Any, Any]) -> list[RegistryEntry]:
    """Parse ``HGETALL fleet:robots`` (bytes keys and values, as redis-py returns them)."""
    entries = []
    for key, value in raw.items():
        data = orjson.loads(value)
        entries.append(
            RegistryEntry(
                robot_id=key.decode() if isinstance(key, bytes) else str(key),
                shard=int(data.pop("shard", 0)),
                state=str(data.pop("state", "fault")),
                task=data.pop("task", None),
                heartbeat_at=float(data.pop("heartbeat_at", 0.0)),
                extra=data,
            )
        )
    return sorted(entries, key=lambda e: e.robot_id)


def encode_event(kind: str, **fields: Any) -> dict[str, bytes]:
    """A ``fleet:events`` entry: the kind plus a JSON body (streams hold flat string maps).

    The fields are checked against the event's model and written as given.

    Raises:
        ContractError: an unknown kind, or a field missing or of the wrong type.
    """
    contract.event_from_body(kind, fields)
    return {"kind": kind.encode(), "body": orjson.dumps(fields)}


def decode_event(fields: Mapping[Any, Any]) -> tuple[str, dict[str, Any]]:
    """An entry's kind and raw body, unchecked (for tools and tests; the API's consumer
    parses entries with `contract.parse_event`)."""
    return fields[b"kind"].decode(), orjson.loads(fields[b"body"])


def encode_control(kind: str, **fields: Any) -> dict[str, bytes]:
    """A ``robot:{id}:control`` entry, checked against the request's model.

    Raises:
        ContractError: an unknown kind, or a field missing, unknown or of the wrong type.
    """
    return contract.to_fields(contract.control_from_body(kind, fields))


decode_control = decode_event
