"""Training columns of a dataset over the real path: bot tutors' recorded pick_place
demonstrations registered by the API, labels and a reward job through the jobs API, then
the VN and the uniform dataset jobs; columns checked against the recorded files and the
reward artifact, statistics against numpy, and the training view against the files."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
import redis
from sqlalchemy.orm import Session

from backend.config import Settings
from bots.demonstrations import announce, record_demonstrations, wait_until_registered
from sim_fleet.episode_reader import EpisodeData, read_episode
from sim_fleet.tasks import get_task
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.workers.rewards_support import post, quality, submit_job
from workers.datasets.frame_labels import EpisodeRewards, RewardTracks
from workers.datasets.stats import column_block, column_stats
from workers.datasets.training_arrays import commanded_gripper
from workers.datasets.training_view import load_training_frames
from workers.datasets.vn_job import run_vn_job
from workers.rewards.job import run_reward_job
from workers.runtime import run_job

TASK = "pick_place"
EPISODES = 3


@dataclass(frozen=True)
class Recorded:
    admin: dict[str, str]
    labeler: dict[str, str]
    episodes: dict[str, EpisodeData]


def _record(api: ApiServer, db: Session, settings: Settings, client: redis.Redis) -> Recorded:
    """Three bot demonstrations of pick_place, registered by the API's event consumer."""
    tutor = make_user(db, "tutor")
    admin = bearer(token_for(db, make_user(db, "admin")))
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    demos = record_demonstrations(settings.storage_dir, EPISODES, [TASK], [tutor.id], seed=5)
    announce(client, demos)
    wait_until_registered(api.url, admin, [d.episode_id for d in demos])
    files = {
        d.episode_id: read_episode(settings.storage_dir / d.finished["file_path"]) for d in demos
    }
    return Recorded(admin, labeler, files)


def _dataset_job(http: httpx.Client, crew: Recorded, settings: Settings, **params: Any) -> Path:
    job = submit_job(http, crew.admin, "velocity_normalization", {"task": TASK, **params})
    assert run_job(str(job["id"]), run_vn_job, settings) == "succeeded"
    done = http.get(f"/api/jobs/{job['id']}", headers=crew.admin).json()
    return settings.storage_dir / done["result"]["path"]


def _column(table: Any, name: str) -> np.ndarray:
    return column_block(table[name])


def _episode_rows(table: Any, episode_id: str) -> Any:
    ids = np.asarray(table["episode_id"].to_numpy(zero_copy_only=False))
    return table.filter(ids == episode_id)


def _count_before(times: list[float], t_s: np.ndarray) -> np.ndarray:
    return np.array([sum(1 for m in times if m <= t) for t in t_s])


