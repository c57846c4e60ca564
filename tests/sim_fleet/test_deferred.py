"""Queued recording: the file is the one direct writes make, and the queue stays bounded."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_fleet.episode_reader import read_episode
from sim_fleet.episode_stats import MotionTrace
from sim_fleet.recording.deferred import DeferredRecorder
from tests.sim_fleet.test_recorder import make_frame, open_recorder


def _write_episode(recorder: Any, frames: int) -> None:
    """The same writes to an EpisodeRecorder or a DeferredRecorder."""
    for k in range(frames):
        frame = make_frame(k)
        recorder.write_frame(frame)
        recorder.write_command(frame.t_s, k, "S1", 1.0, {"kind": "target", "seq": k})
        if k == frames // 2:
            recorder.write_event(frame.t_s, "subtask", {"name": "grasp"})


def test_queued_writes_make_the_same_episode_as_direct_writes(tmp_path: Path) -> None:
    direct = open_recorder(tmp_path, "direct")
    _write_episode(direct, 120)
    expected = read_episode(direct.finish("success").path)

    motion = MotionTrace()
    queued = DeferredRecorder(open_recorder(tmp_path, "queued"), motion, max_pending=10_000)
    _write_episode(queued, 120)
    assert queued.pending == 241, "nothing is written before the queue is run"
    assert len(motion) == 0
    got = read_episode(queued.finish("success").path)

    np.testing.assert_array_equal(got.t_s, expected.t_s)
    np.testing.assert_array_equal(got.ee_pos, expected.ee_pos)
    assert [c.seq for c in got.commands] == [c.seq for c in expected.commands]
    assert [(e.t_s, e.kind, e.data) for e in got.events] == [
        (e.t_s, e.kind, e.data) for e in expected.events
    ]
    assert len(motion) == 120, "the motion trace follows the written frames"


def test_run_until_stops_at_the_deadline_and_keeps_the_order(tmp_path: Path) -> None:
    queued = DeferredRecorder(open_recorder(tmp_path), max_pending=10_000)
    _write_episode(queued, 50)
    ticks = itertools.count()
    # A clock that passes the deadline after 7 reads: 7 writes fit.
    assert queued.run_until(7.0, clock=lambda: float(next(ticks))) == 7
    assert queued.pending == 101 - 7
    assert queued.run_until(float("inf")) == 94
    episode = read_episode(queued.finish().path)
    assert len(episode.t_s) == 50 and np.all(np.diff(episode.t_s) > 0)


def test_a_full_queue_writes_its_oldest_at_once(tmp_path: Path) -> None:
    motion = MotionTrace()
    queued = DeferredRecorder(open_recorder(tmp_path), motion, max_pending=20)
    for k in range(50):
        queued.write_frame(make_frame(k))
    assert queued.pending == 20
    assert len(motion) == 30, "the 30 oldest frames were written"
    queued.abort()


def test_an_unknown_event_kind_is_refused_when_queued(tmp_path: Path) -> None:
    queued = DeferredRecorder(open_recorder(tmp_path))
    with pytest.raises(ValueError, match="unknown event kind 'nope'"):
        queued.write_event(0.0, "nope", {})
    assert queued.pending == 0
    queued.abort()


def test_abort_drops_the_queue_and_the_file(tmp_path: Path) -> None:
    queued = DeferredRecorder(open_recorder(tmp_path))
    _write_episode(queued, 10)
    partial = queued.recorder.partial_path
    queued.abort()
    assert queued.pending == 0 and not partial.exists()
