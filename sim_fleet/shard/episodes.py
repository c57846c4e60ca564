"""The episode lifecycle of a shard's robots: start, record, detect, finish and announce.

Episode files are finished (fsync, rename) on the shard's finisher thread so the disk never
stalls the clock; ``episode_finished`` is emitted once the file is durable, first written
next to it (`outbox.write_pending_event`) so that neither a Redis outage nor a shard crash
loses it.

A robot in ``policy`` mode runs its episodes by itself: each starts in state ``hold`` until
the policy runner's first command (then ``policy``), ends on detected success or when its
driven time passes the task's budget (a failure), and the next one starts at once on a new
layout. A policy robot whose runner has gone silent for `PILOT_SILENCE_S` holds where it
is; time held does not count against the budget.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import time
import uuid
from pathlib import Path

import numpy as np
import redis

from sim_fleet import bus, contract
from sim_fleet.frames import RobotFrame
from sim_fleet.robot.commands import RobotCommand
from sim_fleet.shard.host import ShardHost
from sim_fleet.shard.outbox import emit, write_pending_event
from sim_fleet.shard.rates import MODEL_VERSION, PILOT_SILENCE_S, PROGRESS_EVERY
from sim_fleet.shard.slot import RobotSlot
from sim_fleet.tasks.base import TaskProgress, update_progresses
from sim_fleet.tasks.needs_help import HelpDetector
from sim_fleet.tasks.registry import get_task

log = logging.getLogger("dfactory.fleet")


def policy_budget_s(task: str) -> float:
    """How long the policy may drive one episode of ``task`` in [s]: what a bot tutor allows
    an operator of average pace (the evaluation rollout's budget too)."""
    return get_task(task).time_limit_s()


def _code_version() -> str:
    from importlib.metadata import version

    return version("dfactory")


class Episodes:
    """Starts, records and finishes the episodes of one shard's robots."""

    def __init__(self, shard: ShardHost) -> None:
        self.shard = shard
        self.world = shard.world
        # How long a finished episode's event is retried before it waits for a restart [s].
        self.emit_retry_s = 60.0

    def start(self, slot: RobotSlot, episode_id: str, writes: redis.Redis) -> None:
        """Open the episode's file and emit ``episode_started`` through ``writes``."""
        shard = self.shard
        if slot.task is None:
            raise ValueError("start_episode before a task was assigned")
        self.world.reset(slot.index, slot.task, slot.seed)
        started_at = datetime.datetime.now(datetime.UTC)
        metadata = {
            "robot": slot.robot_id,
            "shard": str(shard.shard),
            "task": slot.task,
            "seed": str(slot.seed),
            "tutor": "" if slot.tutor_id is None else str(slot.tutor_id),
            "mode": slot.mode,
            "session": slot.session or "",
            "model_version": MODEL_VERSION,
            "code_version": _code_version(),
            **slot.policy_fields(),
        }
        # The file is created by the recorder process, as are all its writes.
        slot.recorder = shard.recorder.open(episode_id, metadata, started_at)
        slot.episode_id, slot.supervised = episode_id, False
        slot.progress = TaskProgress(get_task(slot.task), self.world.object_names)
        slot.markers = []
        slot.episode_started_tick = shard.tick
        slot.hand = [None, None]
        slot.last_seq = -1
        if slot.index in shard.cameras.requests:
            shard.cameras.requests[slot.index].next_due_s = 0.0  # sim time restarts at reset
        # A policy episode holds until its runner's first command.
        slot.state = "hold" if slot.mode == "policy" else "teleop"
        slot.driven_s, slot.last_command_tick = 0.0, shard.tick
        slot.recorder.write_event(0.0, "mode", {"mode": slot.mode, "state": slot.state})
        policy = slot.policy_fields()
        event = contract.EpisodeStarted(
            episode_id=episode_id,
            robot_id=slot.robot_id,
            task=slot.task,
            tutor_id=slot.tutor_id,
            session=slot.session,
            mode="policy" if slot.mode == "policy" else "teleop",
            seed=slot.seed,
            started_at=started_at.timestamp(),
            policy_id=policy.get("policy_id"),
            policy_version=policy.get("policy_version"),
        )
        emit(writes, event)

    def end_if_recording(
        self, slot: RobotSlot, outcome: contract.Outcome, reason: str, writes: redis.Redis
    ) -> None:
        if slot.recorder is not None:
            self.finish(slot, outcome, reason, writes)

    def finish(
        self,
        slot: RobotSlot,
        outcome: contract.Outcome,
        reason: str | None,
        writes: redis.Redis,
    ) -> None:
        """End the episode: a discarded one at once (its event through ``writes``), a kept
        one once its file is durable, on the finisher thread."""
        recorder, episode_id = slot.recorder, slot.episode_id
        assert recorder is not None and episode_id is not None
        progress = slot.progress
        policy = slot.policy_fields()
        finished = contract.EpisodeFinished(
            episode_id=episode_id,
            robot_id=slot.robot_id,
            task=slot.task,
            seed=slot.seed,
            tutor_id=slot.tutor_id,
            session=slot.session,
            mode="supervised"
            if slot.supervised and slot.mode == "policy"
            else ("policy" if slot.mode == "policy" else "teleop"),
            policy_id=policy.get("policy_id"),
            policy_version=policy.get("policy_version"),
            outcome=outcome,
            reason=reason,
            success_detected=bool(progress.success) if progress else False,
            subtasks_detected=[
                contract.DetectedSubtask(name=n, t_s=t)
                for n, t in (progress.completed if progress else [])
            ],
            subtask_markers=[
                contract.TutorMarker(name=m["name"], t_s=m["t_s"], index=m["index"])
                for m in slot.markers
                if m["source"] == "tutor"
            ],
            ended_at=time.time(),
        )
        slot.recorder, slot.episode_id, slot.progress = None, None, None
        if outcome == "discard":
            recorder.abort()
            emit(writes, finished)
            return
        finishing = recorder.finish(outcome)  # after every write of the episode
        client = self.shard.client

        def finish() -> None:
            try:
                done = finishing.result()
            except Exception as exc:  # the file stays .partial and is recovered on restart
                log.error("finishing episode %s failed: %s", episode_id, exc)
                with contextlib.suppress(redis.RedisError):
                    fault = contract.Fault(
                        robot_id=finished.robot_id, reason=f"finish failed: {exc}", at=time.time()
                    )
                    emit(client, fault)
                return
            recorded = done.file
            event = finished.model_copy(
                update={
                    "file_path": f"episodes/{recorded.relpath}",
                    "bytes": recorded.bytes,
                    "sha256": recorded.sha256,
                    "frame_count": recorded.frame_count,
                    "duration_s": recorded.duration_s,
                    "motion": done.motion,
                }
            )
            self.announce_finished(recorded.path, event)

        self.shard._finisher.submit(finish)

    def announce_finished(self, path: Path, event: contract.EpisodeFinished) -> None:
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
                emit(self.shard.client, event)
            except (redis.ConnectionError, redis.TimeoutError, OSError):
                if time.monotonic() + delay > deadline:
                    log.error("episode %s stays pending in %s", event.episode_id, pending)
                    return
                time.sleep(delay)
                delay = min(2 * delay, 2.0)
                continue
            pending.unlink(missing_ok=True)
            return

    def record(self, finite: np.ndarray) -> None:
        """A frame of every robot in an episode, sent to the recorder as one batch."""
        shard = self.shard
        rows: list[int] = []
        episode_ids: list[str] = []
        for slot in shard.slots:
            if slot.recorder is None:
                continue
            if slot.episode_started_tick == shard.tick:
                continue  # the state predates the control phase that reset this robot
            if not finite[slot.index]:
                self.finish(slot, "failure", "physics diverged", shard.client)
                shard.reset(slot, slot.task, shard.new_seed())
                shard.emit_fault(slot.robot_id, "physics diverged", state=slot.state)
                continue
            rows.append(slot.index)
            episode_ids.append(slot.recorder.episode_id)
        if rows:
            shard.recorder.write_frames(episode_ids, self.world.frame_batch(rows))

    def update_progress(self, finite: np.ndarray) -> None:
        """Subtask and success checks, at 10 Hz: 0.1 s resolution for a fifth of the cost.

        A fifth of the robots each tick, not all of them every fifth tick: the same work,
        without a long tick every 0.1 s.
        """
        shard = self.shard
        phase = (shard.tick // shard.record_every) % PROGRESS_EVERY
        checked: list[RobotSlot] = []
        progresses: list[TaskProgress] = []
        for slot in shard.slots[phase::PROGRESS_EVERY]:
            if slot.recorder is None or slot.progress is None:
                continue
            if not finite[slot.index]:
                continue  # `record` ends the episode
            checked.append(slot)
            progresses.append(slot.progress)
        if not checked:
            return
        # One copy of the robots' state, checked per task in a few numpy calls; a policy
        # robot's detector may keep its row.
        frames = self.world.frame_batch([slot.index for slot in checked])
        newly = update_progresses(progresses, frames)
        times_s = frames.t_s.tolist()
        for j, slot in enumerate(checked):
            recorder, t_s = slot.recorder, times_s[j]
            assert recorder is not None
            for name in newly[j]:
                recorder.write_event(t_s, "subtask", {"name": name, "source": "sim", "t_s": t_s})
            if slot.state == "policy":  # the policy drives (not held, not taken over)
                self._detect_help(slot, frames.frame(j))

    def _detect_help(self, slot: RobotSlot, frame: RobotFrame) -> None:
        """Feed a policy robot's needs-help detector; its one alarm per episode goes out as
        ``needs_help`` on ``fleet:events`` (`sim_fleet.tasks.needs_help`)."""
        progress, episode_id = slot.progress, slot.episode_id
        assert progress is not None and episode_id is not None
        if slot.help is None or slot.help[0] != episode_id:
            detector = HelpDetector(
                progress.task, self.world.object_names, self.shard.help_config, self.world.config
            )
            slot.help = (episode_id, detector)
        alarm = slot.help[1].update(frame, progress, slot.policy_uncertainty)
        if alarm is not None:
            event = contract.NeedsHelp(
                robot_id=slot.robot_id,
                episode_id=episode_id,
                task=slot.task,
                reason=alarm.reason,
                detail=alarm.detail,
                urgency=alarm.urgency,
                t_s=alarm.t_s,
                at=time.time(),
            )
            emit(self.shard.client, event)

    def run_policy_episodes(self) -> None:
        """On a frame tick: the policy robots' episode loop (see the module docstring)."""
        shard, client = self.shard, self.shard.client
        frame_s = shard.record_every * shard.period_s
        silence_ticks = PILOT_SILENCE_S / shard.period_s
        for slot in shard.slots:
            if slot.mode != "policy" or slot.session is None or slot.task is None:
                continue
            if slot.policy_session is not None:
                continue  # a supervisor drives it: no budget, no silence hold, no auto end
            if slot.recorder is None:
                if slot.state == "idle":  # after a reset (fault, diverged physics, stop)
                    self.start(slot, uuid.uuid4().hex, client)
                continue
            if slot.state == "policy":
                slot.driven_s += frame_s
                if shard.tick - slot.last_command_tick > silence_ticks:
                    frame = self.world.frame(slot.index)
                    self.world.apply_command(
                        slot.index, RobotCommand(pos=frame.ee_pos, quat=frame.ee_quat)
                    )
                    slot.state = "hold"
            progress = slot.progress
            outcome: contract.Outcome
            if progress is not None and progress.success:
                outcome, reason = "success", "success"
            elif slot.driven_s >= policy_budget_s(slot.task):
                outcome, reason = "failure", "time budget"
            else:
                continue
            self.finish(slot, outcome, reason, client)
            shard.reset(slot, slot.task, shard.new_seed())
            self.start(slot, uuid.uuid4().hex, client)
            client.hset(bus.ROBOTS_KEY, slot.robot_id, shard.registry_entry(slot))