def test_dataset_frames_carry_objects_subtasks_and_the_reward_track(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, redis_client: redis.Redis
) -> None:
    crew = _record(api, db, settings, redis_client)
    ids = list(crew.episodes)
    corrected = ids[0]
    # A labeler's correction of the first episode's markers: two subtasks, at 3 s and 6 s.
    post(
        http,
        f"/api/episodes/{corrected}/labels/markers",
        crew.labeler,
        {"markers": [{"index": 0, "t_s": 3.0}, {"index": 1, "t_s": 6.0}]},
    )
    for episode_id, value in zip(ids, ("good", "medium", "bad"), strict=True):
        quality(http, crew.labeler, episode_id, value)
    rewards_job = submit_job(http, crew.admin, "rewards", {"task": TASK})
    assert run_job(str(rewards_job["id"]), run_reward_job, settings) == "succeeded"
    reward_result = http.get(f"/api/jobs/{rewards_job['id']}", headers=crew.admin).json()
    artifact_dir = settings.storage_dir / reward_result["result"]["path"]

    folder = _dataset_job(http, crew, settings, vn={"rate_hz": 10})

    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["format"] == "dfactory.vn_dataset/3"
    assert manifest["selection"] == "vn"
    assert manifest["tasks"] == [TASK]
    assert manifest["subtasks"] == list(get_task(TASK).subtasks)
    assert manifest["object_names"] == list(get_task(TASK).objects)
    assert manifest["files"]["stats"] == "stats.json"
    assert manifest["rewards"]["artifact_id"] == reward_result["result"]["artifact_id"]
    assert manifest["rewards"]["frames"] == "recorded"
    frames = pq.read_table(folder / "frames.parquet")
    track = pq.read_table(artifact_dir / "rewards.parquet")
    episodes = {e["episode_id"]: e for e in pq.read_table(folder / "episodes.parquet").to_pylist()}

    for episode_id, recorded in crew.episodes.items():
        rows = _episode_rows(frames, episode_id)
        picked = rows["source_frame"].to_numpy()
        source_t = rows["source_t_s"].to_numpy()
        # Objects: the task's four, in the task's order, as the simulator recorded them.
        order = [recorded.object_names.index(n) for n in manifest["object_names"]]
        np.testing.assert_array_equal(
            _column(rows, "observation.object_pos"),
            recorded.object_pos[picked][:, order].reshape(-1, 12),
        )
        np.testing.assert_array_equal(
            _column(rows, "observation.object_quat"),
            recorded.object_quat[picked][:, order].reshape(-1, 16),
        )
        np.testing.assert_array_equal(rows["task_index"].to_numpy(), 0)
        # Demonstrations: no supervisor drove any frame.
        assert not np.asarray(rows["intervention"]).any()
        assert (episodes[episode_id]["mode"], episodes[episode_id]["intervention_frames"]) == (
            "teleop",
            0,
        )
        # The gripper action is the command the bot sent (0 while it holds the object, where
        # the fingers stall open at the object's width), not the opening.
        commanded = commanded_gripper(recorded)
        assert commanded is not None
        action_gripper = _column(rows, "action.gripper")
        np.testing.assert_array_equal(action_gripper, commanded[picked].astype(np.float32))
        holding = action_gripper[:, 1] == 0.0
        assert holding.any()
        assert (_column(rows, "observation.gripper")[holding, 1] > 0.1).any()
        # Subtasks: the labeler's correction wins; elsewhere the bot tutor's presses.
        subtask = rows["subtask_index"].to_numpy()
        assert np.all(np.diff(subtask) >= 0)
        if episode_id == corrected:
            times = [3.0, 6.0]
        else:
            times = [e.t_s for e in recorded.subtask_markers if e.data.get("source") == "tutor"]
            assert times, "bot tutors press the subtask button"
        np.testing.assert_array_equal(subtask, _count_before(times, source_t))
        assert subtask[-1] == len(times) == episodes[episode_id]["subtasks_completed"]
        # Rewards: the artifact's values at the recorded frames the dataset selected.
        recorded_track = _episode_rows(track, episode_id)
        by_frame = dict(
            zip(
                recorded_track["frame_index"].to_numpy().tolist(),
                recorded_track["r"].to_numpy().tolist(),
                strict=True,
            )
        )
        np.testing.assert_array_equal(rows["reward"].to_numpy(), [by_frame[int(k)] for k in picked])
        assert np.isfinite(rows["reward_prog"].to_numpy()).all()
    assert [episodes[e]["R"] for e in ids] == [10.0, 5.0, 0.0]

    # stats.json: numpy over all frames, per dimension.
    stats = json.loads((folder / "stats.json").read_text())
    assert stats["frame_count"] == frames.num_rows
    for name in ("observation.object_pos", "action.delta_pos", "subtask_index", "reward"):
        x = _column(frames, name).astype(np.float64)
        got = stats["columns"][name]
        np.testing.assert_allclose(got["mean"], x.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(got["std"], x.std(axis=0), rtol=1e-9, atol=1e-15)
        np.testing.assert_array_equal(got["min"], x.min(axis=0))
        np.testing.assert_array_equal(got["max"], x.max(axis=0))
        np.testing.assert_allclose(got["q01"], np.quantile(x, 0.01, axis=0), rtol=1e-12)
        np.testing.assert_allclose(got["q99"], np.quantile(x, 0.99, axis=0), rtol=1e-12)
        assert got["count"] == [frames.num_rows] * x.shape[1]

    # The training view: the same numbers, by episode.
    view = load_training_frames(folder)
    assert view.episode_ids == ids
    assert view.frame_count == frames.num_rows
    assert view.episode_starts.tolist() == [0, *np.cumsum([episodes[e]["frames"] for e in ids])]
    assert view.frame_period_s == pytest.approx(0.1)
    assert (view.tasks, view.object_names) == ([TASK], manifest["object_names"])
    assert view.stats == stats["columns"]
    assert view.R is not None and view.R.tolist() == [10.0, 5.0, 0.0]
    for name in ("observation.qpos", "observation.object_quat", "action.target_pos", "reward"):
        assert view.columns[name].dtype == np.float32
        np.testing.assert_array_equal(view.columns[name], _column(frames, name).astype(np.float32))
    assert view.columns["subtask_index"].shape == (frames.num_rows, 1)
    second = view.episode_rows(1)
    np.testing.assert_array_equal(view.episode_index[second], 1)
    np.testing.assert_array_equal(view.frame_index[second], np.arange(episodes[ids[1]]["frames"]))

    # A track computed at this dataset's frames cannot serve a new dataset's frames.
    dataset_id = manifest["dataset_id"]
    own_job = submit_job(http, crew.admin, "rewards", {"dataset_id": dataset_id})
    assert run_job(str(own_job["id"]), run_reward_job, settings) == "succeeded"
    own = http.get(f"/api/jobs/{own_job['id']}", headers=crew.admin).json()["result"]
    res = http.post(
        "/api/jobs",
        json={
            "kind": "velocity_normalization",
            "params": {"task": TASK, "reward_artifact_id": own["artifact_id"]},
        },
        headers=crew.admin,
    )
    assert res.status_code == 422, res.text
    assert res.json()["error"]["detail"]["field"] == "params.reward_artifact_id"
    assert dataset_id in res.json()["error"]["message"]


def test_uniform_selection_is_the_raw_rate_baseline_and_bad_params_are_refused(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, redis_client: redis.Redis
) -> None:
    crew = _record(api, db, settings, redis_client)
    vn = _dataset_job(http, crew, settings, vn={"rate_hz": 10})
    uniform = _dataset_job(http, crew, settings, vn={"rate_hz": 10}, selection="uniform")

    manifest = json.loads((uniform / "manifest.json").read_text())
    assert (manifest["selection"], manifest["rewards"]) == ("uniform", None)
    assert manifest["name"] == f"{TASK} uniform 10 Hz"
    vn_rows = {
        e["episode_id"]: e for e in json.loads((vn / "manifest.json").read_text())["episodes"]
    }
    frames = pq.read_table(uniform / "frames.parquet")
    vn_frames = pq.read_table(vn / "frames.parquet")
    assert "reward" not in frames.column_names
    for episode_id, recorded in crew.episodes.items():
        rows = _episode_rows(frames, episode_id)
        picked = rows["source_frame"].to_numpy()
        # Every 5th recorded frame (50 Hz to 10 Hz), as many as the VN dataset's baseline.
        assert rows.num_rows == vn_rows[episode_id]["baseline_frames"]
        np.testing.assert_array_equal(picked, np.arange(rows.num_rows) * 5)
        np.testing.assert_allclose(rows["source_t_s"].to_numpy(), recorded.t_s[picked])
        np.testing.assert_allclose(rows["t_s"].to_numpy(), np.arange(rows.num_rows) / 10.0)
        # VN takes other frames of the same recording.
        vn_picked = _episode_rows(vn_frames, episode_id)["source_frame"].to_numpy()
        assert not np.array_equal(vn_picked[: picked.size], picked[: vn_picked.size])

    res = http.post(
        "/api/jobs",
        json={"kind": "velocity_normalization", "params": {"task": TASK, "selection": "every"}},
        headers=crew.admin,
    )
    assert res.status_code == 422, res.text
    (bad,) = res.json()["error"]["detail"]
    assert bad["field"] == "params.selection" and "'vn' or 'uniform'" in bad["message"]
    unknown = "0" * 36
    res = http.post(
        "/api/jobs",
        json={
            "kind": "velocity_normalization",
            "params": {"task": TASK, "reward_artifact_id": unknown},
        },
        headers=crew.admin,
    )
    assert res.status_code == 404, res.text
    assert unknown in res.json()["error"]["message"]


def test_a_track_computed_for_the_dataset_joins_on_its_frames() -> None:
    track = EpisodeRewards(
        np.array([0, 1, 2, 4]), np.array([1.0, 2, 3, 5]), np.array([9.0, 8, 7, 5])
    )
    own = RewardTracks("a", "dataset", {"e": track}, {"e": 4.0})
    reward, prog = own.for_frames("e", np.arange(5), np.array([0, 3, 6, 9, 12]))
    np.testing.assert_array_equal(reward, [9, 8, 7, np.nan, 5])
    np.testing.assert_array_equal(prog, [1, 2, 3, np.nan, 5])
    recorded = RewardTracks("a", "recorded", {"e": track}, {"e": 4.0})
    reward, _ = recorded.for_frames("e", np.arange(3), np.array([2, 2, 4]))
    np.testing.assert_array_equal(reward, [7, 7, 5])
    missing, _ = recorded.for_frames("other", np.arange(2), np.array([0, 1]))
    assert np.isnan(missing).all()


def test_column_stats_leave_out_missing_values() -> None:
    block = np.array([[1.0, np.nan], [2.0, np.nan], [4.0, np.nan]])
    stats = column_stats(block)
    assert stats["count"] == [3, 0]
    assert stats["mean"] == [pytest.approx(7 / 3), None]
    assert stats["min"] == [1.0, None] and stats["max"] == [4.0, None]
