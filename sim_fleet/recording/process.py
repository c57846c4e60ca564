"""Episode files written by a process of their own, off the shard's tick.

The shard's tick only hands its recording work (episodes opened, frames, commands, events,
images, finishes) to `RecorderProcess`, which sends the work of a few ticks to a child
process as one message (an open, a finish, an abort or an image at once); the child writes
the MCAP files with `EpisodeRecorder`, keeps each episode's motion trace and answers every
finish with the finished file. Frame encoding and compression never take the shard's CPU
or GIL, and the child runs at a lower CPU priority (``RECORDER_NICE``): recording is
throughput work, a tick is latency work. A command's JSON is the one thing encoded in the
shard: it costs what pickling the command's dict for the child costs there, and spares the
child unpickling that dict.

Order and durability are those of recording in the shard: writes reach the child in the
order they were made, and an episode's file is finished (fsync, rename) only after all of
them. A child that falls behind is sent work later, never less of it: the ticks waiting to
be sent are bounded (``MAX_BACKLOG_TICKS``), past which the shard's tick waits for it. If
the child dies the shard must stop (`RecorderDied`): the episodes in flight stay as
``.partial`` files, which the restarted shard recovers as after a crash of its own.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import multiprocessing as mp
import os
import queue
import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, fields
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from sim_fleet.episode_stats import MotionTrace
from sim_fleet.frames import FrameBatch
from sim_fleet.recording.recorder import (
    EpisodeRecorder,
    RecordedFile,
    check_event_kind,
    command_message,
)

log = logging.getLogger("dfactory.fleet")

# Niceness of the child: it yields the CPU to the shard, the API and Redis when they want it,
# and catches up in their idle time (it needs about a sixth of a core for 100 robots).
RECORDER_NICE = 10
# Ticks of work waiting to be sent to the child (5 s at 100 Hz) before a tick waits.
MAX_BACKLOG_TICKS = 500
# Writes ticks may hold back for a later hand-off (`RecorderProcess.send_tick`), and for how
# many ticks at most (50 ms at 100 Hz): each hand-off wakes the sender thread and the child,
# and a child woken less often does more work per wake-up, with its caches warm. The child's
# chunks hold far more than that in memory anyway (`EpisodeRecorder`'s chunk age).
_DEFERRABLE = frozenset({"frames", "commands", "command", "event"})
HANDOFF_EVERY_TICKS = 5
START_TIMEOUT_S = 60.0


class RecorderDied(RuntimeError):
    """The recorder process is gone; episodes in flight are left for recovery."""


@dataclass(frozen=True)
class FinishedEpisode:
    """What the child answers to a finish.

    Attributes:
        file: the durable episode file.
        motion: the episode's motion stats (`EpisodeStats.as_dict`), or None if they failed.
    """

    file: RecordedFile
    motion: dict[str, float] | None


class RecorderProcess:
    """The shard's side of the recorder process: queues a tick's work and sends it.

    Called from the shard's tick thread; the futures `RemoteEpisode.finish` returns resolve
    on the thread reading the child's answers.

    Args:
        episodes_dir: root of the episode store.
        joint_names: names of ``RobotFrame.qpos`` entries.
        object_names: names of ``RobotFrame.object_pos`` rows.
        nice: CPU niceness added to the child's.
    """

    def __init__(
        self,
        episodes_dir: Path,
        joint_names: Sequence[str],
        object_names: Sequence[str],
        nice: int = RECORDER_NICE,
    ) -> None:
        self.episodes_dir = Path(episodes_dir)
        self._args = (str(self.episodes_dir), list(joint_names), list(object_names), nice)
        self._ops: list[tuple[Any, ...]] = []
        self._held_ticks = 0  # ticks whose writes wait for a later hand-off
        self._outbox: queue.Queue[list[tuple[Any, ...]] | None] = queue.Queue(MAX_BACKLOG_TICKS)
        self._finishing: dict[str, Future[FinishedEpisode]] = {}
        self._lock = threading.Lock()
        self._process: Any = None
        self._dead: str | None = None
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Start the child and wait until it is ready to write."""
        ctx = mp.get_context("spawn")
        ops_in, ops_out = ctx.Pipe(duplex=False)
        replies_in, replies_out = ctx.Pipe(duplex=False)
        self._process = ctx.Process(
            target=_serve, args=(ops_in, replies_out, *self._args), name="recorder", daemon=True
        )
        self._process.start()
        ops_in.close()
        replies_out.close()
        if not replies_in.poll(START_TIMEOUT_S) or replies_in.recv() != ("ready",):
            self._process.kill()
            raise RecorderDied("the recorder process did not start")
        self._threads = [
            threading.Thread(target=self._send_loop, args=(ops_out,), name="recorder-send"),
            threading.Thread(target=self._reply_loop, args=(replies_in,), name="recorder-reply"),
        ]
        for thread in self._threads:
            thread.daemon = True
            thread.start()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else int(self._process.pid)

    @property
    def alive(self) -> bool:
        return self._dead is None

    def check(self) -> None:
        """Raises RecorderDied once the child is gone."""
        if self._dead is not None:
            raise RecorderDied(self._dead)

    def close(self, timeout_s: float = 30.0) -> None:
        """Send what is queued, let the child finish its work and stop it."""
        if self._process is None:
            return
        if self._dead is None:
            self.send_tick(flush=True)
        # None ends the sender, which may wait on the outbox even after the child died.
        self._outbox.put(None)
        for thread in self._threads:
            thread.join(timeout_s)
        self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        self._fail_waiting("the recorder process stopped")
        self._process = None

    # ------------------------------------------------------------------ the tick's work

    def open(
        self, episode_id: str, metadata: Mapping[str, Any], started_at: datetime.datetime
    ) -> RemoteEpisode:
        """Queue the creation of an episode file (see `EpisodeRecorder.open`)."""
        self._ops.append(("open", episode_id, dict(metadata), started_at))
        return RemoteEpisode(self, episode_id)

    def write_frames(self, episode_ids: Sequence[str], frames: FrameBatch) -> None:
        """Queue one frame per episode: row j of ``frames`` belongs to ``episode_ids[j]``."""
        if episode_ids:
            self._ops.append(("frames", list(episode_ids), frames))

    def send_tick(self, flush: bool = False) -> None:
        """Hand the work of this tick and the ones held before it to the sender; waits only
        while MAX_BACKLOG_TICKS are queued.

        Frames, commands and events are held for up to HANDOFF_EVERY_TICKS ticks and sent
        together: each hand-off wakes the sender and the child and costs a pickling of its
        own, and nobody waits for those writes. Anything else (an episode opened, finished
        or aborted, an image) goes at once, with what was held before it, in order.
        ``flush`` sends whatever is queued."""
        if not self._ops or self._dead is not None:
            self._ops = []
            return
        if (
            not flush
            and self._held_ticks < HANDOFF_EVERY_TICKS - 1
            and all(op[0] in _DEFERRABLE for op in self._ops)
        ):
            self._held_ticks += 1
            return
        self._held_ticks = 0
        ops, self._ops = self._ops, []
        while self._dead is None:
            with contextlib.suppress(queue.Full):
                self._outbox.put(ops, timeout=0.5)
                return

    def _queue(self, op: tuple[Any, ...]) -> None:
        self._ops.append(op)

    def _queue_command(self, episode_id: str, t_s: float, seq: int, message: bytes) -> None:
        # Commands in a row, of any episodes, travel as one list of plain tuples: the child
        # unpickles bytes, not the payloads' dicts, and takes one op for the lot.
        ops = self._ops
        if ops and ops[-1][0] == "commands":
            ops[-1][1].append((episode_id, t_s, seq, message))
        else:
            ops.append(("commands", [(episode_id, t_s, seq, message)]))

    def _finish(self, episode_id: str, outcome: str | None) -> Future[FinishedEpisode]:
        done: Future[FinishedEpisode] = Future()
        with self._lock:
            if self._dead is not None:
                done.set_exception(RecorderDied(self._dead))
                return done
            self._finishing[episode_id] = done
        self._ops.append(("finish", episode_id, outcome))
        return done

    # ------------------------------------------------------------------ threads

    def _send_loop(self, conn: Connection) -> None:
        try:
            while (ops := self._outbox.get()) is not None:
                conn.send(ops)
            conn.send(None)
        except OSError as exc:
            self._died(f"sending to the recorder process failed: {exc}")
        finally:
            conn.close()

    def _reply_loop(self, conn: Connection) -> None:
        try:
            while True:
                reply = conn.recv()
                kind, episode_id = reply[0], reply[1]
                with self._lock:
                    done = self._finishing.pop(episode_id, None) if kind != "error" else None
                if kind == "finished" and done is not None:
                    done.set_result(FinishedEpisode(reply[2], reply[3]))
                elif kind == "failed" and done is not None:
                    done.set_exception(RuntimeError(reply[2]))
                elif kind == "error":
                    log.error("recording episode %s failed: %s", episode_id, reply[2])
        except (EOFError, OSError):
            pass
        finally:
            conn.close()
            self._died("the recorder process exited")

    def _died(self, reason: str) -> None:
        with self._lock:
            if self._dead is None:
                self._dead = reason
        self._fail_waiting(reason)
        # Unblock a tick waiting on a full outbox.
        with contextlib.suppress(queue.Empty):
            while True:
                self._outbox.get_nowait()

    def _fail_waiting(self, reason: str) -> None:
        with self._lock:
            waiting, self._finishing = self._finishing, {}
        for done in waiting.values():
            if not done.done():
                done.set_exception(RecorderDied(reason))


