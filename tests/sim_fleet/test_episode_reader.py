"""read_episode gives back, as arrays, the frames, commands and events that were recorded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_fleet.episode_reader import RecordedCommand, read_episode
from tests.sim_fleet.test_recorder import (
    JOINT_NAMES,
    METADATA,
    OBJECT_NAMES,
    make_frame,
    open_recorder,
)

# Numbers are stored as float32: 7 significant digits.
RTOL, ATOL = 2e-7, 1e-7


def test_frames_read_back_as_written(tmp_path: Path) -> None:
    frames = [make_frame(k) for k in range(250)]
    recorder = open_recorder(tmp_path, chunk_size=32 * 1024)  # several chunks
    for frame in frames:
        recorder.write_frame(frame)
    path = recorder.finish("failure").path

    episode = read_episode(path)

    assert episode.frame_count == 250
    assert episode.joint_names == tuple(JOINT_NAMES)
    assert episode.object_names == tuple(OBJECT_NAMES)
    np.testing.assert_allclose(episode.t_s, [f.t_s for f in frames], rtol=0, atol=1e-9)
    for name in (
        "qpos",
        "qvel",
        "ee_pos",
        "ee_quat",
        "target_pos",
        "target_quat",
        "gripper",
        "object_pos",
        "object_quat",
    ):
        expected = np.array([getattr(f, name) for f in frames])
        assert getattr(episode, name).shape == expected.shape, name
        actual = getattr(episode, name)
        np.testing.assert_allclose(actual, expected, rtol=RTOL, atol=ATOL, err_msg=name)
    np.testing.assert_array_equal(episode.target_clamped, [f.clamped for f in frames])
    assert episode.duration_s == pytest.approx(249 / 50)
    assert episode.outcome == "failure"
    assert not episode.recovered


def test_commands_events_and_metadata_read_back(tmp_path: Path) -> None:
    recorder = open_recorder(tmp_path)
    for k in range(100):
        recorder.write_frame(make_frame(k))
    recorder.write_command(0.02, 7, "tutor-session", 0.015, {"left": {"pos": [0.1, 0.2, 0.3]}})
    recorder.write_command(0.04, 8, "tutor-session", 0.035, {"left": {"pos": [0.1, 0.2, 0.4]}})
    recorder.write_event(0.8, "subtask", {"index": 0, "name": "reach"})
    recorder.write_event(1.2, "intervention", {"state": "start", "supervisor": "bob"})
    recorder.write_event(1.6, "subtask", {"index": 1, "name": "grasp"})
    recorder.write_event(1.9, "mode", {"mode": "supervised"})
    path = recorder.finish("success").path

    episode = read_episode(path)

    assert episode.commands == [
        RecordedCommand(0.02, 7, "tutor-session", 0.015, {"left": {"pos": [0.1, 0.2, 0.3]}}),
        RecordedCommand(0.04, 8, "tutor-session", 0.035, {"left": {"pos": [0.1, 0.2, 0.4]}}),
    ]
    assert [(m.t_s, m.data["name"]) for m in episode.subtask_markers] == [
        (0.8, "reach"),
        (1.6, "grasp"),
    ]
    assert [e.kind for e in episode.events] == [
        "subtask",
        "intervention",
        "subtask",
        "mode",
        "outcome",
    ]
    assert episode.events_of("mode")[0].data == {"mode": "supervised"}
    assert episode.outcome == "success"
    assert episode.episode_id == "ep-1"
    assert episode.metadata["robot"] == METADATA["robot"]
    assert episode.metadata["seed"] == "42"
    assert episode.end["frame_count"] == "100"


def test_an_episode_without_frames_reads_as_empty_arrays(tmp_path: Path) -> None:
    path = open_recorder(tmp_path).finish().path

    episode = read_episode(path)

    assert episode.frame_count == 0
    assert episode.ee_pos.shape == (0, 2, 3)
    assert episode.qpos.shape == (0, len(JOINT_NAMES))
    assert episode.object_pos.shape == (0, len(OBJECT_NAMES), 3)
    assert episode.duration_s == 0.0
    assert episode.outcome is None


def test_a_file_that_is_not_mcap_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "notes.mcap"
    path.write_bytes(b"just some text")
    with pytest.raises(ValueError, match="not an MCAP file"):
        read_episode(path)
