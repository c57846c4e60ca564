"""Recording off a control tick's critical path.

A `DeferredRecorder` queues an episode's writes instead of encoding them at once; the shard
carries them out in the time a tick leaves before the next one (`run_until`). Writes keep
their order, so the file is the same as if each had been written when it was queued.

Two bounds keep the queue honest when ticks leave no time: past ``max_pending`` writes the
oldest are carried out at once (a shard that is behind records in the tick, as without the
queue), and `flush` empties it before the episode's file is finished. Queued writes live in
memory only: a process killed mid-episode loses at most ``max_pending`` writes more than the
recorder's unflushed chunk, and recovery keeps the rest.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from sim_fleet.episode_stats import MotionTrace
from sim_fleet.frames import RobotFrame
from sim_fleet.recording.recorder import EpisodeRecorder, RecordedFile

# About 1.2 s of one robot's writes: 50 frames and 30 commands a second.
DEFAULT_MAX_PENDING = 100


class DeferredRecorder:
    """An `EpisodeRecorder` whose writes wait in a queue until `run_until` or `flush`.

    Args:
        recorder: the open episode file.
        motion: the episode's motion trace; each frame is appended when it is written.
        max_pending: queued writes past which the oldest are written at once.
    """

    def __init__(
        self,
        recorder: EpisodeRecorder,
        motion: MotionTrace | None = None,
        max_pending: int = DEFAULT_MAX_PENDING,
    ) -> None:
        self.recorder = recorder
        self.motion = motion
        self.max_pending = max_pending
        self._queue: deque[tuple[Callable[..., None], tuple[Any, ...]]] = deque()

    @property
    def episode_id(self) -> str:
        return self.recorder.episode_id

    @property
    def pending(self) -> int:
        """Writes queued and not yet carried out."""
        return len(self._queue)

    # ------------------------------------------------------------------ queued writes

    def write_frame(self, frame: RobotFrame) -> None:
        """Queue a frame; its arrays must not change afterwards (`World.frames` copies)."""
        self._put(self._frame, frame)

    def write_command(
        self,
        t_s: float,
        seq: int,
        session: str,
        arrival_time_s: float,
        payload: Mapping[str, Any],
    ) -> None:
        self._put(self.recorder.write_command, t_s, seq, session, arrival_time_s, payload)

    def write_event(self, t_s: float, kind: str, data: Mapping[str, Any]) -> None:
        # Refused now, where the caller can see it, not when the queue reaches it.
        self.recorder.check_event_kind(kind)
        self._put(self.recorder.write_event, t_s, kind, data)

    def write_image(self, t_s: float, camera_name: str, image: bytes, format: str) -> None:
        self._put(self.recorder.write_image, t_s, camera_name, image, format)

    def write_raw_image(self, t_s: float, camera_name: str, rgb: np.ndarray) -> None:
        self._put(self.recorder.write_raw_image, t_s, camera_name, rgb)

    # ------------------------------------------------------------------ carrying them out

    def run_until(self, deadline_s: float, clock: Callable[[], float] = time.perf_counter) -> int:
        """Carry out queued writes, oldest first, until the queue is empty or ``clock()``
        passes ``deadline_s``; returns how many were written."""
        queue, written = self._queue, 0
        while queue and clock() < deadline_s:
            write, args = queue.popleft()
            write(*args)
            written += 1
        return written

    def flush(self) -> None:
        """Carry out every queued write."""
        queue = self._queue
        while queue:
            write, args = queue.popleft()
            write(*args)

    def finish(self, outcome: str | None = None) -> RecordedFile:
        """`flush`, then finish the file (see `EpisodeRecorder.finish`)."""
        self.flush()
        return self.recorder.finish(outcome)

    def abort(self) -> None:
        """Drop the queue and delete the file."""
        self._queue.clear()
        self.recorder.abort()

    def _put(self, write: Callable[..., None], *args: Any) -> None:
        queue = self._queue
        queue.append((write, args))
        while len(queue) > self.max_pending:
            oldest, oldest_args = queue.popleft()
            oldest(*oldest_args)

    def _frame(self, frame: RobotFrame) -> None:
        self.recorder.write_frame(frame)
        if self.motion is not None:
            self.motion.append(frame.t_s, frame.ee_pos, frame.gripper)