class RemoteEpisode:
    """One episode's recorder as the shard sees it: every write is queued for the child.

    Same methods as `EpisodeRecorder`; `finish` returns a future of the finished file.
    """

    def __init__(self, recorder: RecorderProcess, episode_id: str) -> None:
        self._recorder = recorder
        self.episode_id = episode_id

    def write_command(
        self,
        t_s: float,
        seq: int,
        session: str,
        arrival_time_s: float,
        payload: Mapping[str, Any],
    ) -> None:
        """Queue a command (see `EpisodeRecorder.write_command`), encoded now: its JSON costs
        this process about what pickling the payload's dict for the child would."""
        try:
            message = command_message(t_s, seq, session, arrival_time_s, payload)
        except TypeError:  # not JSON: the child fails it and reports it, as any write
            self._recorder._queue(
                ("command", self.episode_id, t_s, seq, session, arrival_time_s, payload)
            )
            return
        self._recorder._queue_command(self.episode_id, t_s, seq, message)

    def write_event(self, t_s: float, kind: str, data: Mapping[str, Any]) -> None:
        check_event_kind(kind)  # now, where the caller sees it, not when the child gets it
        self._recorder._queue(("event", self.episode_id, t_s, kind, dict(data)))

    def write_image(self, t_s: float, camera_name: str, image: bytes, format: str) -> None:
        self._recorder._queue(("image", self.episode_id, t_s, camera_name, image, format))

    def write_raw_image(self, t_s: float, camera_name: str, rgb: np.ndarray) -> None:
        self._recorder._queue(("raw_image", self.episode_id, t_s, camera_name, rgb))

    def finish(self, outcome: str | None = None) -> Future[FinishedEpisode]:
        """Queue the finish; the future resolves once the file is durable."""
        return self._recorder._finish(self.episode_id, outcome)

    def abort(self) -> None:
        """Queue discarding the episode: its partial file is deleted."""
        self._recorder._queue(("abort", self.episode_id))


