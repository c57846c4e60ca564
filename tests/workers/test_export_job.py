"""The export_lerobot job through the API: a dataset of bot demonstrations exported and
downloaded as a tarball; a dataset built from the task's episodes at the raw rate and
exported with a video in one job; bad filters are refused and make no job."""

from __future__ import annotations

import io
import json
import tarfile

import httpx
import redis
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.config import Settings
from backend.jobs.models import Job
from bots.demonstrations import announce, record_demonstrations, wait_until_registered
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer
from tests.workers.rewards_support import submit_job
from workers.datasets.vn_job import run_vn_job
from workers.export.job import run_export_job
from workers.runtime import run_job

TASK = "pick_place"


def test_export_job_downloads_a_lerobot_tarball_and_refuses_a_bad_filter(
    api: ApiServer, http: httpx.Client, db: Session, settings: Settings, redis_client: redis.Redis
) -> None:
    tutor = make_user(db, "tutor")
    admin = bearer(token_for(db, make_user(db, "admin")))
    demos = record_demonstrations(settings.storage_dir, 2, [TASK], [tutor.id], seed=8)
    announce(redis_client, demos)
    wait_until_registered(api.url, admin, [d.episode_id for d in demos])
    vn = submit_job(http, admin, "velocity_normalization", {"task": TASK, "vn": {"rate_hz": 10}})
    assert run_job(str(vn["id"]), run_vn_job, settings) == "succeeded"

    dataset_id = http.get(f"/api/jobs/{vn['id']}", headers=admin).json()["result"]["dataset_id"]

    jobs_before = db.scalar(select(func.count()).select_from(Job))
    refusals = [
        ({"dataset_id": dataset_id, "episode_ids": ["nope"]}, "missing"),
        ({"task": TASK, "outcome": "nope"}, "filter"),
        ({"dataset_id": dataset_id, "rate": "raw"}, None),
        ({"task": TASK, "rate": "fast"}, None),
    ]
    for params, detail in refusals:
        refused = http.post(
            "/api/jobs", headers=admin, json={"kind": "export_lerobot", "params": params}
        )
        assert refused.status_code == 422, (params, refused.text)
        if detail is not None:
            assert detail in refused.json()["error"]["detail"]
    db.expire_all()
    assert db.scalar(select(func.count()).select_from(Job)) == jobs_before

    # A built dataset, exported and downloaded.
    job = submit_job(http, admin, "export_lerobot", {"dataset_id": dataset_id})
    early = http.get(f"/api/exports/{job['id']}/download", headers=admin)
    assert early.status_code == 409
    assert run_job(str(job["id"]), run_export_job, settings) == "succeeded"
    done = http.get(f"/api/jobs/{job['id']}", headers=admin).json()
    assert done["result"]["episode_count"] == 2 and done["result"]["fps"] == 10

    download = http.get(done["result"]["download"], headers=admin)
    assert download.status_code == 200
    with tarfile.open(fileobj=io.BytesIO(download.content), mode="r:gz") as tar:
        names = tar.getnames()
        info = json.loads(tar.extractfile("lerobot/meta/info.json").read())  # type: ignore[union-attr]
    assert "lerobot/data/chunk-000/file-000.parquet" in names
    assert "lerobot/meta/episodes/chunk-000/file-000.parquet" in names
    assert info["total_episodes"] == 2
    assert info["total_frames"] == done["result"]["frame_count"]

    # From the task's episodes at the raw rate, built and exported in one job, with a video.
    params = {"task": TASK, "rate": "raw", "vn": {"rate_hz": 5}, "limit": 1}
    params.update(with_videos=True, cameras=["head_cam"], width=32, height=32)
    raw = submit_job(http, admin, "export_lerobot", params)
    assert run_job(str(raw["id"]), run_export_job, settings) == "succeeded"
    result = http.get(f"/api/jobs/{raw['id']}", headers=admin).json()["result"]
    assert result["dataset_id"] is None and result["episode_count"] == 1 and result["fps"] == 5
    assert result["videos"] == ["observation.images.head_cam"]
    folder = settings.storage_dir / result["path"]
    info = json.loads((folder / "meta/info.json").read_text())
    assert info["dfactory"]["selection"] == "uniform"
    assert (folder / "videos/observation.images.head_cam/chunk-000/file-000.mp4").is_file()
    assert not (folder.parent / "dataset").exists()
