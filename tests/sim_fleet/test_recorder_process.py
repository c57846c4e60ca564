"""The recorder process: the files it writes are the ones direct writes make, in order."""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sim_fleet.episode_reader import read_episode
from sim_fleet.episode_stats import summarize_motion
from sim_fleet.frames import FrameBatch, RobotFrame
from sim_fleet.recording.process import HANDOFF_EVERY_TICKS, RecorderDied, RecorderProcess
from tests.sim_fleet.test_recorder import (
    JOINT_NAMES,
    METADATA,
    OBJECT_NAMES,
    STARTED_AT,
    make_frame,
    open_recorder,
)


@pytest.fixture()
def recorder(tmp_path: Path) -> Iterator[RecorderProcess]:
    process = RecorderProcess(tmp_path, JOINT_NAMES, OBJECT_NAMES)
    process.start()
    yield process
    process.close()


def _batch(frames: list[RobotFrame]) -> FrameBatch:
    fields = [f.name for f in dataclasses.fields(RobotFrame)]
    return FrameBatch(*(np.stack([np.asarray(getattr(f, n)) for f in frames]) for n in fields))


def test_the_process_writes_the_episode_direct_writes_make(
    recorder: RecorderProcess, tmp_path: Path
) -> None:
    direct = open_recorder(tmp_path / "direct", "ep-direct")
    remote = recorder.open("ep-remote", METADATA, STARTED_AT)
    for k in range(120):
        frame = make_frame(k)
        direct.write_frame(frame)
        direct.write_command(frame.t_s, k, "S1", 1.0, {"kind": "target", "seq": k})
        # One tick: the frame as a batch of one, then the command, as the shard sends them.
        recorder.write_frames(["ep-remote"], _batch([frame]))
        remote.write_command(frame.t_s, k, "S1", 1.0, {"kind": "target", "seq": k})
        if k == 60:
            direct.write_event(frame.t_s, "subtask", {"name": "grasp"})
            remote.write_event(frame.t_s, "subtask", {"name": "grasp"})
        recorder.send_tick()
    expected = read_episode(direct.finish("success").path)
    finishing = remote.finish("success")
    recorder.send_tick()
    finished = finishing.result(timeout=30)
    got = read_episode(finished.file.path)
    np.testing.assert_array_equal(got.t_s, expected.t_s)
    np.testing.assert_array_equal(got.ee_pos, expected.ee_pos)
    assert [c.seq for c in got.commands] == [c.seq for c in expected.commands]
    assert [(e.t_s, e.kind, e.data) for e in got.events] == [
        (e.t_s, e.kind, e.data) for e in expected.events
    ]
    stats = summarize_motion(got.t_s, got.ee_pos, got.gripper).as_dict()
    assert finished.motion is not None
    assert finished.motion["path_length_m"] == pytest.approx(stats["path_length_m"], rel=1e-3)


def test_a_batch_carries_each_row_to_its_own_episode(
    recorder: RecorderProcess, tmp_path: Path
) -> None:
    episodes = [recorder.open(f"ep-{n}", METADATA, STARTED_AT) for n in range(3)]
    for k in range(20):
        frames = [make_frame(k + 1000 * n) for n in range(3)]
        recorder.write_frames(["ep-2", "ep-0", "ep-1"], _batch([frames[2], frames[0], frames[1]]))
        recorder.send_tick()
    finishing = [episode.finish("success") for episode in episodes]
    recorder.send_tick()
    for n, done in enumerate(finishing):
        got = read_episode(done.result(timeout=30).file.path)
        expected = [make_frame(k + 1000 * n).ee_pos for k in range(20)]
        np.testing.assert_allclose(got.ee_pos, np.stack(expected), atol=1e-6)


def test_an_unknown_event_kind_is_refused_at_once(recorder: RecorderProcess) -> None:
    remote = recorder.open("ep-1", METADATA, STARTED_AT)
    with pytest.raises(ValueError, match="unknown event kind 'nope'"):
        remote.write_event(0.0, "nope", {})
    recorder.write_frames(["ep-1"], _batch([make_frame(0)]))
    finishing = remote.finish("success")
    recorder.send_tick()
    got = read_episode(finishing.result(timeout=30).file.path)
    assert len(got.t_s) == 1 and [e.kind for e in got.events] == ["outcome"]


def test_abort_deletes_the_partial_file(recorder: RecorderProcess, tmp_path: Path) -> None:
    remote = recorder.open("ep-1", METADATA, STARTED_AT)
    recorder.write_frames(["ep-1"], _batch([make_frame(0)]))
    recorder.send_tick()
    deadline = time.monotonic() + 10.0
    while not list(tmp_path.rglob("*.partial")):
        assert time.monotonic() < deadline, "the child never created the file"
        time.sleep(0.02)
    remote.abort()
    finishing = remote.finish("success")
    recorder.send_tick()
    with pytest.raises(RuntimeError, match="no open file for this episode"):
        finishing.result(timeout=30)
    assert not list(tmp_path.rglob("*.partial")) and not list(tmp_path.rglob("*.mcap"))


def test_a_killed_recorder_fails_its_episodes_and_closes_at_once(
    recorder: RecorderProcess, tmp_path: Path
) -> None:
    remote = recorder.open("ep-1", METADATA, STARTED_AT)
    recorder.write_frames(["ep-1"], _batch([make_frame(0)]))
    recorder.send_tick()
    deadline = time.monotonic() + 10
    while not list(tmp_path.rglob("*.partial")) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert recorder.pid is not None
    os.kill(recorder.pid, signal.SIGKILL)
    while recorder.alive and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(RecorderDied):
        recorder.check()
    with pytest.raises(RecorderDied):
        remote.finish("success").result(timeout=1)
    # The shard stops (and its supervisor restarts it) without waiting on the dead child.
    started = time.monotonic()
    recorder.close()
    assert time.monotonic() - started < 5.0
    assert list(tmp_path.rglob("*.partial")), "the partial file stays for recovery"


def test_frames_travel_every_few_ticks_and_a_finish_goes_at_once(
    recorder: RecorderProcess,
) -> None:
    remote = recorder.open("ep-1", METADATA, STARTED_AT)
    recorder.send_tick()  # an open goes at once
    assert recorder._ops == []
    for k in range(HANDOFF_EVERY_TICKS - 1):
        recorder.write_frames(["ep-1"], _batch([make_frame(k)]))
        remote.write_command(k * 0.01, k, "S1", 1.0, {"kind": "target", "seq": k})
        recorder.send_tick()
    # Held for a later hand-off: frames and commands, in the order they were written.
    assert [op[0] for op in recorder._ops] == ["frames", "commands"] * (HANDOFF_EVERY_TICKS - 1)
    recorder.write_frames(["ep-1"], _batch([make_frame(HANDOFF_EVERY_TICKS - 1)]))
    recorder.send_tick()
    assert recorder._ops == [], "the last tick of the cadence hands everything over"
    recorder.write_frames(["ep-1"], _batch([make_frame(HANDOFF_EVERY_TICKS)]))
    recorder.send_tick()
    assert len(recorder._ops) == 1
    finishing = remote.finish("success")
    recorder.send_tick()
    assert recorder._ops == [], "a finish does not wait for the cadence"
    got = read_episode(finishing.result(timeout=30).file.path)
    assert len(got.t_s) == HANDOFF_EVERY_TICKS + 1
    assert [c.seq for c in got.commands] == list(range(HANDOFF_EVERY_TICKS - 1))
