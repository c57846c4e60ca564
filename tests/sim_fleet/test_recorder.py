"""Episode files: what a finished recording holds, and what survives a killed recorder."""

from __future__ import annotations

import datetime as dt
import hashlib
import multiprocessing
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from sim_fleet.episode_reader import read_episode
from sim_fleet.frames import RobotFrame
from sim_fleet.recording import (
    EpisodeRecorder,
    RecordingError,
    recover_partials,
)
from sim_fleet.recording.mcap_scan import scan_records

JOINT_NAMES = [f"{arm}_joint{i}" for arm in ("left", "right") for i in range(1, 7)] + [
    "left_finger",
    "right_finger",
]
OBJECT_NAMES = ["cube", "bowl"]
STARTED_AT = dt.datetime(2025, 3, 4, 5, 6, 7, tzinfo=dt.UTC)
METADATA = {
    "robot": "sonny-07",
    "task": "pick_cube",
    "seed": 42,
    "tutor": "ada",
    "mode": "teleop",
    "model_version": "",
    "code_version": "0.1.0+abc123",
}


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    unit: np.ndarray = q / np.linalg.norm(q, axis=1, keepdims=True)
    return unit


def make_frame(k: int, rate_hz: float = 50.0) -> RobotFrame:
    """Frame k of a deterministic episode: arms sweep smoothly, objects sit still."""
    rng = np.random.default_rng(k)
    t = k / rate_hz
    ee_pos = np.array([[0.4 + 0.1 * np.sin(t), 0.2, 0.9], [0.4, -0.2 + 0.05 * t, 0.9]])
    return RobotFrame(
        t_s=t,
        qpos=np.sin(t * np.arange(1, len(JOINT_NAMES) + 1)),
        qvel=np.cos(t * np.arange(1, len(JOINT_NAMES) + 1)),
        ee_pos=ee_pos,
        ee_quat=_unit_quats(rng, 2),
        gripper=np.array([0.5 + 0.5 * np.cos(t), 1.0]),
        target_pos=ee_pos + 0.01,
        target_quat=_unit_quats(rng, 2),
        object_pos=np.array([[0.5, 0.1, 0.75], [0.6, -0.1, 0.75]]) + 1e-3 * t,
        object_quat=_unit_quats(rng, 2),
        clamped=np.array([k % 7 == 0, k % 11 == 0]),
    )


def open_recorder(episodes_dir: Path, episode_id: str = "ep-1", **options: int) -> EpisodeRecorder:
    return EpisodeRecorder.open(
        episodes_dir, episode_id, METADATA, JOINT_NAMES, OBJECT_NAMES, STARTED_AT, **options
    )


