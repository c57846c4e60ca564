"""The shard's events on ``fleet:events``, and the pending-event files that make
``episode_finished`` survive a Redis or shard outage."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import orjson
import redis

from sim_fleet import bus, contract
from sim_fleet.recording.storage import fsync_directory

log = logging.getLogger("dfactory.fleet")

# Next to an episode file whose ``episode_finished`` Redis does not have yet.
PENDING_EVENT_SUFFIX = ".event.json"
# A pending event that does not follow the contract is kept under this suffix for a look.
REJECTED_EVENT_SUFFIX = ".event.rejected.json"


def emit(writes: redis.Redis, event: contract.Event) -> None:
    """Append ``event`` to ``fleet:events`` through ``writes`` (a client, or the pipeline
    of the phase that batches its writes)."""
    writes.xadd(
        bus.EVENTS_STREAM,
        contract.to_fields(event),  # type: ignore[arg-type]
        maxlen=bus.EVENTS_MAXLEN,
        approximate=True,
    )


def write_pending_event(path: Path, event: contract.EpisodeFinished) -> Path:
    """Write ``event`` next to the episode file at ``path`` as ``<file>.event.json``, durably.

    The file is fsynced before it is renamed into place and the folder after, so after a
    crash or power loss the pending event is either whole or absent, never empty or torn
    (a rename can reach the disk before the data it names).

    Returns:
        The pending event's path.
    """
    pending = path.with_name(path.name + PENDING_EVENT_SUFFIX)
    tmp = pending.with_name(pending.name + ".tmp")
    with tmp.open("wb") as file:
        file.write(orjson.dumps(contract.body_of(event)))
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, pending)
    fsync_directory(pending.parent)
    return pending


def pending_events(episodes_dir: Path) -> list[tuple[Path, contract.EpisodeFinished]]:
    """The pending events an earlier run left, oldest path first. One that does not parse
    is logged and renamed to ``<file>.event.rejected.json``, never emitted."""
    found = []
    for pending in sorted(episodes_dir.rglob(f"*{PENDING_EVENT_SUFFIX}")):
        try:
            body = orjson.loads(pending.read_bytes())
            if not isinstance(body, dict):
                raise contract.ContractError("episode_finished: not a JSON object")
            event = contract.event_from_body("episode_finished", body)
        except (contract.ContractError, orjson.JSONDecodeError) as exc:
            log.error("pending event %s rejected: %s", pending, exc)
            stem = pending.name[: -len(PENDING_EVENT_SUFFIX)]
            pending.rename(pending.with_name(stem + REJECTED_EVENT_SUFFIX))
            continue
        assert isinstance(event, contract.EpisodeFinished)
        found.append((pending, event))
    return found
