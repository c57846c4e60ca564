"""A frame tick recorded as one batch writes the files that one frame at a time writes."""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sim_fleet.episode_stats import MotionTrace
from sim_fleet.frames import FrameBatch, RobotFrame
from sim_fleet.recording import EpisodeRecorder, RecordingError
from sim_fleet.recording import recorder as recorder_module
from sim_fleet.recording.frame_codec import FrameCodec
from sim_fleet.recording.process import _EpisodeWriter
from tests.sim_fleet.test_recorder import JOINT_NAMES, METADATA, OBJECT_NAMES, make_frame

# Start times whose sub-second parts give timestamps of every nanos length (1 to 5 bytes).
STARTS = [
    dt.datetime(2025, 3, 4, 5, 6, 7, tzinfo=dt.UTC),
    dt.datetime(2025, 3, 4, 5, 6, 7, 1, tzinfo=dt.UTC),
    dt.datetime(2025, 3, 4, 5, 6, 7, 900, tzinfo=dt.UTC),
    dt.datetime(2025, 3, 4, 5, 6, 7, 123_457, tzinfo=dt.UTC),
    dt.datetime(2025, 3, 4, 5, 6, 7, 999_999, tzinfo=dt.UTC),
]


class _FixedClock(dt.datetime):
    @classmethod
    def now(cls, tz: dt.tzinfo | None = None) -> _FixedClock:
        return cls(2025, 3, 4, 6, 0, 0, tzinfo=tz)


@pytest.fixture(autouse=True)
def fixed_end_time(monkeypatch: pytest.MonkeyPatch) -> None:
    """`finish` stamps the wall clock into the file; fixed, two runs write the same bytes."""
    monkeypatch.setattr(recorder_module, "dt", SimpleNamespace(datetime=_FixedClock, UTC=dt.UTC))


def _batch(frames: list[RobotFrame]) -> FrameBatch:
    names = [f.name for f in dataclasses.fields(RobotFrame)]
    return FrameBatch(*(np.stack([np.asarray(getattr(f, n)) for f in frames]) for n in names))


def _frame(n: int, k: int) -> RobotFrame:
    frame = make_frame(k + 1000 * n)
    frame.t_s = k / 50.0  # every episode at its own start, on the same 50 Hz grid
    return frame


def _record(root: Path, batched: bool, ticks: int = 400) -> list[bytes]:
    recorders = [
        EpisodeRecorder.open(
            root, f"ep-{n}", METADATA, JOINT_NAMES, OBJECT_NAMES, start, chunk_size=1 << 16
        )
        for n, start in enumerate(STARTS)
    ]
    for k in range(ticks):
        order = [(n + k) % len(recorders) for n in range(len(recorders))]  # rows move about
        frames = [_frame(n, k) for n in order]
        if batched:
            failed = EpisodeRecorder.write_frames([recorders[n] for n in order], _batch(frames))
            assert failed == {}
        else:
            for n, frame in zip(order, frames, strict=True):
                recorders[n].write_frame(frame)
        for n in order[: k % 3]:
            recorders[n].write_command(k / 50.0, k, "S1", 1.0, {"kind": "target", "seq": k})
        if k == 200:
            recorders[1].write_event(k / 50.0, "subtask", {"name": "grasp"})
    return [r.finish("success").path.read_bytes() for r in recorders]


def test_a_batch_writes_the_bytes_of_frames_written_one_at_a_time(tmp_path: Path) -> None:
    one_by_one = _record(tmp_path / "one", batched=False)
    batched = _record(tmp_path / "batch", batched=True)
    assert [len(f) for f in batched] == [len(f) for f in one_by_one]
    assert batched == one_by_one


def test_encode_batch_gives_each_frame_its_encode_bytes() -> None:
    codec = FrameCodec(JOINT_NAMES, OBJECT_NAMES)
    frames = [make_frame(k) for k in range(12)]
    # From 0 to the largest int64: every seconds and nanos varint length.
    log_times = [0, 1, 127, 128, 16_383, 16_384, 999_999_999, 10**9, 2**35, 10**15 + 3,
                 1_741_064_767_123_456_789, 2**63 - 1]  # fmt: skip
    prefixes = (b"A", b"BC", b"")
    got: dict[int, bytes] = {}
    for group in codec.encode_batch(_batch(frames), np.array(log_times), prefixes):
        for row, message in zip(group.rows.tolist(), group.messages, strict=True):
            tf_at, joints_at, arm_at = group.starts
            assert bytes(message[tf_at : tf_at + 1]) == b"A"
            assert bytes(message[joints_at : joints_at + 2]) == b"BC"
            tf = bytes(message[tf_at + 1 : tf_at + 1 + group.sizes[0]])
            joints = bytes(message[joints_at + 2 : joints_at + 2 + group.sizes[1]])
            arm = bytes(message[arm_at : arm_at + group.sizes[2]])
            got[row] = tf + b"|" + joints + b"|" + arm
    for row, (frame, log_time) in enumerate(zip(frames, log_times, strict=True)):
        assert got[row] == b"|".join(codec.encode(frame, log_time))


def test_a_batch_that_does_not_fit_writes_nothing(tmp_path: Path) -> None:
    first, second = (
        EpisodeRecorder.open(tmp_path, f"ep-{n}", METADATA, JOINT_NAMES, OBJECT_NAMES, STARTS[0])
        for n in range(2)
    )
    frame = make_frame(0)
    with pytest.raises(ValueError, match="one row per recorder"):
        EpisodeRecorder.write_frames([first, first], _batch([frame, frame]))
    with pytest.raises(ValueError, match="one row per recorder"):
        EpisodeRecorder.write_frames([first], _batch([frame, frame]))
    short = dataclasses.replace(frame, qpos=frame.qpos[:-1], qvel=frame.qvel[:-1])
    with pytest.raises(ValueError, match="expected"):
        EpisodeRecorder.write_frames([first, second], _batch([short, short]))
    second.abort()
    with pytest.raises(RecordingError):
        EpisodeRecorder.write_frames([first, second], _batch([frame, frame]))
    assert first.frame_count == 0
    assert first.finish().frame_count == 0


class _Replies:
    def __init__(self) -> None:
        self.sent: list[tuple[object, ...]] = []

    def send(self, message: tuple[object, ...]) -> None:
        self.sent.append(message)


def test_the_child_records_a_batch_and_its_motion_as_one_frame_at_a_time(tmp_path: Path) -> None:
    replies = _Replies()
    writer = _EpisodeWriter(tmp_path, JOINT_NAMES, OBJECT_NAMES, replies)  # type: ignore[arg-type]
    for n in range(3):
        writer.apply(("open", f"ep-{n}", METADATA, STARTS[n]))
    traces = [MotionTrace() for _ in range(3)]
    for k in range(30):
        frames = [_frame(n, k) for n in range(3)]
        # "ep-x" was never opened (its open failed): its row is skipped.
        ids = ["ep-2", "ep-x", "ep-0", "ep-1"]
        writer.apply(("frames", ids, _batch([frames[2], frames[0], frames[0], frames[1]])))
        for n, frame in enumerate(frames):
            traces[n].append(frame.t_s, frame.ee_pos, frame.gripper)
    for n in range(3):
        assert writer.episodes[f"ep-{n}"][0].frame_count == 30
        assert writer.episodes[f"ep-{n}"][1].summary() == traces[n].summary()
    for n in range(3):
        writer.apply(("finish", f"ep-{n}", "success"))
    assert [m[0] for m in replies.sent] == ["finished"] * 3
