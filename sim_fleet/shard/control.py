"""The control-request state machine: what each request on a robot's control stream does.

A request is parsed with `sim_fleet.contract` and applied to its robot; everything it
writes (events, registry, hints) goes through the pipeline the caller passes in, sent as one
round trip after the batch. A request is acknowledged after its effect is applied.

A refused request (not following the contract, an unknown task, a robot not in the state it
needs: checked before anything changes) leaves the robot as it was and becomes a ``fault``
event. A request that failed while it changed the robot leaves it in state ``fault``: it
takes no commands and no tutor until a ``reset`` (which the API sends when it reads the
event) or an ``assign``/``release``.

A supervisor takes a policy episode over with ``takeover`` (their teleop session): the arms
hold, the runner's session is refused and the supervisor's commands drive the robot (state
``teleop``), with no budget and no detectors, until ``handback``: ``resume`` holds the robot
for the runner again, ``end`` ends the episode with the supervisor's outcome. Both write a
``/task/intervention`` event and emit ``intervention``; the episode ends with mode
``supervised``.
"""

from __future__ import annotations

import logging
import os
import time
import uuid
from typing import Any

import redis

from sim_fleet import bus, contract
from sim_fleet.cameras import CameraRequestError, parse_request
from sim_fleet.shard.bus_io import ControlReader, StreamEntries
from sim_fleet.shard.episodes import Episodes
from sim_fleet.shard.host import ShardHost
from sim_fleet.shard.outbox import emit
from sim_fleet.shard.slot import RobotSlot
from sim_fleet.tasks.registry import UnknownTaskError, get_task

log = logging.getLogger("dfactory.fleet")


def checked_layout(task: str | None, seed: int) -> tuple[str | None, int]:
    """A reset's task name (None parks the objects) and layout seed, checked before use.

    Raises:
        UnknownTaskError: listing the valid task names.
        ValueError: a seed that is negative.
    """
    if task is not None:
        get_task(task)
    if seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r:.40}")
    return task, seed


