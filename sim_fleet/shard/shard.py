"""A fleet shard: one process that owns K robots and steps them on a fixed clock.

Each tick (``1 / control_hz`` of sim time, 10 ms by default, paced to wall time divided by
``speed``, `clock`):

1. drain the latest teleop/policy command per robot from pub/sub (latest wins) and apply it
   (`commands`);
2. step the physics of every robot and publish states as it goes: the robots whose state is
   due this tick are stepped first, ``STATE_GROUP`` at a time, each group's states published
   as soon as it is stepped (`World.step_in_groups`). A driven robot's state is due on every
   tick that applied a new command, otherwise often enough for ``STATE_MIN_HZ``; an idle
   robot's at ``IDLE_STATE_HZ`` (an idle robot nobody holds rests, its physics not stepped
   but at ``REST_STEP_HZ``, once settled ``REST_SETTLE_S`` after its reset);
3. record the applied commands; on a frame tick (``RECORD_HZ``), detect subtasks and success
   (10 Hz, a fifth of the robots each frame tick) and run the policy robots' episode loop
   (`episodes`);
4. read reliable control requests (assign, start/stop episode, …) from the streams of the
   robots hinted since the last tick, and of every robot at ``CONTROL_SWEEP_HZ``, and apply
   them (`control`); acknowledge each after its effect is applied;
5. on a frame tick, record a frame for every robot in an episode; refresh the registry
   heartbeat once per second.

The control rate sets how long a new command waits for the tick that applies it (up to one
period) and how much of the physics runs before its state goes out; frames are recorded at
``RECORD_HZ`` whatever the control rate, so a faster control loop costs only its per-tick
work (IK, reading the robots back), not more recording.

Recording (frames, commands, events, images) is only handed to the shard's recorder process
(`sim_fleet.recording.process`), one message every few ticks with a frame tick's frames as
one batch; the files are encoded, compressed and written there, at a lower CPU priority.

State goes out before control requests, detection and recording: a tutor's command → state
latency is the wait for the next tick, the command phase and the physics of the robots
stepped before it. A state's ``subtasks_done`` and ``success`` are therefore those of the
last detection (≤ 0.1 s old).
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import redis

from sim_fleet import bus, contract
from sim_fleet.cameras import CameraRig
from sim_fleet.recording import recover_partials
from sim_fleet.recording.process import RecorderProcess, RemoteEpisode
from sim_fleet.robot.commands import InvalidCommandError, RobotCommand, parse_target_batch
from sim_fleet.shard import bus_io, commands
from sim_fleet.shard.clock import TickClock
from sim_fleet.shard.control import ControlPlane, new_seed
from sim_fleet.shard.episodes import Episodes
from sim_fleet.shard.outbox import emit, pending_events
from sim_fleet.shard.rates import (
    CONTROL_SWEEP_HZ,
    DEFAULT_CONTROL_HZ,
    HEARTBEAT_PERIOD_S,
    IDLE_STATE_HZ,
    RECORD_HZ,
    REST_SETTLE_S,
    REST_STEP_HZ,
    STATE_GROUP,
    STATE_MIN_HZ,
)
from sim_fleet.shard.slot import DRIVEN_STATES, RobotSlot
from sim_fleet.tasks.needs_help import HelpConfig
from sim_fleet.world import World

log = logging.getLogger("dfactory.fleet")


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
        self.clock = TickClock(shard, self.period_s, speed)
        self.recorder = RecorderProcess(
            self.episodes_dir, self.world.joint_names, self.world.object_names
        )
        self._finisher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="finish")
        self._commands = bus_io.command_socket(client, shard)
        self._control = bus_io.ControlReader(client, shard, self.by_id)
        self._states = bus_io.StatePublisher(client)
        self._control_hinted: set[str] = set()
        self._command_channels: dict[bytes, tuple[str, bool]] = {}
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
        self._last_heartbeat = 0.0
        self.stop_requested = False
        # Thresholds of the needs-help detectors run for policy robots.
        self.help_config = HelpConfig()
        self._redis_warned_at = -float("inf")
        self.episodes = Episodes(self)
        self.control = ControlPlane(self, self.episodes)

    # The tick's timing lives on its clock; these are the names the benches read.
    @property
    def tick_ms(self) -> list[float]:
        return self.clock.tick_ms

    @property
    def phase_s(self) -> dict[str, float]:
        return self.clock.phase_s

    @phase_s.setter
    def phase_s(self, value: dict[str, float]) -> None:
        self.clock.phase_s = value

    @property
    def recorder_pid(self) -> int | None:
        """Process id of the shard's recorder process, once started."""
        return self.recorder.pid

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Recover orphaned episodes, create control groups, subscribe, register robots."""
        for pending, event in pending_events(self.episodes_dir):
            emit(self.client, event)
            pending.unlink()
        for episode in recover_partials(self.episodes_dir):
            recovered = contract.EpisodeRecovered(
                episode_id=episode.episode_id,
                file_path=f"episodes/{episode.relpath}",
                bytes=episode.bytes,
                sha256=episode.sha256,
                frame_count=episode.frame_count,
                duration_s=episode.duration_s,
                outcome=episode.outcome,  # type: ignore[arg-type]
                metadata=episode.metadata,
            )
            emit(self.client, recovered)
        # After recovery, which must see only the files of earlier runs.
        self.recorder.start()
        self._control.create_groups()
        # Requests delivered before a crash but never acknowledged are applied first.
        self._apply_control(self._control.read(self.by_id, from_id="0"))
        if self.slots:
            self._commands.connect()
        self._heartbeat(force=True)
        if self.slots:
            self.client.publish(bus.ROBOT_FREE_CHANNEL, self.slots[0].robot_id)

    def close(self) -> None:
        for slot in self.slots:
            if slot.recorder is not None:
                # A stopping shard keeps what was recorded: the episode ends as a failure.
                self.episodes.finish(slot, "failure", "shard stopped", self.client)
        self.recorder.send_tick(flush=True)
        self._finisher.shutdown(wait=True)  # every finish answered, or failed
        self.recorder.close()
        self.cameras.close()
        self._commands.close()
        self._states.close()
        self._control.close()
        with contextlib.suppress(redis.RedisError):  # Redis may be the reason we stop
            if self.slots:
                self.client.hdel(bus.ROBOTS_KEY, *self.by_id)
            self.client.hdel(bus.SHARDS_KEY, str(self.shard))

    def run(self, max_ticks: int | None = None) -> None:
        """Tick until stopped, paced to wall time. While Redis is unreachable the robots keep
        stepping and recording; what needed Redis in those ticks is retried or dropped."""
        clock = self.clock
        clock.restart()
        while not self.stop_requested and (max_ticks is None or self.tick < max_ticks):
            started = clock.wait_for_tick()
            try:
                self.step_once()
            except (redis.ConnectionError, redis.TimeoutError) as exc:
                self.tick += 1
                if started > self._redis_warned_at + 5.0:
                    self._redis_warned_at = started
                    log.warning("Redis unreachable (%s); the robots keep running", exc)
            clock.tick_done(started)
            self.recorder.check()

    # ------------------------------------------------------------------ the tick

    def step_once(self) -> None:
        """One tick, the phases in order (module docstring)."""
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
            self.episodes.update_progress(finite)
            self.episodes.run_policy_episodes()
        t3b = clock()
        if self.tick % self.control_sweep_every == 0:
            self._control_hinted.clear()
            self._apply_control(self._control.sweep())
        elif self._control_hinted:
            hinted, self._control_hinted = self._control_hinted, set()
            self._apply_control(self._control.read(hinted))
        t4 = clock()
        if frame_tick:
            self.episodes.record(finite)
            if self.cameras.requests:
                recorders = {s.index: s.recorder for s in self.slots if s.recorder is not None}
                self.cameras.render_due(self.world, recorders)
        self.recorder.send_tick()
        self._heartbeat()
        t5 = clock()
        phases = self.clock.phase_s
        phases["commands"] += t1 - t0
        phases["physics"] += t2 - t1
        phases["publish"] += t3 - t2
        phases["control"] += t4 - t3b
        phases["recording"] += t5 - t4 + t3b - t3
        self.tick += 1

    def _apply_control(self, replies: bus_io.StreamEntries) -> None:
        """Apply control requests; everything they write (events, registry, hints, acks)
        goes out as one pipeline afterwards: one round trip, not one per write, which on a
        busy machine can each cost a wait for a core."""
        if not replies:
            return
        writes = self.client.pipeline(transaction=False)
        try:
            self.control.apply_entries(replies, writes)
        finally:
            writes.execute()

    # ------------------------------------------------------------------ commands

    def _drain_commands(self) -> None:
        arrived_s = time.time()
        latest = bus_io.drain_commands(
            self._commands, self.by_id, self._control_hinted, self._command_channels
        )
        self._apply_commands(latest, arrived_s)

    def _apply_commands(self, latest: dict[str, dict[str, Any]], arrived_s: float) -> None:
        """Apply the latest command of each robot (by robot id), in that order, as
        `_apply_command` applies each. The plain ``target`` commands of robots their
        session drives, with a fresh seq, are checked and applied together, one batch per
        set of fields; a batch that fails its checks, and every other command, goes one
        by one through `_apply_command`, which gives the reason of a refusal."""
        # Per command: its slot and payload, and (seq, t_client) once it joined a batch.
        taken: list[tuple[RobotSlot, dict[str, Any], tuple[int, float] | None]] = []
        times_s: dict[int, float] = {}  # robot times of the batched commands in [s]
        batches: dict[tuple[str, ...], list[int]] = {}
        by_id = self.by_id
        for rid, payload in latest.items():
            slot = by_id.get(rid)
            if slot is None:
                continue
            seq_t: tuple[int, float] | None = None
            if slot.state in DRIVEN_STATES and payload.get("session") == slot.session:
                fields = commands.plain_target_fields(payload)
                if fields is not None:
                    try:
                        seq_t = commands.seq_and_client_time(payload)
                    except InvalidCommandError:
                        pass  # refused one by one below, with the reason
                    else:
                        if seq_t[0] > slot.last_seq:
                            batches.setdefault(fields, []).append(len(taken))
                        else:
                            seq_t = None
            taken.append((slot, payload, seq_t))
        world = self.world
        for fields, members in batches.items():
            batch = parse_target_batch(
                {name: [taken[k][1][name] for k in members] for name in fields}
            )
            if batch is None:
                for k in members:
                    taken[k] = (taken[k][0], taken[k][1], None)
                continue
            rows = [taken[k][0].index for k in members]
            t_s = world.apply_targets(rows, batch)
            times_s.update(zip(rows, t_s.tolist(), strict=True))
        for slot, payload, seq_t in taken:
            if seq_t is None:
                self._apply_command(slot, payload, arrived_s)
            else:
                seq, t_client = seq_t
                self._command_taken(
                    slot, payload, seq, t_client, None, arrived_s, times_s[slot.index]
                )

    def _apply_command(self, slot: RobotSlot, payload: dict[str, Any], arrived_s: float) -> None:
        if slot.state not in DRIVEN_STATES or payload.get("session") != slot.session:
            slot.rejected += 1
            slot.last_error = "command for a session that does not own this robot"
            return
        controller = self.world.controller
        try:
            seq, t_client = commands.seq_and_client_time(payload)
            if seq <= slot.last_seq:
                return  # stale: latest wins
            command, hand = commands.to_robot_command(
                payload,
                controller.target_pos[slot.index],
                controller.target_quat[slot.index],
                slot.hand,
            )
            self.world.apply_command(slot.index, command)
        except (InvalidCommandError, KeyError, TypeError, ValueError) as exc:
            slot.rejected += 1
            slot.last_error = str(exc)
            return
        self._command_taken(slot, payload, seq, t_client, hand, arrived_s, None)

    def _command_taken(
        self,
        slot: RobotSlot,
        payload: dict[str, Any],
        seq: int,
        t_client: float,
        hand: commands.HandStates | None,
        arrived_s: float,
        t_s: float | None,
    ) -> None:
        """The slot's bookkeeping once its command is applied: seq, state, recording;
        ``t_s`` is the robot's time in [s] when known (None: read it from the world)."""
        # Only an applied command moves the clutch mapping on: a refused one leaves no trace.
        if hand is not None:
            slot.hand = hand
        if slot.state == "hold":
            slot.state = slot.mode if slot.mode == "policy" else "teleop"
        slot.last_seq = seq
        slot.last_client_t = t_client
        slot.fresh_command = True
        slot.last_command_tick = self.tick
        slot.policy_uncertainty = commands.uncertainty(payload)
        t_api = payload.get("t_api")
        if isinstance(t_api, float):
            self.clock.command_age_ms.append((arrived_s - t_api) * 1000.0)
        if slot.recorder is not None:
            # Written after this tick's states are out: recording is off the latency path.
            self._commands_to_record.append(
                (
                    slot.recorder,
                    self.world.time_s(slot.index) if t_s is None else t_s,
                    seq,
                    slot.session,
                    arrived_s,
                    payload,
                )
            )

    def _record_commands(self) -> None:
        for recorder, t_s, seq, session, arrived_s, payload in self._commands_to_record:
            # The payload less its session (a copy: cheaper than filtering key by key).
            body = dict(payload)
            body.pop("session", None)
            recorder.write_command(t_s, seq, session or "", arrived_s, body)
        self._commands_to_record.clear()

    # ------------------------------------------------------------------ physics and states

    def _states_due(self) -> list[int]:
        """Indexes of the robots whose state goes out this tick (see the module docstring)."""
        publish_idle = self.tick % self.idle_state_every == 0
        per_tick = self._state_credit_per_tick
        fresh: list[int] = []
        owed: list[int] = []
        # One pass over every robot each tick: the slot's fields are read once each.
        for slot in self.slots:
            if slot.state in DRIVEN_STATES:
                credit = slot.state_credit + per_tick
                if slot.fresh_command:
                    fresh.append(slot.index)
                    slot.fresh_command = False
                elif credit >= 1.0:
                    owed.append(slot.index)
                else:
                    slot.state_credit = credit
                    continue
                # One publish paid, the credit never below 0.
                slot.state_credit = credit - 1.0 if credit > 1.0 else 0.0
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
        published = list(groups)  # per group, the robots whose states go out after it
        rest = [i for i in range(len(self.slots)) if i not in due_set]
        rest += list(range(len(self.slots), self.world.n_robots))  # a 0-robot shard's spare
        if rest:
            if groups and len(groups[-1]) + len(rest) <= STATE_GROUP:
                # A small shard: the rest steps with the last group, one batch call fewer a
                # tick; those states wait for no more physics than a full group's.
                groups[-1] = groups[-1] + rest
            else:
                groups.append(rest)
                published.append([])
        publish_after_ms = self.clock.publish_after_ms
        slots = self.slots
        steps = self.world.step_in_groups(groups, self._resting())
        for _, rows in zip(steps, published, strict=True):
            if not rows:
                continue
            publish_started = time.perf_counter()
            self._states.publish_states(
                rows,
                self.world.frame_batch(rows),
                [slots[i] for i in rows],
                time.time() * 1e3,
            )
            now = time.perf_counter()
            publish_s += now - publish_started
            publish_after_ms.append((now - started) * 1000.0)
        return publish_s

    # ------------------------------------------------------------------ robots

    def reset(self, slot: RobotSlot, task: str | None, seed: int) -> None:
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

    def hold_arms(self, slot: RobotSlot) -> None:
        """Targets at the measured pose: the arms stop where they are."""
        frame = self.world.frame(slot.index)
        self.world.apply_command(slot.index, RobotCommand(pos=frame.ee_pos, quat=frame.ee_quat))

    @staticmethod
    def new_seed() -> int:
        return new_seed()

    def emit_fault(
        self, rid: str, reason: str, writes: redis.Redis | None = None, **fields: Any
    ) -> None:
        """A ``fault`` event: the robot, what went wrong, when (Unix time in [s])."""
        fault = contract.Fault(robot_id=rid, reason=reason, at=time.time(), **fields)
        emit(self.client if writes is None else writes, fault)

    # ------------------------------------------------------------------ registry

    def _heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_heartbeat < HEARTBEAT_PERIOD_S:
            return
        self._last_heartbeat = now
        mapping = {slot.robot_id: self.registry_entry(slot) for slot in self.slots}
        if mapping:
            self.client.hset(bus.ROBOTS_KEY, mapping=mapping)  # type: ignore[arg-type]
        self.client.hset(bus.SHARDS_KEY, str(self.shard), orjson.dumps(self.status()))

    def status(self) -> dict[str, Any]:
        """The shard's registry entry: its robots and its timing since the last heartbeat.

        ``tick_*_ms`` is the time a tick takes, ``late_*_ms`` how late it started against
        its schedule, ``publish_after_*_ms`` how far into the tick each group of states was
        published, ``command_age_*_ms`` how long applied commands took from the API to their
        tick, ``phase_<name>_ms`` the mean time per tick spent in each phase,
        ``real_time_factor`` the sim seconds run per wall second (below the shard's speed
        when its ticks fall behind their schedule);
        ``control_malformed`` counts the control requests refused since the start because
        they did not follow the bus contract.
        """
        return {
            "shard": self.shard,
            "pid": os.getpid(),
            "robots": len(self.slots),
            "driven": sum(1 for slot in self.slots if slot.driven()),
            "heartbeat_at": time.time(),
            "ticks": self.tick,
            "control_malformed": self.control.malformed,
            **self.clock.window(self.tick),
        }

    def registry_entry(self, slot: RobotSlot) -> bytes:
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
            **slot.policy_fields(),
            **progress,
        )
