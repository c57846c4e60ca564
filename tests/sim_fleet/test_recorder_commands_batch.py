"""Commands sent to the recorder process as one batch per tick write the files that
`EpisodeRecorder.write_command`, one command at a time, writes."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from sim_fleet.recording import EpisodeRecorder
from sim_fleet.recording import recorder as recorder_module
from sim_fleet.recording.process import RecorderProcess, _EpisodeWriter
from tests.sim_fleet.test_recorder import JOINT_NAMES, METADATA, OBJECT_NAMES, make_frame

# fixed_end_time: autouse, a fixed clock for `finish`, so that two runs write the same bytes.
from tests.sim_fleet.test_recorder_batch import STARTS, _batch, fixed_end_time  # noqa: F401


class _Replies:
    def __init__(self) -> None:
        self.sent: list[tuple[Any, ...]] = []

    def send(self, message: tuple[Any, ...]) -> None:
        self.sent.append(message)


def _payload(n: int, k: int) -> dict[str, Any]:
    payload: dict[str, Any] = {
        "seq": k,
        "kind": "target",
        "pos": [[0.45 + 0.001 * k, 0.25, 1.0], [0.45, -0.25, 1.0 + n * 1e-4]],
        "gripper": [0.5, 1.0],
    }
    if k % 5 == 0:
        payload["quat"] = np.array([1.0, 0.0, 0.0, 0.0]) * (1 + k)  # numpy, as a policy sends
    return payload


def _send(process: RecorderProcess, writer: _EpisodeWriter) -> None:
    """What the sender thread and the child do with a tick: pickle, unpickle, apply."""
    while not process._outbox.empty():
        batch = process._outbox.get_nowait()
        assert batch is not None
        for op in pickle.loads(pickle.dumps(batch)):
            writer.apply(op)


def _script(ticks: int) -> list[list[tuple[int, float, int, dict[str, Any]]]]:
    """Per tick, the commands (episode, t_s, seq, payload): 0 to 4 of them, in any order,
    some episodes twice in a tick, at times between and on the frames' ones."""
    script = []
    for k in range(ticks):
        rows = [(n, (k + 0.5 * (n % 2)) / 50.0, 10 * k + n, _payload(n, k)) for n in range(5)]
        script.append([rows[(k + j) % 5] for j in range(k % 5)] + rows[: k % 2])
    return script


def _direct(root: Path, ticks: int) -> list[bytes]:
    recorders = [
        EpisodeRecorder.open(
            root, f"ep-{n}", METADATA, JOINT_NAMES, OBJECT_NAMES, start, chunk_size=1 << 14
        )
        for n, start in enumerate(STARTS)
    ]
    for k, commands in enumerate(_script(ticks)):
        for n, t_s, seq, payload in commands:
            recorders[n].write_command(t_s, seq, f"S{n}", t_s - 0.004, payload)
        if k == 30:
            recorders[2].write_event(k / 50.0, "subtask", {"name": "grasp"})
        if k % 2 == 0:
            for recorder in recorders:
                frame = make_frame(k)
                recorder.write_frame(frame)
    return [r.finish("success").path.read_bytes() for r in recorders]


def _through_the_process(root: Path, ticks: int, replies: _Replies) -> list[bytes]:
    process = RecorderProcess(root, JOINT_NAMES, OBJECT_NAMES)
    writer = _EpisodeWriter(root, JOINT_NAMES, OBJECT_NAMES, replies)  # type: ignore[arg-type]
    for n, start in enumerate(STARTS):
        writer.apply(("open", f"ep-{n}", METADATA, start))
    episodes = [process.open(f"ep-{n}", METADATA, STARTS[n]) for n in range(len(STARTS))]
    process._ops.clear()  # opened above with the chunk size of the direct files
    for recorder, _ in writer.episodes.values():
        recorder._writer._chunk_size = 1 << 14
    for k, commands in enumerate(_script(ticks)):
        for n, t_s, seq, payload in commands:
            episodes[n].write_command(t_s, seq, f"S{n}", t_s - 0.004, payload)
        if k == 30:
            episodes[2].write_event(k / 50.0, "subtask", {"name": "grasp"})
        if k % 2 == 0:
            ids = [f"ep-{n}" for n in range(len(STARTS))]
            process.write_frames(ids, _batch([make_frame(k)] * len(STARTS)))
        process.send_tick()
        _send(process, writer)
    for episode in episodes:
        episode.finish("success")
    process.send_tick(flush=True)
    _send(process, writer)
    assert [m[0] for m in replies.sent if m[0] != "finished"] == []
    return [m[2].path.read_bytes() for m in replies.sent if m[0] == "finished"]


def test_commands_sent_as_a_batch_write_the_bytes_of_direct_writes(tmp_path: Path) -> None:
    replies = _Replies()
    expected = _direct(tmp_path / "direct", 240)
    got = _through_the_process(tmp_path / "process", 240, replies)
    assert [len(f) for f in got] == [len(f) for f in expected]
    assert got == expected


def test_commands_of_a_tick_travel_as_one_op_between_the_others() -> None:
    process = RecorderProcess(Path("/nonexistent"), JOINT_NAMES, OBJECT_NAMES)
    first, second = process.open("ep-1", METADATA, STARTS[0]), process.open("ep-2", {}, STARTS[0])
    process._ops.clear()
    first.write_command(0.1, 1, "S", 0.09, {"a": 1})
    second.write_command(0.1, 2, "S", 0.09, {"a": 2})
    first.write_event(0.1, "subtask", {"name": "grasp"})
    first.write_command(0.12, 3, "S", 0.11, {"a": 3})
    kinds = [op[0] for op in process._ops]
    assert kinds == ["commands", "event", "commands"]
    assert [row[:3] for row in process._ops[0][1]] == [("ep-1", 0.1, 1), ("ep-2", 0.1, 2)]
    assert process._ops[0][1][1][3] == recorder_module.command_message(0.1, 2, "S", 0.09, {"a": 2})


def test_a_command_that_is_not_json_is_reported_and_the_others_are_kept(tmp_path: Path) -> None:
    replies = _Replies()
    process = RecorderProcess(tmp_path, JOINT_NAMES, OBJECT_NAMES)
    writer = _EpisodeWriter(tmp_path, JOINT_NAMES, OBJECT_NAMES, replies)  # type: ignore[arg-type]
    episode = process.open("ep-1", METADATA, STARTS[0])
    gone = process.open("ep-gone", METADATA, STARTS[0])
    gone.abort()
    episode.write_command(0.02, 1, "S", 0.01, {"raw": b"\x00"})  # bytes: not JSON
    episode.write_command(0.04, 2, "S", 0.03, {"kind": "target"})
    gone.write_command(0.04, 3, "S", 0.03, {"kind": "target"})  # after its abort: dropped
    process.write_frames(["ep-1"], _batch([make_frame(2)]))
    process.send_tick()
    _send(process, writer)
    assert [(m[0], m[1]) for m in replies.sent] == [("error", "ep-1")]
    episode.finish()
    process.send_tick()
    _send(process, writer)
    assert replies.sent[-1][0] == "finished"
    assert replies.sent[-1][2].message_count == 4  # a frame's 3 messages and one command
