"""The LeRobot v3 export of a built dataset: files and values against the source dataset,
videos decoded with PyAV (one frame per dataset frame, per-episode spans), and the export
loaded by LeRobot 0.4.4's own dataset classes (with videos: see `lerobot_driver`)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from bots.demonstrations import record_demonstrations
from tests.workers.export.lerobot_env import RegistryUnreachable, lerobot_python
from workers.datasets.synthetic import record_synthetic_episodes
from workers.datasets.training_view import TrainingFrames, load_training_frames
from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
from workers.export.lerobot import DatasetVideos, LeRobotExport, write_lerobot_dataset
from workers.vn import VNParams

DRIVER = Path(__file__).parent / "export" / "lerobot_driver.py"
EPISODES = 3


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, TrainingFrames]:
    root = tmp_path_factory.mktemp("export")
    files = record_synthetic_episodes(root / "episodes", EPISODES, seed=4)
    dataset = root / "dataset"
    dataset.mkdir()
    build_vn_dataset(
        [EpisodeSource(f.episode_id, f.path) for f in files],
        VNParams(rate_hz=10.0),
        dataset,
        name="t",
        task="synthetic",
        dataset_id="d",
        progress=lambda _f, _m: None,
    )
    return dataset, load_training_frames(dataset)


@pytest.fixture(scope="module")
def exported(
    built: tuple[Path, TrainingFrames], tmp_path_factory: pytest.TempPathFactory
) -> LeRobotExport:
    dataset, frames = built
    tutors = {frames.episode_ids[0]: 7}
    out = tmp_path_factory.mktemp("lerobot") / "out"
    return write_lerobot_dataset(dataset, out, tutor_ids=tutors, robot_type="dfactory_bimanual")


def test_export_holds_every_frame_with_lerobot_names(
    built: tuple[Path, TrainingFrames], exported: LeRobotExport
) -> None:
    _, frames = built
    out = exported.out_dir
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 10
    assert info["total_frames"] == frames.frame_count
    assert info["total_episodes"] == EPISODES
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    state = info["features"]["observation.state"]
    width = sum(
        frames.columns[c].shape[1]
        for c in ("observation.qpos", "observation.ee_pos", "observation.ee_quat")
    )
    assert state["shape"] == [width + 2] and len(state["names"]) == width + 2
    assert info["features"]["action"]["names"][-2:] == ["left_gripper", "right_gripper"]
    assert info["features"]["intervention"]["dtype"] == "bool"

    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert data.num_rows == frames.frame_count
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(frames.frame_count))
    np.testing.assert_array_equal(data["episode_index"].to_numpy(), frames.episode_index)
    np.testing.assert_array_equal(data["frame_index"].to_numpy(), frames.frame_index)
    action = np.stack(data["action"].to_numpy(zero_copy_only=False))
    np.testing.assert_array_equal(action[:, -2:], frames.columns["action.gripper"])
    np.testing.assert_array_equal(action[:, :6], frames.columns["action.target_pos"])
    np.testing.assert_allclose(
        data["timestamp"].to_numpy(), frames.frame_index * 0.1, rtol=1e-6, atol=1e-6
    )

    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for e, row in enumerate(episodes):
        rows = frames.episode_rows(e)
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (rows.start, rows.stop)
        assert row["length"] == rows.stop - rows.start
        assert row["episode_id"] == frames.episode_ids[e]
        assert row["tasks"] == ["synthetic"]
    assert [row["tutor_id"] for row in episodes] == [7, None, None]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert stats["action"]["count"] == [frames.frame_count]
    assert len(stats["observation.state"]["mean"]) == width + 2


def test_export_of_some_episodes_renumbers_them(
    built: tuple[Path, TrainingFrames], tmp_path: Path
) -> None:
    dataset, frames = built
    last = frames.episode_ids[-1]
    export = write_lerobot_dataset(dataset, tmp_path / "out", episode_ids=[last])
    data = pq.read_table(tmp_path / "out" / export.data_files[0])
    rows = frames.episode_rows(EPISODES - 1)
    assert export.episode_count == 1 and data.num_rows == rows.stop - rows.start
    np.testing.assert_array_equal(data["episode_index"].to_numpy(), 0)
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(data.num_rows))
    with pytest.raises(ValueError, match="no episode"):
        write_lerobot_dataset(dataset, tmp_path / "none", episode_ids=["nope"])


def test_lerobot_loads_the_export(
    built: tuple[Path, TrainingFrames], exported: LeRobotExport
) -> None:
    try:
        python = lerobot_python()
    except RegistryUnreachable as exc:
        pytest.skip(f"LeRobot 0.4.4 could not be installed, the registry is unreachable: {exc}")
    done = subprocess.run(
        [str(python), str(DRIVER), str(exported.out_dir)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=exported.out_dir.parent,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    seen: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    _, frames = built
    assert seen["fps"] == 10
    assert seen["len"] == seen["total_frames"] == frames.frame_count
    assert seen["num_episodes"] == seen["total_episodes"] == EPISODES
    assert seen["tasks"] == ["synthetic"] and seen["task_index"] == 0
    assert seen["shapes"]["observation.state"] == [
        exported.features["observation.state"]["shape"][0]
    ]
    assert seen["names"]["action"] == exported.features["action"]["names"]
    for e, episode in enumerate(seen["episodes"]):
        rows = frames.episode_rows(e)
        assert (episode["dataset_from_index"], episode["dataset_to_index"]) == (
            rows.start,
            rows.stop,
        )
        assert episode["episode_id"] == frames.episode_ids[e]
    first, last = seen["items"]
    assert first["index"] == 0 and first["episode_index"] == 0 and first["frame_index"] == 0
    assert last["episode_index"] == EPISODES - 1 and last["index"] == frames.frame_count - 1
    np.testing.assert_allclose(first["action"][-2:], frames.columns["action.gripper"][0])
    np.testing.assert_allclose(last["action"][:6], frames.columns["action.target_pos"][-1])
    assert first["intervention"] is False
    assert "observation.state" in seen["stats_keys"]


VIDEO_CAMERAS = ("head_cam", "right_wrist_cam")
VIDEO_W, VIDEO_H = 64, 48
TRIM_S = (2.0, 6.0)


@pytest.fixture(scope="module")
def with_videos(tmp_path_factory: pytest.TempPathFactory) -> tuple[TrainingFrames, LeRobotExport]:
    """Two bot demonstrations (the robot's real joints, so they render), the first trimmed
    to `TRIM_S`, built at 10 Hz VN and exported with two cameras at 64×48."""
    root = tmp_path_factory.mktemp("videos")
    demos = record_demonstrations(root, 2, ["pick_place"], [None], seed=3)
    sources = [EpisodeSource(d.episode_id, root / d.finished["file_path"]) for d in demos]
    sources[0] = EpisodeSource(sources[0].episode_id, sources[0].path, *TRIM_S)
    dataset = root / "dataset"
    dataset.mkdir()
    build_vn_dataset(
        sources, VNParams(rate_hz=10.0), dataset, name="v", task="pick_place", dataset_id="v"
    )
    videos = DatasetVideos(VIDEO_CAMERAS, VIDEO_W, VIDEO_H, {s.episode_id: s.path for s in sources})
    export = write_lerobot_dataset(dataset, root / "out", videos=videos)
    return load_training_frames(dataset), export


def _decode(path: Path) -> tuple[list[float], float]:
    """Each frame's time [s] and the stream's frame rate."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        times = [float(f.pts * f.time_base) for f in container.decode(stream)]
        assert stream.average_rate is not None
        return times, float(stream.average_rate)


def test_videos_hold_one_frame_per_dataset_frame_of_the_kept_span(
    with_videos: tuple[TrainingFrames, LeRobotExport],
) -> None:
    frames, export = with_videos
    out = export.out_dir
    info = json.loads((out / "meta/info.json").read_text())
    assert (
        info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    )
    feature = info["features"]["observation.images.head_cam"]
    assert feature["dtype"] == "video" and feature["shape"] == [VIDEO_H, VIDEO_W, 3]
    assert feature["names"] == ["height", "width", "channels"]
    assert feature["info"]["video.codec"] == "h264"
    assert feature["info"]["video.pix_fmt"] == "yuv420p"
    assert feature["info"]["video.fps"] == 10
    # The trimmed episode's frames all lie inside its kept span.
    kept = frames.columns["source_t_s"][frames.episode_rows(0), 0]
    assert kept.min() >= TRIM_S[0] - 1e-6 and kept.max() <= TRIM_S[1] + 1e-6

    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for camera in VIDEO_CAMERAS:
        key = f"videos/observation.images.{camera}"
        path = out / f"videos/observation.images.{camera}/chunk-000/file-000.mp4"
        assert path.relative_to(out).as_posix() in export.video_files
        times, fps = _decode(path)
        assert fps == 10 and len(times) == frames.frame_count
        for e, row in enumerate(episodes):
            rows = frames.episode_rows(e)
            assert (row[f"{key}/chunk_index"], row[f"{key}/file_index"]) == (0, 0)
            assert row[f"{key}/from_timestamp"] == pytest.approx(rows.start / 10)
            assert row[f"{key}/to_timestamp"] == pytest.approx(rows.stop / 10)
            inside = [
                t
                for t in times
                if row[f"{key}/from_timestamp"] - 1e-6 <= t < row[f"{key}/to_timestamp"] - 1e-6
            ]
            assert len(inside) == rows.stop - rows.start


def test_lerobot_loads_the_export_with_videos(
    with_videos: tuple[TrainingFrames, LeRobotExport],
) -> None:
    try:
        python = lerobot_python()
    except RegistryUnreachable as exc:
        pytest.skip(f"LeRobot 0.4.4 could not be installed, the registry is unreachable: {exc}")
    frames, export = with_videos
    done = subprocess.run(
        [str(python), str(DRIVER), str(export.out_dir)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=export.out_dir.parent,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    seen: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    keys = [f"observation.images.{c}" for c in VIDEO_CAMERAS]
    assert seen["video_keys"] == keys
    assert seen["shapes"][keys[0]] == [VIDEO_H, VIDEO_W, 3]
    assert (
        seen["video_files"] == [f"videos/{keys[0]}/chunk-000/file-000.mp4"] * frames.episode_count
    )
    first, last = seen["items"]
    assert first[keys[0]] == last[keys[1]] == [3, VIDEO_H, VIDEO_W]
    # LeRobot asked for the first and the last dataset frame; each decoded to that frame of
    # the file (one file holds every episode, so video frame k is dataset frame k).
    by_camera = {key: [d for d in seen["decoded"] if key in d["path"]] for key in keys}
    for decoded in by_camera.values():
        assert [d["frame"] for d in decoded] == [0, frames.frame_count - 1]
        assert decoded[-1]["frames"] == frames.frame_count