class ControlPlane:
    """Applies control requests to the robots of one shard."""

    def __init__(self, shard: ShardHost, episodes: Episodes) -> None:
        self.shard = shard
        self.world = shard.world
        self.episodes = episodes
        # Requests refused since the start because they did not follow the contract.
        self.malformed = 0

    def apply_entries(self, replies: StreamEntries, writes: redis.Redis) -> None:
        """Apply each entry of an XREADGROUP reply, then acknowledge it through ``writes``."""
        for stream, entries in replies:
            rid = stream.split(":")[1]
            for entry_id, fields in entries:
                if fields:  # a pending entry trimmed from the stream has none
                    self.apply_safely(rid, fields, writes)
                ControlReader.ack(writes, stream, entry_id)

    def apply_safely(self, rid: str, fields: dict[bytes, bytes], writes: redis.Redis) -> None:
        """Apply one control request; a failure becomes a ``fault`` event, never an exception
        (see the module docstring)."""
        shard = self.shard
        kind: str | None = None
        slot = shard.by_id.get(rid)
        try:
            request = contract.parse_control(fields)
            kind = request.kind
            if slot is None:
                raise KeyError(f"no robot {rid!r} in shard {shard.shard}")
            self.apply(slot, request, writes)
            return
        except contract.ContractError as exc:
            self.malformed += 1
            raw_kind = fields.get(b"kind", b"")
            kind = raw_kind.decode(errors="replace")[:40] if isinstance(raw_kind, bytes) else None
            log.warning("malformed control request for %s refused: %s", rid, exc)
            reason = f"bad control request: {exc}"
        except (KeyError, ValueError, TypeError, UnknownTaskError, CameraRequestError) as exc:
            reason = f"bad control request: {exc}"
        except Exception as exc:  # one bad request must not stop the other robots
            log.exception("control request on %s failed", rid)
            reason = f"control request failed: {exc}"
            if slot is not None:
                slot.state = "fault"
        if slot is not None and slot.state == "resetting":
            slot.state = "fault"  # a reset that did not complete: the physics state is unknown
        if slot is not None:
            # Before the event: whoever reads the event finds the registry already saying so.
            writes.hset(bus.ROBOTS_KEY, slot.robot_id, shard.registry_entry(slot))
        shard.emit_fault(rid, reason, writes, request=kind, state=slot.state if slot else None)

    def apply(self, slot: RobotSlot, request: contract.ControlRequest, writes: redis.Redis) -> None:
        shard, episodes = self.shard, self.episodes
        match request:
            case contract.Assign():
                task, seed = checked_layout(request.task, _seed_or_new(request.seed))
                episodes.end_if_recording(slot, "failure", "reassigned", writes)
                slot.session, slot.tutor_id = request.session, request.tutor_id
                slot.mode = request.mode
                shard.reset(slot, task, seed)
            case contract.Release():
                episodes.end_if_recording(slot, "failure", request.reason or "released", writes)
                slot.session, slot.tutor_id, slot.policy_session = None, None, None
                if slot.mode == "policy":  # undeployed: back to the tutors
                    slot.mode, slot.policy_id, slot.policy_version = "teleop", None, None
                shard.reset(slot, slot.task, shard.new_seed())
            case contract.StartEpisode():
                if slot.session is None or request.session != slot.session:
                    raise ValueError("start_episode for a session that does not own the robot")
                if slot.state == "fault":
                    raise ValueError("start_episode on a robot in fault; reset it first")
                episodes.end_if_recording(slot, "failure", "restarted", writes)
                episodes.start(slot, request.episode_id or uuid.uuid4().hex, writes)
            case contract.StopEpisode():
                if slot.recorder is not None:
                    episodes.finish(slot, request.outcome, request.reason, writes)
                shard.reset(slot, slot.task, shard.new_seed())
            case contract.MarkSubtask():
                if slot.recorder is not None:
                    marker = {
                        "t_s": self.world.time_s(slot.index),
                        "source": "tutor",
                        "name": request.name,
                        "index": len([m for m in slot.markers if m["source"] == "tutor"]),
                    }
                    slot.markers.append(marker)
                    slot.recorder.write_event(marker["t_s"], "subtask", marker)
            case contract.Reset():
                task = slot.task if request.keeps_task else request.task
                task, seed = checked_layout(task, _seed_or_new(request.seed))
                episodes.end_if_recording(slot, "failure", request.reason or "reset", writes)
                shard.reset(slot, task, seed)
            case contract.Hold():
                if slot.state == "fault":
                    raise ValueError("hold on a robot in fault; reset it first")
                shard.hold_arms(slot)
                slot.state = "hold"
            case contract.Camera():
                if request.enabled:
                    body = request.model_dump(exclude={"kind", "enabled"}, exclude_none=True)
                    self.shard.cameras.enable(
                        slot.index, parse_request(body, self.world.camera_names)
                    )
                else:
                    self.shard.cameras.disable(slot.index)
            case contract.LoadPolicy():
                self._load_policy(slot, request, writes)
            case contract.Takeover():
                self._take_over(slot, request, writes)
            case contract.Handback():
                self._hand_back(slot, request, writes)
        # The registry shows the change now, not at the next heartbeat.
        writes.hset(bus.ROBOTS_KEY, slot.robot_id, shard.registry_entry(slot))
        if slot.state == "idle" and slot.session is None:
            writes.publish(bus.ROBOT_FREE_CHANNEL, slot.robot_id)

    def _load_policy(
        self, slot: RobotSlot, request: contract.LoadPolicy, writes: redis.Redis
    ) -> None:
        """Hand the robot to a deployed policy: its first policy episode starts now.

        Refused (ValueError) for a robot a tutor holds or in fault.
        """
        if slot.session is not None and slot.mode != "policy":
            raise ValueError("load_policy on a robot a tutor holds; release it first")
        if slot.state == "fault":
            raise ValueError("load_policy on a robot in fault; reset it first")
        task = slot.task if "task" not in request.model_fields_set else request.task
        task, seed = checked_layout(task, self.shard.new_seed())
        if task is None:
            raise ValueError("load_policy: expected a task")
        self.episodes.end_if_recording(slot, "failure", "policy loaded", writes)
        slot.session, slot.tutor_id, slot.mode = request.session, None, "policy"
        slot.policy_id, slot.policy_version = request.policy_id, str(request.version or "")
        self.shard.reset(slot, task, seed)
        self.episodes.start(slot, uuid.uuid4().hex, writes)

    def _intervention_event(
        self, slot: RobotSlot, phase: str, writes: redis.Redis, **body: Any
    ) -> None:
        """The ``/task/intervention`` event in the episode file and ``intervention`` on
        ``fleet:events`` (the registry's intervention row takes its episode time)."""
        t_s = self.world.time_s(slot.index)
        data = {"phase": phase, "t_s": t_s, "session": slot.session or "", **body}
        if slot.recorder is not None:
            slot.recorder.write_event(t_s, "intervention", data)
        event = contract.event_from_body(
            "intervention",
            {"robot_id": slot.robot_id, "episode_id": slot.episode_id, "at": time.time(), **data},
        )
        emit(writes, event)

    def _take_over(self, slot: RobotSlot, request: contract.Takeover, writes: redis.Redis) -> None:
        """A supervisor takes a policy episode over: the robot holds, the runner's commands
        are refused, the supervisor's session drives it; the episode goes on recording.

        Refused (ValueError) unless the robot runs a policy episode that no supervisor holds.
        """
        if slot.mode != "policy" or slot.recorder is None:
            raise ValueError("takeover: the robot runs no policy episode")
        if slot.policy_session is not None:
            raise ValueError("takeover: a supervisor has taken the robot over already")
        self.shard.hold_arms(slot)
        slot.policy_session, slot.session = slot.session, request.session
        slot.state, slot.supervised = "teleop", True
        # The supervisor's commands start their own sequence and clutch mapping.
        slot.hand, slot.last_seq = [None, None], -1
        self._intervention_event(
            slot,
            "start",
            writes,
            supervisor_id=request.supervisor_id,
            reason=request.reason,
            alarm_id=request.alarm_id,
        )

    def _hand_back(self, slot: RobotSlot, request: contract.Handback, writes: redis.Redis) -> None:
        """The supervisor hands the robot back: ``action`` "resume" (the runner drives it on
        from where it is) or "end" (the episode ends with ``outcome``, the next one starts).

        Refused (ValueError) for a robot not taken over, or a session that does not hold it.
        """
        if slot.policy_session is None:
            raise ValueError("handback: no supervisor has taken the robot over")
        if request.session != slot.session:
            raise ValueError("handback for a session that does not hold the robot")
        action, outcome = request.action, request.outcome or "failure"
        self.shard.hold_arms(slot)
        self._intervention_event(
            slot, "end", writes, action=action, outcome=outcome if action == "end" else None
        )
        slot.session, slot.policy_session = slot.policy_session, None
        slot.hand, slot.last_seq = [None, None], -1
        if action == "resume" and slot.recorder is not None:
            # Held until the runner's first command, as at an episode's start.
            slot.state, slot.last_command_tick = "hold", self.shard.tick
            return
        if slot.recorder is not None:
            self.episodes.finish(slot, outcome, "ended by supervisor", writes)
        # The policy episode loop starts the next episode on the idle robot.
        self.shard.reset(slot, slot.task, self.shard.new_seed())


def new_seed() -> int:
    """A fresh 4-byte layout seed (the training range of `sim_fleet.seeds`)."""
    return int.from_bytes(os.urandom(4), "little")


def _seed_or_new(seed: int | None) -> int:
    return new_seed() if seed is None else seed
