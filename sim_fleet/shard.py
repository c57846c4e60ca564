"""A fleet shard: one process that owns K robots and steps them on a fixed clock.

Each tick (``1 / control_hz`` of sim time, 10 ms by default, paced to wall time divided by
``speed``):

1. drain the latest teleop/policy command per robot from pub/sub (latest wins) and apply it;
2. step the physics of every robot and publish states as it goes: the robots whose state is
   due this tick are stepped first, ``STATE_GROUP`` at a time, each group's states published
   as soon as it is stepped (`World.step_in_groups`). A driven robot's state is due on every
   tick that applied a new command, otherwise often enough for ``STATE_MIN_HZ``; an idle
   robot's at ``IDLE_STATE_HZ`` (an idle robot nobody holds rests, its physics not stepped
   but at ``REST_STEP_HZ``, once settled ``REST_SETTLE_S`` after its reset);
3. record the applied commands; on a frame tick (``RECORD_HZ``), detect subtasks and success
   (10 Hz, a fifth of the robots each frame tick);
4. read reliable control requests (assign, start/stop episode, …) from the streams of the
   robots hinted since the last tick, and of every robot at ``CONTROL_SWEEP_HZ``;
   acknowledge each after its effect is applied;
5. on a frame tick, record a frame for every robot in an episode; refresh the registry
   heartbeat once per second.

The control rate sets how long a new command waits for the tick that applies it (up to one
period) and how much of the physics runs before its state goes out; frames are recorded at
``RECORD_HZ`` whatever the control rate, so a faster control loop costs only its per-tick
work (IK, reading the robots back), not more recording.

Recording (frames, commands, events, images) is only handed to the shard's recorder process
(`sim_fleet.recording.process`), one message per tick with a frame tick's frames as one
batch; the files are encoded, compressed and written there, at a lower CPU priority. A tick's
own work is commands, physics, publishing and control.

State goes out before control requests, detection and recording: a tutor's command → state
latency is the wait for the next tick, the command phase and the physics of the robots
stepped before it. A state's ``subtasks_done`` and ``success`` are therefore those of the
last detection (≤ 0.1 s old).

Episode files are finished (fsync, rename) on a background thread so the disk never stalls
the clock; ``episode_finished`` is emitted once the file is durable.

A robot in ``policy`` mode (``load_policy``, sent by a deploy) runs its episodes by itself:
each starts in state ``hold`` until the policy runner's first command (then ``policy``),
ends on detected success or when its driven time passes the task's budget (a failure), and
the next one starts at once on a new layout. A policy robot whose runner has gone silent for
`PILOT_SILENCE_S` holds where it is; time held does not count against the budget.

A supervisor takes a policy episode over with ``takeover`` (their teleop session): the arms
hold, the runner's session is refused and the supervisor's commands drive the robot (state
``teleop``), with no budget and no detectors, until ``handback``: ``resume`` holds the robot
for the runner again, ``end`` ends the episode with the supervisor's outcome. Both write a
``/task/intervention`` event and emit ``intervention``; the episode ends with mode
``supervised``.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import logging
import math
import os
import signal
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import redis

from sim_fleet import bus
from sim_fleet.cameras import CameraRequestError, CameraRig, parse_request
from sim_fleet.collector import freeze_long_lived
from sim_fleet.frames import RobotFrame
from sim_fleet.recording import recover_partials
from sim_fleet.recording.process import RecorderDied, RecorderProcess, RemoteEpisode
from sim_fleet.recording.storage import fsync_directory
from sim_fleet.resp import Endpoint, PubSubSocket
from sim_fleet.resp import publish as resp_publish
from sim_fleet.robot import teleop_mapping
from sim_fleet.robot.commands import (
    InvalidCommandError,
    RobotCommand,
    checked_array,
    parse_command,
    unit_quaternions,
)
from sim_fleet.tasks.base import TaskProgress
from sim_fleet.tasks.needs_help import HelpConfig, HelpDetector
from sim_fleet.tasks.registry import UnknownTaskError, get_task
from sim_fleet.world import STATE_ARRAYS, World

log = logging.getLogger("dfactory.fleet")

MODEL_VERSION = "sonny-1"
# A 10 ms tick (one physics step): a command waits at most 10 ms for the tick that applies it.
DEFAULT_CONTROL_HZ = 100.0
# Rate of recorded frames, subtask detection and camera rendering [Hz], whatever the control rate.
RECORD_HZ = 50.0
# State rate of a robot nobody drives [Hz].
IDLE_STATE_HZ = 5.0
# Least state rate of a driven robot in [Hz]; ticks that apply a new command publish anyway.
STATE_MIN_HZ = 30.0
# Robots stepped between two publishes: smaller groups publish sooner, each costs one write.
STATE_GROUP = 20
# An idle robot nobody holds rests (its physics is not stepped, it holds exactly) once it has
# settled for REST_SETTLE_S of sim time after its reset, and then steps once every
# 1 / REST_STEP_HZ [s] so that what still moves settles further.
REST_SETTLE_S = 1.0
REST_STEP_HZ = 1.0
# Subtask detection covers a robot every this many frame ticks (10 Hz at RECORD_HZ).
PROGRESS_EVERY = 5
# Every stream is read at this rate [Hz], for hints lost (a Redis reconnect) or never sent.
CONTROL_SWEEP_HZ = 5.0
HEARTBEAT_PERIOD_S = 1.0
# Next to an episode file whose ``episode_finished`` Redis does not have yet.
PENDING_EVENT_SUFFIX = ".event.json"
# Command sequence numbers the shard takes (the API bounds them lower, to 2^53).
MAX_SEQ = 2**63
OUTCOMES = ("success", "failure", "discard")
# A policy robot whose runner sent nothing for this long holds where it is [s].
PILOT_SILENCE_S = 0.5


@dataclass
class RobotSlot:
    """Control-plane state of one robot, next to its physics in the World."""

    index: int
    robot_id: str
    state: str = "idle"
    task: str | None = None
    seed: int = 0
    session: str | None = None
    tutor_id: int | None = None
    mode: str = "teleop"
    # The deployed policy (mode "policy"): its id and version, recorded with each episode.
    policy_id: str | None = None
    policy_version: str | None = None
    # Sim time the policy drove the current episode in [s] (held time excluded).
    driven_s: float = 0.0
    last_command_tick: int = -1
    episode_id: str | None = None
    recorder: RemoteEpisode | None = None
    progress: TaskProgress | None = None
    last_seq: int = -1
    last_client_t: float = 0.0
    rejected: int = 0
    last_error: str | None = None
    hand: list[teleop_mapping.TeleopState | None] = field(default_factory=lambda: [None, None])
    markers: list[dict[str, Any]] = field(default_factory=list)
    # The tick whose control phase started the episode: that tick's frame predates the reset.
    episode_started_tick: int = -1
    # A command applied since the last published state, which must carry its seq.
    fresh_command: bool = False
    # Publishes owed towards STATE_MIN_HZ; one is due when it reaches 1.
    state_credit: float = 0.0
    # Needs-help detection of a policy episode: (episode id, its detector).
    help: tuple[str, HelpDetector] | None = None
    # The uncertainty the policy runner sent with its latest command (None: not sent).
    policy_uncertainty: float | None = None
    # While a supervisor has taken over (``takeover``): the deployment's session, given
    # back at the hand-back; the slot's ``session`` is then the supervisor's.
    policy_session: str | None = None
    # The current episode had an intervention: it is recorded with mode "supervised".
    supervised: bool = False
    # While idle and nobody's, the robot's physics rests from this tick on (see REST_SETTLE_S).
    rests_from_tick: int = 0

    @functools.cached_property
    def channel(self) -> bytes:
        return bus.state_channel(self.robot_id).encode()

    def driven(self) -> bool:
        return self.state in ("teleop", "policy", "hold")


def tick_phase(shard: int) -> float:
    """Where in the tick period shard number ``shard`` ticks, as a fraction in [0, 1).

    The van der Corput sequence in base 2 (0, 1/2, 1/4, 3/4, 1/8, ...): however many shards
    share a host, their ticks are spread over the period as evenly as their count allows.
    """
    phase, weight, n = 0.0, 0.5, shard
    while n:
        phase += weight * (n & 1)
        n >>= 1
        weight /= 2
    return phase


def _pose(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    return teleop_mapping.pose_matrix(np.asarray(pos, float), np.asarray(quat, float))


class Shard:
    """K robots, their bus traffic and their recordings.

    Args:
        client: Redis client (bytes responses).
        shard: shard number, unique across the fleet.
        n_robots: robots K.
        episodes_dir: where episode files are written.
        control_hz: control rate in [Hz]; its period must be a whole number of physics steps.
        speed: sim seconds per wall second (> 1 runs faster than real time).
        render_budget_ms: wall time per frame tick for camera rendering in [ms].
    """

    def __init__(
        self,
        client: redis.Redis,
        *,
        shard: int,
        n_robots: int,
        episodes_dir: Path,
        control_hz: float = DEFAULT_CONTROL_HZ,
        speed: float = 1.0,
        render_budget_ms: float = 4.0,
    ) -> None:
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.client = client
        self.shard = shard
        self.speed = speed
        self.episodes_dir = Path(episodes_dir)
        self.world = World(max(n_robots, 1), control_hz=control_hz)
        self.slots = [RobotSlot(i, bus.robot_id(shard, i)) for i in range(n_robots)]
        self.cameras = CameraRig(self.world.model, render_budget_ms)
        self.by_id = {slot.robot_id: slot for slot in self.slots}
        self.period_s = 1.0 / control_hz
        self.tick = 0
        self.tick_ms: list[float] = []
        # Wall seconds spent in each phase of the tick, summed (what dominates the tick).
        self.phase_s = dict.fromkeys(
            ("commands", "control", "physics", "recording", "publish"), 0.0
        )
        self._recorder = RecorderProcess(
            self.episodes_dir, self.world.joint_names, self.world.object_names
        )
        self._finisher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="finish")
        self._commands = PubSubSocket(
            Endpoint.from_client(client),
            [f"robot:s{shard:02d}-r*:cmd", f"robot:s{shard:02d}-r*:ctl"],
        )
        self._control_hinted: set[str] = set()
        # The control phase's pending writes (see `_read_control`); None outside it.
        self._writes: Any = None
        self._tick_thread = threading.get_ident()
        self._commands_to_record: list[
            tuple[RemoteEpisode, float, int, str | None, float, dict[str, Any]]
        ] = []
        self._state_credit_per_tick = STATE_MIN_HZ / control_hz
        # Rates in ticks: a frame every `record_every` ticks, and so on.
        self.record_every = max(1, round(control_hz / RECORD_HZ))
        self.idle_state_every = max(1, round(control_hz / IDLE_STATE_HZ))
        self.rest_settle_ticks = round(control_hz * REST_SETTLE_S)
        self.rest_step_every = max(1, round(control_hz / REST_STEP_HZ))
        for slot in self.slots:
            slot.rests_from_tick = self.rest_settle_ticks
        self.control_sweep_every = max(1, round(control_hz / CONTROL_SWEEP_HZ))
        self._control_ids = {bus.control_stream(s.robot_id): ">" for s in self.slots}
        self._last_heartbeat = 0.0
        self._state_publisher: Any = _reply_off_connection(client)
        self._state_reconnect_at = 0.0
        self._control_conn = client.connection_pool.make_connection()
        self._control_command = self._control_conn.pack_command(
            "XREADGROUP",
            "GROUP",
            "shard",
            f"shard-{shard}",
            "COUNT",
            16,
            "STREAMS",
            *self._control_ids,
            *self._control_ids.values(),
        )
        self.stop_requested = False
        # How long a finished episode's event is retried before it waits for a restart [s].
        self.emit_retry_s = 60.0
        # Thresholds of the needs-help detectors run for policy robots.
        self.help_config = HelpConfig()
        self._redis_warned_at = -float("inf")
        # Since the last heartbeat: how late ticks started and how long into a tick the
        # states went out, in [ms] (the shard's share of a tutor's latency).
        self._late_ms: list[float] = []
        self._publish_after_ms: list[float] = []
        self._command_age_ms: list[float] = []  # API publish → applied in a tick
        self._ticks_at_heartbeat = 0
        self._phase_s_at_heartbeat: dict[str, float] = {}

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Recover orphaned episodes, create control groups, subscribe, register robots."""
        for pending in sorted(self.episodes_dir.rglob(f"*{PENDING_EVENT_SUFFIX}")):
            self._emit("episode_finished", **orjson.loads(pending.read_bytes()))
            pending.unlink()
        for episode in recover_partials(self.episodes_dir):
            self._emit(
                "episode_recovered",
                episode_id=episode.episode_id,
                file_path=f"episodes/{episode.relpath}",
                bytes=episode.bytes,
                sha256=episode.sha256,
                frame_count=episode.frame_count,
                duration_s=episode.duration_s,
                outcome=episode.outcome,
                metadata=episode.metadata,
            )
        # After recovery, which must see only the files of earlier runs.
        self._recorder.start()
        for stream in self._control_ids:
            try:
                self.client.xgroup_create(stream, "shard", id="0", mkstream=True)
            except redis.ResponseError as exc:
                if "BUSYGROUP" not in str(exc):
                    raise
        # Requests delivered before a crash but never acknowledged are applied first.
        self._read_control({stream: "0" for stream in self._control_ids})
        if self.slots:
            self._commands.connect()
        self._heartbeat(force=True)
        if self.slots:
            self.client.publish(bus.ROBOT_FREE_CHANNEL, self.slots[0].robot_id)

    def close(self) -> None:
        for slot in self.slots:
            if slot.recorder is not None:
                # A stopping shard keeps what was recorded: the episode ends as a failure.
                self._finish_episode(slot, "failure", reason="shard stopped")
        self._recorder.send_tick()
        self._finisher.shutdown(wait=True)  # every finish answered, or failed
        self._recorder.close()
        self.cameras.close()
        self._commands.close()
        if self._state_publisher is not None:
            self._state_publisher.disconnect()
        self._control_conn.disconnect()
        with contextlib.suppress(redis.RedisError):  # Redis may be the reason we stop
            if self.slots:
                self.client.hdel(bus.ROBOTS_KEY, *self.by_id)
            self.client.hdel(bus.SHARDS_KEY, str(self.shard))

    @property
    def recorder_pid(self) -> int | None:
        """Process id of the shard's recorder process, once started."""
        return self._recorder.pid

    def run(self, max_ticks: int | None = None) -> None:
        """Tick until stopped, paced to wall time. While Redis is unreachable the robots keep
        stepping and recording; what needed Redis in those ticks is retried or dropped."""
        next_t = self._first_tick_time()
        while not self.stop_requested and (max_ticks is None or self.tick < max_ticks):
            if (wait := next_t - time.perf_counter()) > 0:
                time.sleep(wait)
            started = time.perf_counter()
            self._late_ms.append((started - next_t) * 1000.0)
            try:
                self.step_once()
            except (redis.ConnectionError, redis.TimeoutError) as exc:
                self.tick += 1
                if started > self._redis_warned_at + 5.0:
                    self._redis_warned_at = started
                    log.warning("Redis unreachable (%s); the robots keep running", exc)
            self.tick_ms.append((time.perf_counter() - started) * 1000.0)
            if len(self.tick_ms) > 10_000:
                del self.tick_ms[:5_000]
            next_t += self.period_s / self.speed
            self._recorder.check()
            if next_t - time.perf_counter() < -1.0:
                next_t = self._first_tick_time()  # far behind: drop the backlog, don't spiral

    def _first_tick_time(self) -> float:
        """The next tick time (a ``perf_counter`` time) on this shard's grid.

        Shards tick on a grid of the system's monotonic clock, each at its own phase within
        the period (`tick_phase`), so the shards of one host take turns instead of stepping
        at the same instant and holding every core at once."""
        period = self.period_s / self.speed
        now_mono, now_perf = time.monotonic(), time.perf_counter()
        grid = (math.floor(now_mono / period) + 1 + tick_phase(self.shard)) * period
        return grid - now_mono + now_perf

    def step_once(self) -> None:
        clock = time.perf_counter
        t0 = clock()
        self._drain_commands()
        t1 = clock()
        publish_s = self._step_and_publish(t0)
        t3 = clock()
        t2 = t3 - publish_s
        frame_tick = self.tick % self.record_every == 0
        finite = np.ones(0, dtype=bool)
        self._record_commands()
        if frame_tick:
            finite = self.world.finite()
            self._update_progress(finite)
            self._run_policy_episodes()
        t3b = clock()
        if self.tick % self.control_sweep_every == 0:
            self._control_hinted.clear()
            self._read_control(self._control_ids)
        elif self._control_hinted:
            hinted = {bus.control_stream(rid): ">" for rid in self._control_hinted}
            self._control_hinted.clear()
            self._read_control(hinted)
        t4 = clock()
        if frame_tick:
            self._record(finite)
            if self.cameras.requests:
                recorders = {s.index: s.recorder for s in self.slots if s.recorder is not None}
                self.cameras.render_due(self.world.datas, recorders)
        self._recorder.send_tick()
        self._heartbeat()
        t5 = clock()
        phases = self.phase_s
        phases["commands"] += t1 - t0
        phases["physics"] += t2 - t1
        phases["publish"] += t3 - t2
        phases["control"] += t4 - t3b
        phases["recording"] += t5 - t4 + t3b - t3
        self.tick += 1

    # ------------------------------------------------------------------ inputs

    def _drain_commands(self) -> None:
        latest: dict[str, tuple[dict[str, Any], float]] = {}
        arrived_s = time.time()
        for channel, data in self._commands.drain():
            rid = channel.decode().split(":")[1]
            if channel.endswith(b":ctl"):
                if rid in self.by_id:
                    self._control_hinted.add(rid)
                continue
            try:
                latest[rid] = (bus.unpack(data), arrived_s)
            except ValueError:
                continue
        for rid, (payload, arrived_s) in latest.items():
            slot = self.by_id.get(rid)
            if slot is not None:
                self._apply_command(slot, payload, arrived_s)

    def _apply_command(self, slot: RobotSlot, payload: dict[str, Any], arrived_s: float) -> None:
        if not slot.driven() or payload.get("session") != slot.session:
            slot.rejected += 1
            slot.last_error = "command for a session that does not own this robot"
            return
        try:
            seq, t_client = _seq_and_client_time(payload)
            if seq <= slot.last_seq:
                return  # stale: latest wins
            command, hand = self._to_robot_command(slot, payload)
            self.world.apply_command(slot.index, command)
        except (InvalidCommandError, KeyError, TypeError, ValueError) as exc:
            slot.rejected += 1
            slot.last_error = str(exc)
            return
        # Only an applied command moves the clutch mapping on: a refused one leaves no trace.
        if hand is not None:
            slot.hand = hand
        if slot.state == "hold":
            slot.state = slot.mode if slot.mode == "policy" else "teleop"
        slot.last_seq = seq
        slot.last_client_t = t_client
        slot.fresh_command = True
        slot.last_command_tick = self.tick
        slot.policy_uncertainty = _uncertainty(payload)
        t_api = payload.get("t_api")
        if isinstance(t_api, float):
            self._command_age_ms.append((arrived_s - t_api) * 1000.0)
        if slot.recorder is not None:
            # Written after this tick's states are out: recording is off the latency path.
            self._commands_to_record.append(
                (
                    slot.recorder,
                    self.world.time_s(slot.index),
                    seq,
                    slot.session,
                    arrived_s,
                    payload,
                )
            )

    def _record_commands(self) -> None:
        for recorder, t_s, seq, session, arrived_s, payload in self._commands_to_record:
            body = {k: v for k, v in payload.items() if k != "session"}
            recorder.write_command(t_s, seq, session or "", arrived_s, body)
        self._commands_to_record.clear()

    def _to_robot_command(
        self, slot: RobotSlot, payload: dict[str, Any]
    ) -> tuple[RobotCommand, list[teleop_mapping.TeleopState | None] | None]:
        """Turn a bus command into a robot command, checked in full; changes nothing.

        Kinds: ``target`` (absolute pos/quat/gripper/joints), ``delta`` (dpos (2, 3) in [m]
        added to the current targets) and ``hand`` (operator hand poses mapped one-to-one
        through the clutch mapping of `teleop_mapping`).

        Returns:
            The command, and for ``hand`` the clutch mapping states it leads to (the caller
            keeps them once the command is applied), else None.

        Raises:
            InvalidCommandError: with the reason (also KeyError for a missing field).
        """
        kind = payload.get("kind", "target")
        body = {
            k: payload[k] for k in ("pos", "quat", "gripper", "joints", "active") if k in payload
        }
        if kind == "target":
            return parse_command(body), None
        controller = self.world.controller
        if kind == "delta":
            dpos = checked_array("dpos", payload["dpos"], (2, 3))
            body["pos"] = controller.target_pos[slot.index] + dpos
            return parse_command(body), None
        if kind == "hand":
            hand_pos = checked_array("hand_pos", payload["hand_pos"], (2, 3))
            hand_quat = unit_quaternions(
                "hand_quat", checked_array("hand_quat", payload["hand_quat"], (2, 4))
            )
            clutch = checked_array("clutch", payload.get("clutch", [False, False]), (2,), bool)
            targets_pos = controller.target_pos[slot.index].copy()
            targets_quat = controller.target_quat[slot.index].copy()
            states = list(slot.hand)
            for arm in range(2):
                hand = _pose(hand_pos[arm], hand_quat[arm])
                state = states[arm]
                if state is None:
                    state = teleop_mapping.begin(hand, _pose(targets_pos[arm], targets_quat[arm]))
                state = (
                    teleop_mapping.clutch_down(state, hand)
                    if clutch[arm]
                    else teleop_mapping.clutch_up(state, hand)
                )
                states[arm] = state
                targets_pos[arm], targets_quat[arm] = teleop_mapping.pose_parts(
                    teleop_mapping.robot_target(state, hand)
                )
            body["pos"], body["quat"] = targets_pos, targets_quat
            return parse_command(body), states
        raise InvalidCommandError(f"unknown command kind {kind!r}; expected target, delta or hand")

    def _read_control(self, streams: dict[str, str]) -> None:
        if not streams:
            return
        if streams is self._control_ids:
            # The sweep: the same 100-key command every time, packed once.
            try:
                self._control_conn.send_packed_command(self._control_command, check_health=False)
                replies = _stream_entries(self._control_conn.read_response())
            except (redis.ConnectionError, OSError):
                # The connection reconnects on the next sweep; unread requests stay pending.
                log.warning("control stream read failed; retrying on the next sweep")
                self._control_conn.disconnect()
                return
        else:
            replies = _stream_entries(
                self.client.xreadgroup("shard", f"shard-{self.shard}", streams, count=16)
            )
        # Everything the requests write (events, registry, hints, acks) goes out as one
        # pipeline after they are applied: one round trip, not one per write, which on a busy
        # machine can each cost a wait for a core.
        self._writes = self.client.pipeline(transaction=False)
        try:
            self._apply_requests(replies)
        finally:
            writes, self._writes = self._writes, None
            writes.execute()

    def _apply_requests(
        self, replies: list[tuple[str, list[tuple[bytes, dict[bytes, bytes]]]]]
    ) -> None:
        writes = self._writes
        assert writes is not None
        for stream, entries in replies:
            rid = stream.split(":")[1]
            for entry_id, fields in entries:
                if fields:
                    self._apply_control_safely(rid, fields)
                writes.xack(stream, "shard", entry_id)

    def _apply_control_safely(self, rid: str, fields: dict[bytes, bytes]) -> None:
        """Apply one control request; a failure becomes a ``fault`` event, never an exception.

        A refused request (bad fields, unknown task: checked before anything changes) leaves
        the robot as it was. A request that failed while it changed the robot leaves it in
        state ``fault``: it takes no commands and no tutor until a ``reset`` (which the API
        sends when it reads the event) or an ``assign``/``release``.
        """
        kind: str | None = None
        slot = self.by_id.get(rid)
        try:
            kind, body = bus.decode_control(fields)
            if slot is None:
                raise KeyError(f"no robot {rid!r} in shard {self.shard}")
            self._apply_control(slot, kind, body)
            return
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
            writes = self._writes if self._writes is not None else self.client
            writes.hset(bus.ROBOTS_KEY, slot.robot_id, self._registry_entry(slot))
        self._emit_fault(rid, reason, request=kind, state=slot.state if slot else None)

    def _emit_fault(self, rid: str, reason: str, **fields: Any) -> None:
        """A ``fault`` event: the robot, what went wrong, when (Unix time in [s])."""
        self._emit("fault", robot_id=rid, reason=reason, at=time.time(), **fields)

    def _apply_control(self, slot: RobotSlot, kind: str, body: dict[str, Any]) -> None:
        if kind == "assign":
            task, seed = _layout(body["task"], body.get("seed", self._new_seed()))
            self._end_if_recording(slot, "failure", "reassigned")
            slot.session, slot.tutor_id = body.get("session"), body.get("tutor_id")
            slot.mode = body.get("mode", "teleop")
            self._reset(slot, task, seed)
        elif kind == "release":
            self._end_if_recording(slot, "failure", body.get("reason") or "released")
            slot.session, slot.tutor_id, slot.policy_session = None, None, None
            if slot.mode == "policy":  # undeployed: back to the tutors
                slot.mode, slot.policy_id, slot.policy_version = "teleop", None, None
            self._reset(slot, slot.task, self._new_seed())
        elif kind == "start_episode":
            if slot.session is None or body.get("session") != slot.session:
                raise ValueError("start_episode for a session that does not own the robot")
            if slot.state == "fault":
                raise ValueError("start_episode on a robot in fault; reset it first")
            self._end_if_recording(slot, "failure", "restarted")
            self._start_episode(slot, body.get("episode_id") or uuid.uuid4().hex)
        elif kind == "stop_episode":
            outcome = body.get("outcome", "success")
            if outcome not in OUTCOMES:
                raise ValueError(f"outcome {outcome!r}; expected one of {OUTCOMES}")
            if slot.recorder is not None:
                self._finish_episode(slot, outcome, reason=body.get("reason"))
            self._reset(slot, slot.task, self._new_seed())
        elif kind == "mark_subtask":
            if slot.recorder is not None:
                marker = {
                    "t_s": self.world.time_s(slot.index),
                    "source": "tutor",
                    "name": body.get("name"),
                    "index": len([m for m in slot.markers if m["source"] == "tutor"]),
                }
                slot.markers.append(marker)
                slot.recorder.write_event(marker["t_s"], "subtask", marker)
        elif kind == "reset":
            task, seed = _layout(body.get("task", slot.task), body.get("seed", self._new_seed()))
            self._end_if_recording(slot, "failure", body.get("reason") or "reset")
            self._reset(slot, task, seed)
        elif kind == "hold":
            if slot.state == "fault":
                raise ValueError("hold on a robot in fault; reset it first")
            # Targets at the measured pose: the arms stop where they are.
            frame = self.world.frame(slot.index)
            self.world.apply_command(slot.index, RobotCommand(pos=frame.ee_pos, quat=frame.ee_quat))
            slot.state = "hold"
        elif kind == "camera":
            if body.get("enabled", True):
                self.cameras.enable(slot.index, parse_request(body, self.world.camera_names))
            else:
                self.cameras.disable(slot.index)
        elif kind == "load_policy":
            self._load_policy(slot, body)
        elif kind == "takeover":
            self._take_over(slot, body)
        elif kind == "handback":
            self._hand_back(slot, body)
        # The registry shows the change now, not at the next heartbeat.
        writes = self._writes if self._writes is not None else self.client
        writes.hset(bus.ROBOTS_KEY, slot.robot_id, self._registry_entry(slot))
        if slot.state == "idle" and slot.session is None:
            writes.publish(bus.ROBOT_FREE_CHANNEL, slot.robot_id)

    @staticmethod
    def _new_seed() -> int:
        return int.from_bytes(os.urandom(4), "little")

    def _load_policy(self, slot: RobotSlot, body: dict[str, Any]) -> None:
        """Hand the robot to a deployed policy: its first policy episode starts now.

        Body: ``policy_id``, ``version``, ``task``, ``session`` (the deployment's, which the
        runner's commands carry). Refused (ValueError) for a robot a tutor holds or in fault.
        """
        session, policy_id = body.get("session"), body.get("policy_id")
        if not isinstance(session, str) or not session:
            raise ValueError("load_policy: expected the deployment's session")
        if not isinstance(policy_id, str) or not policy_id:
            raise ValueError("load_policy: expected a policy_id")
        if slot.session is not None and slot.mode != "policy":
            raise ValueError("load_policy on a robot a tutor holds; release it first")
        if slot.state == "fault":
            raise ValueError("load_policy on a robot in fault; reset it first")
        task, seed = _layout(body.get("task", slot.task), self._new_seed())
        if task is None:
            raise ValueError("load_policy: expected a task")
        self._end_if_recording(slot, "failure", "policy loaded")
        slot.session, slot.tutor_id, slot.mode = session, None, "policy"
        slot.policy_id, slot.policy_version = policy_id, str(body.get("version") or "")
        self._reset(slot, task, seed)
        self._start_episode(slot, uuid.uuid4().hex)

    def _hold_arms(self, slot: RobotSlot) -> None:
        """Targets at the measured pose: the arms stop where they are."""
        frame = self.world.frame(slot.index)
        self.world.apply_command(slot.index, RobotCommand(pos=frame.ee_pos, quat=frame.ee_quat))

    def _intervention_event(self, slot: RobotSlot, phase: str, body: dict[str, Any]) -> None:
        """The ``/task/intervention`` event in the episode file and ``intervention`` on
        ``fleet:events`` (the registry's intervention row takes its episode time)."""
        t_s = self.world.time_s(slot.index)
        data = {"phase": phase, "t_s": t_s, "session": slot.session or "", **body}
        if slot.recorder is not None:
            slot.recorder.write_event(t_s, "intervention", data)
        self._emit(
            "intervention",
            robot_id=slot.robot_id,
            episode_id=slot.episode_id,
            at=time.time(),
            **data,
        )

    def _take_over(self, slot: RobotSlot, body: dict[str, Any]) -> None:
        """A supervisor takes a policy episode over: the robot holds, the runner's commands
        are refused, the supervisor's session drives it; the episode goes on recording.

        Body: ``session`` (the supervisor's teleop session), ``supervisor_id``, ``reason``,
        ``alarm_id``. Refused (ValueError) unless the robot runs a policy episode that no
        supervisor holds.
        """
        session = body.get("session")
        if not isinstance(session, str) or not session:
            raise ValueError("takeover: expected the supervisor's session")
        if slot.mode != "policy" or slot.recorder is None:
            raise ValueError("takeover: the robot runs no policy episode")
        if slot.policy_session is not None:
            raise ValueError("takeover: a supervisor has taken the robot over already")
        self._hold_arms(slot)
        slot.policy_session, slot.session = slot.session, session
        slot.state, slot.supervised = "teleop", True
        # The supervisor's commands start their own sequence and clutch mapping.
        slot.hand, slot.last_seq = [None, None], -1
        fields = {k: body.get(k) for k in ("supervisor_id", "reason", "alarm_id")}
        self._intervention_event(slot, "start", fields)

    def _hand_back(self, slot: RobotSlot, body: dict[str, Any]) -> None:
        """The supervisor hands the robot back: ``action`` "resume" (the runner drives it on
        from where it is) or "end" (the episode ends with ``outcome``, the next one starts).

        Refused (ValueError) for a robot not taken over, or a session that does not hold it.
        """
        if slot.policy_session is None:
            raise ValueError("handback: no supervisor has taken the robot over")
        if body.get("session") != slot.session:
            raise ValueError("handback for a session that does not hold the robot")
        action, outcome = body.get("action"), body.get("outcome", "failure")
        if action not in ("resume", "end"):
            raise ValueError(f"handback action {action!r}; expected resume or end")
        if action == "end" and outcome not in OUTCOMES:
            raise ValueError(f"outcome {outcome!r}; expected one of {OUTCOMES}")
        self._hold_arms(slot)
        self._intervention_event(
            slot, "end", {"action": action, "outcome": outcome if action == "end" else None}
        )
        slot.session, slot.policy_session = slot.policy_session, None
        slot.hand, slot.last_seq = [None, None], -1
        if action == "resume" and slot.recorder is not None:
            # Held until the runner's first command, as at an episode's start.
            slot.state, slot.last_command_tick = "hold", self.tick
            return
        if slot.recorder is not None:
            self._finish_episode(slot, outcome, reason="ended by supervisor")
        # The policy episode loop starts the next episode on the idle robot.
        self._reset(slot, slot.task, self._new_seed())

    def _run_policy_episodes(self) -> None:
        """On a frame tick: the policy robots' episode loop (see the module docstring)."""
        frame_s = self.record_every * self.period_s
        silence_ticks = PILOT_SILENCE_S / self.period_s
        for slot in self.slots:
            if slot.mode != "policy" or slot.session is None or slot.task is None:
                continue
            if slot.policy_session is not None:
                continue  # a supervisor drives it: no budget, no silence hold, no auto end
            if slot.recorder is None:
                if slot.state == "idle":  # after a reset (fault, diverged physics, stop)
                    self._start_episode(slot, uuid.uuid4().hex)
                continue
            if slot.state == "policy":
                slot.driven_s += frame_s
                if self.tick - slot.last_command_tick > silence_ticks:
                    frame = self.world.frame(slot.index)
                    self.world.apply_command(
                        slot.index, RobotCommand(pos=frame.ee_pos, quat=frame.ee_quat)
                    )
                    slot.state = "hold"
            progress = slot.progress
            if progress is not None and progress.success:
                outcome, reason = "success", "success"
            elif slot.driven_s >= policy_budget_s(slot.task):
                outcome, reason = "failure", "time budget"
            else:
                continue
            self._finish_episode(slot, outcome, reason=reason)
            self._reset(slot, slot.task, self._new_seed())
            self._start_episode(slot, uuid.uuid4().hex)
            self.client.hset(bus.ROBOTS_KEY, slot.robot_id, self._registry_entry(slot))

    # ------------------------------------------------------------------ episodes

    def _reset(self, slot: RobotSlot, task: str | None, seed: int) -> None:
        """Home pose, the task's layout from ``seed``, state ``idle`` (also out of ``fault``).

        Raises:
            Whatever the physics reset raised; the robot is then in state ``fault``.
        """
        slot.state = "resetting"
        slot.task, slot.seed = task, seed
        try:
            self.world.reset(slot.index, task, seed)
        except Exception:
            slot.state = "fault"
            raise
        slot.hand = [None, None]
        slot.last_seq = -1
        slot.state = "idle"
        slot.rests_from_tick = self.tick + self.rest_settle_ticks

    def _start_episode(self, slot: RobotSlot, episode_id: str) -> None:
        if slot.task is None:
            raise ValueError("start_episode before a task was assigned")
        self.world.reset(slot.index, slot.task, slot.seed)
        started_at = datetime.datetime.now(datetime.UTC)
        metadata = {
            "robot": slot.robot_id,
            "shard": str(self.shard),
            "task": slot.task,
            "seed": str(slot.seed),
            "tutor": "" if slot.tutor_id is None else str(slot.tutor_id),
            "mode": slot.mode,
            "session": slot.session or "",
            "model_version": MODEL_VERSION,
            "code_version": _code_version(),
            **self._policy_fields(slot),
        }
        # The file is created by the recorder process, as are all its writes.
        slot.recorder = self._recorder.open(episode_id, metadata, started_at)
        slot.episode_id, slot.supervised = episode_id, False
        slot.progress = TaskProgress(get_task(slot.task), self.world.object_names)
        slot.markers = []
        slot.episode_started_tick = self.tick
        slot.hand = [None, None]
        slot.last_seq = -1
        if slot.index in self.cameras.requests:
            self.cameras.requests[slot.index].next_due_s = 0.0  # sim time restarts at reset
        # A policy episode holds until its runner's first command.
        slot.state = "hold" if slot.mode == "policy" else "teleop"
        slot.driven_s, slot.last_command_tick = 0.0, self.tick
        slot.recorder.write_event(0.0, "mode", {"mode": slot.mode, "state": slot.state})
        self._emit(
            "episode_started",
            episode_id=episode_id,
            robot_id=slot.robot_id,
            task=slot.task,
            tutor_id=slot.tutor_id,
            session=slot.session,
            mode=slot.mode,
            seed=slot.seed,
            started_at=started_at.timestamp(),
            **self._policy_fields(slot),
        )

    @staticmethod
    def _policy_fields(slot: RobotSlot) -> dict[str, str]:
        """``policy_id`` and ``policy_version`` of a policy episode; nothing otherwise."""
        if slot.mode != "policy" or slot.policy_id is None:
            return {}
        return {"policy_id": slot.policy_id, "policy_version": slot.policy_version or ""}

    def _end_if_recording(self, slot: RobotSlot, outcome: str, reason: str) -> None:
        if slot.recorder is not None:
            self._finish_episode(slot, outcome, reason=reason)

    def _finish_episode(self, slot: RobotSlot, outcome: str, reason: str | None = None) -> None:
        recorder, episode_id = slot.recorder, slot.episode_id
        assert recorder is not None and episode_id is not None
        progress = slot.progress
        detected = [{"name": n, "t_s": t} for n, t in (progress.completed if progress else [])]
        tutor_markers = [m for m in slot.markers if m["source"] == "tutor"]
        success_detected = bool(progress.success) if progress else False
        fields = {
            "episode_id": episode_id,
            "robot_id": slot.robot_id,
            "task": slot.task,
            "seed": slot.seed,
            "tutor_id": slot.tutor_id,
            "session": slot.session,
            "mode": "supervised" if slot.supervised and slot.mode == "policy" else slot.mode,
            **self._policy_fields(slot),
            "outcome": outcome,
            "reason": reason,
            "success_detected": success_detected,
            "subtasks_detected": detected,
            "subtask_markers": tutor_markers,
            "ended_at": time.time(),
        }
        slot.recorder, slot.episode_id, slot.progress = None, None, None
        if outcome == "discard":
            recorder.abort()
            self._emit("episode_finished", **fields, file_path=None)
            return
        finishing = recorder.finish(outcome)  # after every write of the episode

        def finish() -> None:
            try:
                finished = finishing.result()
            except Exception as exc:  # the file stays .partial and is recovered on restart
                log.error("finishing episode %s failed: %s", episode_id, exc)
                with contextlib.suppress(redis.RedisError):
                    self._emit_fault(str(fields["robot_id"]), f"finish failed: {exc}")
                return
            recorded = finished.file
            event = {
                **fields,
                "file_path": f"episodes/{recorded.relpath}",
                "bytes": recorded.bytes,
                "sha256": recorded.sha256,
                "frame_count": recorded.frame_count,
                "duration_s": recorded.duration_s,
                "motion": finished.motion,
            }
            self._announce_finished(recorded.path, event)

        self._finisher.submit(finish)

    def _announce_finished(self, path: Path, event: dict[str, Any]) -> None:
        """Emit ``episode_finished`` for a durable file, surviving Redis and shard outages.

        The event is first written next to the file (``<file>.event.json``) and removed once
        Redis has it; a shard that starts re-emits every such file it finds, so an episode is
        registered even if Redis was down or the shard died in between. The registry applies
        events by episode id, so one emitted twice is harmless.
        """
        pending = write_pending_event(path, event)
        deadline = time.monotonic() + self.emit_retry_s
        delay = 0.05
        while True:
            try:
                self._emit("episode_finished", **event)
            except (redis.ConnectionError, redis.TimeoutError, OSError):
                if time.monotonic() + delay > deadline:
                    log.error("episode %s stays pending in %s", event["episode_id"], pending)
                    return
                time.sleep(delay)
                delay = min(2 * delay, 2.0)
                continue
            pending.unlink(missing_ok=True)
            return

    def _record(self, finite: np.ndarray) -> None:
        """A frame of every robot in an episode, sent to the recorder as one batch."""
        rows: list[int] = []
        episode_ids: list[str] = []
        for slot in self.slots:
            if slot.recorder is None:
                continue
            if slot.episode_started_tick == self.tick:
                continue  # the state predates the control phase that reset this robot
            if not finite[slot.index]:
                self._finish_episode(slot, "failure", reason="physics diverged")
                self._reset(slot, slot.task, self._new_seed())
                self._emit_fault(slot.robot_id, "physics diverged", state=slot.state)
                continue
            rows.append(slot.index)
            episode_ids.append(slot.recorder.episode_id)
        if rows:
            self._recorder.write_frames(episode_ids, self.world.frame_batch(rows))

    def _update_progress(self, finite: np.ndarray) -> None:
        """Subtask and success checks, at 10 Hz: 0.1 s resolution for a fifth of the cost.

        A fifth of the robots each tick, not all of them every fifth tick: the same work,
        without a long tick every 0.1 s.
        """
        phase = (self.tick // self.record_every) % PROGRESS_EVERY
        for slot in self.slots[phase::PROGRESS_EVERY]:
            if slot.recorder is None or slot.progress is None:
                continue
            if not finite[slot.index]:
                continue  # `_record` ends the episode
            frame = self.world.frame(slot.index)
            for name in slot.progress.update(frame):
                slot.recorder.write_event(
                    frame.t_s, "subtask", {"name": name, "source": "sim", "t_s": frame.t_s}
                )
            if slot.state == "policy":  # the policy drives (not held, not taken over)
                self._detect_help(slot, frame)

    def _detect_help(self, slot: RobotSlot, frame: RobotFrame) -> None:
        """Feed a policy robot's needs-help detector; its one alarm per episode goes out as
        ``needs_help`` on ``fleet:events`` (`sim_fleet.tasks.needs_help`)."""
        progress, episode_id = slot.progress, slot.episode_id
        assert progress is not None and episode_id is not None
        if slot.help is None or slot.help[0] != episode_id:
            detector = HelpDetector(
                progress.task, self.world.object_names, self.help_config, self.world.config
            )
            slot.help = (episode_id, detector)
        alarm = slot.help[1].update(frame, progress, slot.policy_uncertainty)
        if alarm is not None:
            self._emit(
                "needs_help",
                robot_id=slot.robot_id,
                episode_id=episode_id,
                task=slot.task,
                reason=alarm.reason,
                detail=alarm.detail,
                urgency=alarm.urgency,
                t_s=alarm.t_s,
                at=time.time(),
            )

    # ------------------------------------------------------------------ outputs

    def _states_due(self) -> list[int]:
        """Indexes of the robots whose state goes out this tick (see the module docstring)."""
        publish_idle = self.tick % self.idle_state_every == 0
        fresh, owed = [], []
        for slot in self.slots:
            if slot.driven():
                slot.state_credit += self._state_credit_per_tick
                if slot.fresh_command:
                    fresh.append(slot.index)
                elif slot.state_credit >= 1.0:
                    owed.append(slot.index)
                else:
                    continue
                slot.state_credit = max(0.0, slot.state_credit - 1.0)
                slot.fresh_command = False
            elif publish_idle:
                owed.append(slot.index)
        # A new command's state is what a tutor waits for: those robots are stepped first.
        return fresh + owed

    def _resting(self) -> set[int]:
        """Indexes of the robots whose physics rests this tick: idle, nobody's (no session,
        not deployed) and settled since their last reset, but for one tick in
        ``rest_step_every`` (at a phase of its own per robot, to spread the cost)."""
        tick, every = self.tick, self.rest_step_every
        return {
            slot.index
            for slot in self.slots
            if slot.state == "idle"
            and slot.session is None
            and slot.mode != "policy"
            and tick >= slot.rests_from_tick
            and (tick + slot.index) % every
        }

    def _step_and_publish(self, started: float) -> float:
        """Step the physics in groups, robots with a state due first, and publish each
        group's states as soon as it is stepped: a state waits for its own robot's physics
        and that of the robots before it, not for the whole shard's.

        Returns the wall time in [s] spent publishing (the rest was physics)."""
        publish_s = 0.0
        due = self._states_due()
        due_set = set(due)
        groups: list[list[int]] = [
            due[k : k + STATE_GROUP] for k in range(0, len(due), STATE_GROUP)
        ]
        rest = [i for i in range(len(self.slots)) if i not in due_set]
        rest += list(range(len(self.slots), self.world.n_robots))  # a 0-robot shard's spare
        if rest:
            groups.append(rest)
        for group in self.world.step_in_groups(groups, self._resting()):
            if group is rest:
                continue
            publish_started = time.perf_counter()
            t_server_ms = time.time() * 1e3
            times, arrays = self.world.state_rows(group)
            batch = []
            for i, t_s, robot_arrays in zip(group, times, arrays, strict=True):
                slot = self.slots[i]
                message = self._state(slot, t_s, robot_arrays, t_server_ms)
                batch.append(resp_publish(slot.channel, bus.encode_state(message)))
            self._write_states(b"".join(batch))
            now = time.perf_counter()
            publish_s += now - publish_started
            self._publish_after_ms.append((now - started) * 1000.0)
        return publish_s

    def _write_states(self, packed: bytes) -> None:
        """Send packed PUBLISHes; a lost connection is reopened (at most once a second) and
        the states of the ticks in between are dropped, as latest-wins states may be."""
        if self._state_publisher is None:
            if time.monotonic() < self._state_reconnect_at:
                return
            self._state_reconnect_at = time.monotonic() + 1.0
            try:
                self._state_publisher = _reply_off_connection(self.client)
            except (redis.ConnectionError, OSError):
                log.warning("state publisher reconnect failed; retrying in 1 s")
                return
        try:
            self._state_publisher.send_packed_command([packed], check_health=False)
        except (redis.ConnectionError, OSError):
            log.warning("state publisher connection lost; reconnecting")
            self._state_publisher.disconnect()
            self._state_publisher = None

    @staticmethod
    def _state(
        slot: RobotSlot, t_s: float, arrays: tuple[np.ndarray, ...], t_server_ms: float
    ) -> dict[str, Any]:
        """The ``state`` message of one robot (docs/protocol.md): its time t_s in [s] and
        its arrays as `World.state_rows` gives them; t_server_ms is the wall clock in [ms]
        when it is published."""
        progress = slot.progress
        return {
            "type": "state",
            "robot_id": slot.robot_id,
            "state": slot.state,
            "task": slot.task,
            "episode_id": slot.episode_id,
            "t_s": t_s,
            "seq": slot.last_seq,
            "t_client": slot.last_client_t,
            "t_server": t_server_ms,
            **dict(zip(STATE_ARRAYS, arrays, strict=True)),
            "subtasks_done": progress.done if progress else [],
            "success": bool(progress.success) if progress else False,
            "rejected": slot.rejected,
            "error": slot.last_error,
        }

    def _heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_heartbeat < HEARTBEAT_PERIOD_S:
            return
        self._last_heartbeat = now
        mapping = {slot.robot_id: self._registry_entry(slot) for slot in self.slots}
        if mapping:
            self.client.hset(bus.ROBOTS_KEY, mapping=mapping)  # type: ignore[arg-type]
        self.client.hset(bus.SHARDS_KEY, str(self.shard), orjson.dumps(self.status()))

    def status(self) -> dict[str, Any]:
        """The shard's registry entry: its robots and its timing since the last heartbeat.

        ``tick_*_ms`` is the time a tick takes, ``late_*_ms`` how late it started against
        its schedule, ``publish_after_*_ms`` how far into the tick each group of states was
        published, ``command_age_*_ms`` how long applied commands took from the API to their
        tick,
        ``phase_<name>_ms`` the mean time per tick spent in each phase.
        """
        period_ticks = self.tick - self._ticks_at_heartbeat
        ticks = self.tick_ms[-period_ticks:] if period_ticks else []
        self._ticks_at_heartbeat = self.tick
        window = {
            "tick": ticks,
            "late": self._late_ms,
            "publish_after": self._publish_after_ms,
            "command_age": self._command_age_ms,
        }
        status: dict[str, Any] = {
            "shard": self.shard,
            "pid": os.getpid(),
            "robots": len(self.slots),
            "driven": sum(1 for slot in self.slots if slot.driven()),
            "heartbeat_at": time.time(),
            "ticks": self.tick,
        }
        for name, total_s in self.phase_s.items():
            spent_s = total_s - self._phase_s_at_heartbeat.get(name, 0.0)
            if period_ticks:
                status[f"phase_{name}_ms"] = round(spent_s * 1000.0 / period_ticks, 3)
        self._phase_s_at_heartbeat = dict(self.phase_s)
        for name, values in window.items():
            if values:
                p50, p99 = np.percentile(values, [50, 99])
                status[f"{name}_p50_ms"] = round(float(p50), 2)
                status[f"{name}_p99_ms"] = round(float(p99), 2)
        self._late_ms, self._publish_after_ms, self._command_age_ms = [], [], []
        return status

    def _registry_entry(self, slot: RobotSlot) -> bytes:
        # A robot nobody holds has no task, whatever its workcell was last laid out for.
        busy = slot.session is not None or slot.episode_id is not None
        # An episode's progress for the supervisors' grid: subtasks done of all, time [s].
        progress: dict[str, Any] = {}
        if slot.progress is not None and slot.episode_id is not None:
            done = slot.progress.done
            progress = {
                "subtasks_done": int(np.count_nonzero(done)),
                "subtasks_total": len(done),
                "episode_t_s": round(self.world.time_s(slot.index), 2),
                "supervised": slot.policy_session is not None,
            }
        return bus.encode_registry_entry(
            self.shard,
            slot.state,
            slot.task if busy else None,
            session=slot.session,
            episode_id=slot.episode_id,
            mode=slot.mode,
            pid=os.getpid(),
            **self._policy_fields(slot),
            **progress,
        )

    def _emit(self, kind: str, **fields: Any) -> None:
        """Append to ``fleet:events``: with the control phase's writes when called from it,
        else at once (the finisher thread always writes at once)."""
        on_tick_thread = threading.get_ident() == self._tick_thread
        writes = self._writes if self._writes is not None and on_tick_thread else self.client
        writes.xadd(
            bus.EVENTS_STREAM,
            bus.encode_event(kind, **fields),  # type: ignore[arg-type]
            maxlen=bus.EVENTS_MAXLEN,
            approximate=True,
        )


def policy_budget_s(task: str) -> float:
    """How long the policy may drive one episode of ``task`` in [s]: what a bot tutor allows
    an operator of average pace (the evaluation rollout's budget too)."""
    return get_task(task).time_limit_s()


def _layout(task: Any, seed: Any) -> tuple[str | None, int]:
    """A reset's task name (None parks the objects) and layout seed, checked before use.

    Raises:
        UnknownTaskError: listing the valid task names.
        ValueError: a seed that is not a non-negative integer.
    """
    if task is not None:
        get_task(task)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r:.40}")
    return task, seed


