"""The velocity-normalization job end to end: REST submit, a real worker, the dataset on disk."""

from __future__ import annotations

import json
import os
import signal
import time

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.datasets.models import Dataset
from sim_fleet.episode_reader import read_episode
from tests.factories import bearer, make_user, token_for
from tests.workers.support import (
    TASK,
    job_row,
    make_task,
    record_episodes,
    running_worker,
    start_worker,
    stop_worker,
    wait_for_job,
)

pytestmark = pytest.mark.slow


def submit(http: httpx.Client, headers: dict[str, str], **params: object) -> dict[str, object]:
    res = http.post(
        "/api/jobs", json={"kind": "velocity_normalization", "params": params}, headers=headers
    )
    assert res.status_code == 201, res.text
    body: dict[str, object] = res.json()
    return body


def column(table: object, name: str) -> np.ndarray:
    return np.stack(table[name].to_numpy(zero_copy_only=False))  # type: ignore[index]


def test_vn_job_builds_a_dataset(http: httpx.Client, db: Session, settings: Settings) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    labeler = bearer(token_for(db, make_user(db, "labeler")))
    tutor = make_user(db, "tutor")
    task = make_task(db)
    episode_ids = record_episodes(db, settings, task, tutor, 12)

    with running_worker(settings):
        job = submit(http, admin, task=TASK, tutor_id=tutor.id, vn={"rate_hz": 10})
        assert job["status"] == "queued"
        assert job["params"]["episode_ids"] == episode_ids  # type: ignore[index]
        done = wait_for_job(http, str(job["id"]), labeler)

    assert done["status"] == "succeeded", done
    assert (done["progress"], done["attempts"]) == (1.0, 1)
    result = done["result"]
    assert isinstance(result, dict)
    assert (result["episode_count"], result["skipped"]) == (12, 0)
    variance = result["variance"]
    assert variance["n_episodes"] == 12
    assert variance["vn_variance"] < variance["baseline_variance"]
    assert variance["vn_log_variance"] < variance["baseline_log_variance"]

    dataset = http.get(f"/api/datasets/{result['dataset_id']}", headers=labeler).json()
    assert (dataset["job_id"], dataset["task_id"], dataset["episode_count"]) == (
        done["id"],
        task.id,
        12,
    )
    listed = http.get("/api/datasets", params={"task": TASK}, headers=labeler).json()
    assert [d["id"] for d in listed["items"]] == [dataset["id"]]

    folder = settings.storage_dir / dataset["path"]
    assert sorted(p.name for p in folder.iterdir()) == [
        "episodes.parquet",
        "frames.parquet",
        "manifest.json",
        "report.png",
        "stats.json",
    ]
    assert [p.name for p in folder.parent.iterdir()] == [folder.name], "no staging left"
    assert (folder / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest == dataset["manifest"]
    assert manifest["params"]["rate_hz"] == 10
    assert manifest["variance"]["baseline_variance"] == variance["baseline_variance"]
    assert [e["episode_id"] for e in manifest["episodes"]] == episode_ids

    frames = pq.read_table(folder / "frames.parquet")
    assert (
        frames.num_rows == dataset["frame_count"] == sum(e["frames"] for e in manifest["episodes"])
    )
    assert pq.read_table(folder / "episodes.parquet").num_rows == 12
    # The first episode's rows are the recorded frames the selection picked.
    first = frames.filter(frames["episode_index"].to_numpy() == 0)
    recorded = read_episode(settings.storage_dir / f"episodes/2025/02/03/{episode_ids[0]}.mcap")
    picked = first["source_frame"].to_numpy()
    assert np.all(np.diff(picked) >= 0) and picked[-1] < recorded.frame_count
    np.testing.assert_allclose(first["t_s"].to_numpy(), np.arange(first.num_rows) / 10.0)
    np.testing.assert_allclose(first["source_t_s"].to_numpy(), recorded.t_s[picked])
    np.testing.assert_array_equal(
        column(first, "observation.ee_pos"), recorded.ee_pos[picked].reshape(-1, 6)
    )
    following = np.append(picked[1:], picked[-1])
    target = recorded.target_pos.reshape(-1, 6)
    np.testing.assert_allclose(
        column(first, "action.delta_pos"), target[following] - target[picked], atol=1e-6
    )


def test_killed_worker_job_is_rerun_to_one_dataset(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    tutor = make_user(db, "tutor")
    task = make_task(db)
    record_episodes(db, settings, task, tutor, 24, seed=1)

    # Jobs go stale fast here, so the reconciler of the next worker notices the dead one soon.
    fast = {"DFACTORY_JOB_STALE_AFTER_S": "3", "DFACTORY_JOB_RECONCILE_INTERVAL_S": "0.5"}
    first = start_worker(settings, **fast)
    try:
        job_id = str(submit(http, admin, task=TASK)["id"])
        deadline = time.monotonic() + 30
        while job_row(db, job_id).progress == 0.0:
            assert time.monotonic() < deadline, "the job never got going"
            time.sleep(0.01)
    finally:
        stop_worker(first, signal.SIGKILL)
    killed = job_row(db, job_id)
    assert (killed.status, killed.attempts) == ("running", 1), "killed mid-job"
    assert db.scalar(select(func.count()).select_from(Dataset)) == 0
    datasets_dir = settings.artifacts_dir / "datasets"
    assert [p.name.startswith(".staging-") for p in datasets_dir.iterdir()] == [True]

    with running_worker(settings, **fast):
        done = wait_for_job(http, job_id, admin)
    assert done["status"] == "succeeded", done
    assert done["attempts"] >= 2
    assert db.scalar(select(func.count()).select_from(Dataset).where(Dataset.job_id == job_id)) == 1
    assert os.listdir(datasets_dir) == [done["result"]["dataset_id"]]  # type: ignore[index]