def channel_summary(path: Path) -> dict[str, tuple[str, str, str, int]]:
    """topic -> (schema name, schema encoding, message encoding, message count)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = summary.statistics.channel_message_counts
    return {
        channel.topic: (
            summary.schemas[channel.schema_id].name,
            summary.schemas[channel.schema_id].encoding,
            channel.message_encoding,
            counts.get(channel.id, 0),
        )
        for channel in summary.channels.values()
    }


def test_finished_file_has_channels_schemas_counts_and_metadata(tmp_path: Path) -> None:
    recorder = open_recorder(tmp_path)
    for k in range(120):
        recorder.write_frame(make_frame(k))
        if k % 40 == 0:
            recorder.write_command(k / 50, k, "session-a", k / 50 - 0.01, {"grip": 0.5})
    recorder.write_event(0.5, "subtask", {"index": 0, "name": "reach"})
    recorder.write_event(1.0, "mode", {"mode": "policy"})
    recorder.write_image(1.0, "head", b"\xff\xd8fake-jpeg\xff\xd9", "jpeg")
    recorder.write_raw_image(1.0, "left_wrist", np.zeros((8, 8, 3), dtype=np.uint8))
    result = recorder.finish("success")

    assert result.path == tmp_path.resolve() / "2025/03/04/ep-1.mcap"
    assert result.relpath == "2025/03/04/ep-1.mcap"
    assert list(tmp_path.rglob("*.partial")) == []
    assert result.bytes == result.path.stat().st_size
    assert result.sha256 == hashlib.sha256(result.path.read_bytes()).hexdigest()
    assert (result.frame_count, result.outcome) == (120, "success")
    assert result.duration_s == pytest.approx(119 / 50)

    channels = channel_summary(result.path)
    assert channels == {
        "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf", 120),
        "/joint_states": ("foxglove.JointStates", "protobuf", "protobuf", 120),
        "/arm_status": ("dfactory.ArmStatus", "protobuf", "protobuf", 120),
        "/commands": ("dfactory.Command", "jsonschema", "json", 3),
        "/log": ("foxglove.Log", "jsonschema", "json", 3),
        "/task/subtask": ("dfactory.EpisodeEvent", "jsonschema", "json", 1),
        "/task/outcome": ("dfactory.EpisodeEvent", "jsonschema", "json", 1),
        "/task/intervention": ("dfactory.EpisodeEvent", "jsonschema", "json", 0),
        "/control_mode": ("dfactory.EpisodeEvent", "jsonschema", "json", 1),
        "/camera/head": ("foxglove.CompressedImage", "jsonschema", "json", 1),
        "/camera/left_wrist/raw": ("foxglove.RawImage", "jsonschema", "json", 1),
    }

    with open(result.path, "rb") as f:
        metadata = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    episode = metadata["episode"]
    assert {k: episode[k] for k in METADATA} == {k: str(v) for k, v in METADATA.items()}
    assert episode["episode_id"] == "ep-1"
    assert episode["started_at"] == "2025-03-04T05:06:07+00:00"
    assert metadata["episode_end"]["outcome"] == "success"
    assert metadata["episode_end"]["frame_count"] == "120"


def test_frame_channels_decode_as_foxglove_protobuf(tmp_path: Path) -> None:
    recorder = open_recorder(tmp_path)
    frames = [make_frame(k) for k in range(5)]
    for frame in frames:
        recorder.write_frame(frame)
    path = recorder.finish().path

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = {
            channel.topic: message
            for _, channel, _, message in reader.iter_decoded_messages(
                topics=["/tf", "/joint_states", "/arm_status"], log_time_order=True
            )
        }
    frame = frames[-1]
    transforms = {t.child_frame_id: t for t in decoded["/tf"].transforms}
    assert list(transforms) == ["left_ee", "right_ee", "left_target", "right_target", *OBJECT_NAMES]
    assert {t.parent_frame_id for t in transforms.values()} == {"world"}
    right = transforms["right_ee"]
    assert [right.translation.x, right.translation.y, right.translation.z] == pytest.approx(
        frame.ee_pos[1], rel=1e-6
    )
    # Foxglove quaternions are (x, y, z, w); the frame's are (w, x, y, z).
    rotation = right.rotation
    assert [rotation.w, rotation.x, rotation.y, rotation.z] == pytest.approx(
        frame.ee_quat[1], rel=1e-6
    )
    start = int(STARTED_AT.timestamp())
    assert (right.timestamp.seconds, right.timestamp.nanos) == (start, 80_000_000)
    joints = decoded["/joint_states"].joints
    assert [j.name for j in joints] == JOINT_NAMES
    assert [j.position for j in joints] == pytest.approx(frame.qpos, rel=1e-6, abs=1e-7)
    assert list(decoded["/arm_status"].gripper_opening) == pytest.approx(frame.gripper, rel=1e-6)


def test_chunks_are_zstd_and_bounded_in_size(tmp_path: Path) -> None:
    chunk_size = 16 * 1024
    recorder = open_recorder(tmp_path, chunk_size=chunk_size)
    for k in range(600):
        recorder.write_frame(make_frame(k))
    path = recorder.finish().path

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = summary.chunk_indexes
    assert len(chunks) > 5
    assert {c.compression for c in chunks} == {"zstd"}
    one_frame = 1500  # bytes of one frame's three messages, uncompressed, generously
    assert max(c.uncompressed_size for c in chunks) <= chunk_size + one_frame


def test_chunks_span_at_most_the_max_chunk_duration(tmp_path: Path) -> None:
    recorder = EpisodeRecorder.open(
        tmp_path, "ep-1", METADATA, JOINT_NAMES, OBJECT_NAMES, STARTED_AT, max_chunk_duration_s=1.0
    )
    for k in range(300):  # 6 s at 50 Hz, far below the default chunk size
        recorder.write_frame(make_frame(k))
    path = recorder.finish().path

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    spans_s = [(c.message_end_time - c.message_start_time) / 1e9 for c in summary.chunk_indexes]
    assert len(spans_s) >= 6
    assert max(spans_s) <= 1.0


def test_abort_discards_the_episode(tmp_path: Path) -> None:
    recorder = open_recorder(tmp_path)
    recorder.write_frame(make_frame(0))
    recorder.abort()

    assert list(tmp_path.rglob("*.mcap*")) == []
    with pytest.raises(RecordingError):
        recorder.write_frame(make_frame(1))


def test_bad_input_is_refused_with_the_valid_choices(tmp_path: Path) -> None:
    recorder = open_recorder(tmp_path)
    with pytest.raises(ValueError, match="subtask"):
        recorder.write_event(0.0, "celebration", {})
    with pytest.raises(ValueError, match="14 joints"):
        bad = make_frame(0)
        bad.qpos = bad.qpos[:3]
        recorder.write_frame(bad)
    with pytest.raises(ValueError, match="jpeg"):
        recorder.write_image(0.0, "head", b"", "bmp")
    recorder.abort()
    with pytest.raises(ValueError, match="safe file name"):
        open_recorder(tmp_path, episode_id="../escape")


def test_recording_the_same_episode_twice_is_refused(tmp_path: Path) -> None:
    open_recorder(tmp_path).finish()
    with pytest.raises(FileExistsError):
        open_recorder(tmp_path)


def test_a_live_recording_is_not_recovered(tmp_path: Path) -> None:
    recorder = open_recorder(tmp_path)
    recorder.write_frame(make_frame(0))

    assert recover_partials(tmp_path) == []
    assert recorder.partial_path.exists()
    assert recorder.finish().frame_count == 1


def _record_then_hang(episodes_dir: str, frames: int, ready: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    recorder = open_recorder(Path(episodes_dir), chunk_size=8 * 1024)
    for k in range(frames):
        recorder.write_frame(make_frame(k))
    recorder.write_event(frames / 50, "subtask", {"index": 0})
    ready.put(frames)
    time.sleep(60)  # killed long before this returns


def _record_and_kill(episodes_dir: Path, frames: int) -> Path:
    """Records in a child process and SIGKILLs it mid-episode; returns the partial file."""
    context = multiprocessing.get_context("spawn")
    ready = context.Queue()
    child = context.Process(target=_record_then_hang, args=(str(episodes_dir), frames, ready))
    child.start()
    try:
        assert ready.get(timeout=60) == frames
        os.kill(child.pid, signal.SIGKILL)  # type: ignore[arg-type]
        child.join(timeout=10)
    finally:
        if child.is_alive():
            child.kill()
            child.join()
        ready.close()
        ready.join_thread()
    assert child.exitcode == -signal.SIGKILL
    (partial,) = episodes_dir.rglob("*.mcap.partial")
    return partial


def test_killed_recorder_leaves_a_partial_that_recovers_to_a_valid_file(tmp_path: Path) -> None:
    written = 400
    partial = _record_and_kill(tmp_path, written)

    (recovered,) = recover_partials(tmp_path)

    assert not partial.exists()
    assert recovered.path == partial.with_name("ep-1.mcap").resolve()
    assert recovered.episode_id == "ep-1"
    assert recovered.metadata["robot"] == "sonny-07"
    assert 0 < recovered.frame_count <= written
    assert recovered.bytes == recovered.path.stat().st_size
    assert recovered.sha256 == hashlib.sha256(recovered.path.read_bytes()).hexdigest()
    with open(recovered.path, "rb") as f:
        reader = make_reader(f)
        messages = sum(1 for _ in reader.iter_messages())
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert messages == recovered.message_count
    assert metadata["episode"]["task"] == "pick_cube"
    assert metadata["recovery"]["source"] == "ep-1.mcap.partial"
    assert metadata["episode_end"]["recovered"] == "true"

    episode = read_episode(recovered.path)
    assert episode.recovered and episode.outcome is None
    assert episode.frame_count == recovered.frame_count
    expected = [make_frame(k) for k in range(episode.frame_count)]
    np.testing.assert_allclose(episode.ee_pos, [f.ee_pos for f in expected], rtol=1e-6)
    assert channel_summary(recovered.path)["/tf"][3] == recovered.frame_count


def test_a_truncated_trailing_chunk_is_dropped(tmp_path: Path) -> None:
    partial = _record_and_kill(tmp_path, 400)
    data = partial.read_bytes()
    chunk_ends = [r.offset + 9 + len(r.body) for r in scan_records(data) if r.opcode == 0x06]
    assert len(chunk_ends) >= 3
    # Cut the file in the middle of its last chunk, as a torn write would.
    partial.write_bytes(data[: chunk_ends[-1] - 100])

    (recovered,) = recover_partials(tmp_path)

    assert recovered.dropped_bytes > 0
    assert 0 < recovered.frame_count < 400
    episode = read_episode(recovered.path)
    expected = [make_frame(k) for k in range(episode.frame_count)]
    np.testing.assert_allclose(episode.qpos, [f.qpos for f in expected], rtol=1e-6, atol=1e-7)


def test_a_partial_with_no_complete_chunk_recovers_as_an_empty_episode(tmp_path: Path) -> None:
    partial = _record_and_kill(tmp_path, 3)  # far less than one chunk: header and metadata

    (recovered,) = recover_partials(tmp_path)

    assert (recovered.frame_count, recovered.message_count) == (0, 0)
    assert recovered.metadata["tutor"] == "ada"
    assert not partial.exists()
    with open(recovered.path, "rb") as f:
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages()) == 0
        assert {m.name for m in reader.iter_metadata()} == {"episode", "recovery", "episode_end"}
    assert read_episode(recovered.path).frame_count == 0