def write_pending_event(path: Path, event: dict[str, Any]) -> Path:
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
        file.write(orjson.dumps(event))
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, pending)
    fsync_directory(pending.parent)
    return pending


def _uncertainty(payload: dict[str, Any]) -> float | None:
    """A policy command's ``uncertainty`` (the spread of its chunk), if a finite number."""
    value = payload.get("uncertainty")
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def _seq_and_client_time(payload: dict[str, Any]) -> tuple[int, float]:
    """A bus command's ``seq`` (an integer in [0, 2^63)) and ``t_client`` in [ms] (finite).

    Raises:
        InvalidCommandError: naming the field.
    """
    seq = payload.get("seq")
    if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < MAX_SEQ:
        raise InvalidCommandError(f"seq: expected an integer in [0, 2^63), got {seq!r:.40}")
    raw = payload.get("t_client", 0.0)
    t_client = math.nan
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        with contextlib.suppress(OverflowError):  # an integer beyond the float range
            t_client = float(raw)
    if not math.isfinite(t_client):
        raise InvalidCommandError(f"t_client: expected a finite number in [ms], got {raw!r:.40}")
    return seq, t_client


def _stream_entries(reply: Any) -> list[tuple[str, list[tuple[bytes, dict[bytes, bytes]]]]]:
    """Normalize an XREADGROUP reply (RESP2 list or RESP3 map, parsed or raw)."""
    if not reply:
        return []
    items = reply.items() if isinstance(reply, dict) else reply
    result = []
    for stream, entries in items:
        name = stream.decode() if isinstance(stream, bytes) else str(stream)
        normalized = []
        for entry_id, fields in entries:
            if isinstance(fields, list):
                fields = dict(zip(fields[::2], fields[1::2], strict=True))
            normalized.append((entry_id, fields))
        result.append((name, normalized))
    return result