# ---------------------------------------------------------------------- the child


def _serve(
    ops: Connection,
    replies: Connection,
    episodes_dir: str,
    joint_names: list[str],
    object_names: list[str],
    nice: int,
) -> None:
    """The child's loop: carry out each tick's work in order until told to stop."""
    with contextlib.suppress(OSError):
        os.nice(nice)
    writer = _EpisodeWriter(Path(episodes_dir), joint_names, object_names, replies)
    replies.send(("ready",))
    try:
        while (batch := ops.recv()) is not None:
            for op in batch:
                writer.apply(op)
    except EOFError:
        pass  # the shard is gone: open episodes stay partial, for recovery


class _EpisodeWriter:
    """The child's open episodes and how each kind of work is carried out."""

    def __init__(
        self, root: Path, joint_names: list[str], object_names: list[str], replies: Connection
    ) -> None:
        self.root, self.replies = root, replies
        self.joint_names, self.object_names = joint_names, object_names
        self.episodes: dict[str, tuple[EpisodeRecorder, MotionTrace]] = {}

    def apply(self, op: tuple[Any, ...]) -> None:
        kind, key = op[0], op[1]
        if kind == "commands":
            self._commands(key)
            return
        try:
            if kind == "frames":
                self._frames(key, op[2])
            elif kind == "open":
                recorder = EpisodeRecorder.open(
                    self.root, key, op[2], self.joint_names, self.object_names, op[3]
                )
                self.episodes[key] = (recorder, MotionTrace())
            elif kind == "finish":
                self._finish(key, op[2])
            elif key not in self.episodes:
                return  # its open failed, and that was reported
            elif kind == "command":
                self.episodes[key][0].write_command(*op[2:])
            elif kind == "event":
                self.episodes[key][0].write_event(*op[2:])
            elif kind == "image":
                self.episodes[key][0].write_image(*op[2:])
            elif kind == "raw_image":
                self.episodes[key][0].write_raw_image(*op[2:])
            elif kind == "abort":
                self.episodes.pop(key)[0].abort()
        except Exception as exc:  # one episode's failure must not stop the others
            log.exception("recording %s for episode %s failed", kind, key)
            self.replies.send(("error", key if isinstance(key, str) else "?", str(exc)))

    def _commands(self, rows: list[tuple[str, float, int, bytes]]) -> None:
        """Encoded commands (`RecorderProcess._queue_command`), each written in turn."""
        episodes = self.episodes
        for episode_id, t_s, seq, message in rows:
            entry = episodes.get(episode_id)
            if entry is None:
                continue  # its open failed, and that was reported
            try:
                entry[0].write_command_message(t_s, seq, message)
            except Exception as exc:  # one episode's failure must not stop the others
                log.exception("recording command for episode %s failed", episode_id)
                self.replies.send(("error", episode_id, str(exc)))

    def _frames(self, episode_ids: list[str], frames: FrameBatch) -> None:
        """One frame per episode, all encoded at once (`EpisodeRecorder.write_frames`); one
        at a time, so that each episode's failure is its own, if the batch is refused."""
        entries = [self.episodes.get(episode_id) for episode_id in episode_ids]
        known = [row for row, entry in enumerate(entries) if entry is not None]
        if len(known) < len(entries):  # an episode whose open failed
            index = np.asarray(known, dtype=np.intp)
            frames = FrameBatch(*(getattr(frames, f.name)[index] for f in fields(FrameBatch)))
            episode_ids = [episode_ids[row] for row in known]
        open_entries = [entry for entry in entries if entry is not None]
        try:
            failed = EpisodeRecorder.write_frames([entry[0] for entry in open_entries], frames)
        except Exception:
            self._frames_one_by_one(episode_ids, frames)
            return
        motion = MotionTrace.batch_rows(frames.t_s, frames.ee_pos, frames.gripper)
        size = MotionTrace.ROW_BYTES
        for row, entry in enumerate(open_entries):
            exc = failed.get(row)
            if exc is None:
                entry[1].append_row(motion[row * size : (row + 1) * size])
            else:
                log.error("recording a frame of episode %s failed", episode_ids[row], exc_info=exc)
                self.replies.send(("error", episode_ids[row], str(exc)))

    def _frames_one_by_one(self, episode_ids: list[str], frames: FrameBatch) -> None:
        for row, episode_id in enumerate(episode_ids):
            entry = self.episodes.get(episode_id)
            if entry is None:
                continue
            frame = frames.frame(row)
            try:
                entry[0].write_frame(frame)
            except Exception as exc:
                log.exception("recording a frame of episode %s failed", episode_id)
                self.replies.send(("error", episode_id, str(exc)))
                continue
            entry[1].append(frame.t_s, frame.ee_pos, frame.gripper)

    def _finish(self, episode_id: str, outcome: str | None) -> None:
        entry = self.episodes.pop(episode_id, None)
        if entry is None:
            self.replies.send(
                (
                    "failed",
                    episode_id,
                    "no open file for this episode: its open failed, or it was aborted",
                )
            )
            return
        recorder, motion = entry
        try:
            recorded = recorder.finish(outcome)
        except Exception as exc:  # the file stays .partial and is recovered on restart
            log.exception("finishing episode %s failed", episode_id)
            self.replies.send(("failed", episode_id, f"finish failed: {exc}"))
            return
        try:
            stats: dict[str, float] | None = motion.summary().as_dict()
        except Exception:
            log.exception("motion summary of %s failed", episode_id)
            stats = None
        self.replies.send(("finished", episode_id, recorded, stats))