def _reply_off_connection(client: redis.Redis) -> Any:
    """A dedicated connection that never reads replies (``CLIENT REPLY OFF``).

    State is latest-wins and published 5000 times a second at full fleet load; waiting for
    and parsing each integer reply would cost more than the publish itself.
    """
    connection = client.connection_pool.make_connection()
    connection.connect()
    connection.send_command("CLIENT", "REPLY", "OFF")
    return connection


def _code_version() -> str:
    from importlib.metadata import version

    return version("dfactory")


def run_shard(
    settings: Any,
    *,
    n_robots: int,
    shard: int,
    speed: float = 1.0,
    control_hz: float | None = None,
) -> int:
    """Entry point of ``dfactory fleet``: run until SIGTERM/SIGINT; returns the exit status."""
    logging.basicConfig(level=logging.WARNING)
    client = redis.Redis.from_url(settings.require_redis_url())
    instance = Shard(
        client,
        shard=shard,
        n_robots=n_robots,
        episodes_dir=Path(settings.storage_dir) / "episodes",
        control_hz=settings.fleet_control_hz if control_hz is None else control_hz,
        speed=speed,
        render_budget_ms=settings.fleet_render_budget_ms,
    )

    def on_signal(_signum: int, _frame: object) -> None:
        instance.stop_requested = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    instance.start()
    freeze_long_lived()
    try:
        instance.run()
    except RecorderDied as exc:
        # Episodes in flight stay partial; the restarted shard recovers them.
        log.error("stopping: %s", exc)
        return 1
    finally:
        instance.close()
    return 0
