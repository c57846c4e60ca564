"""``dfactory render`` and ``dfactory export lerobot`` as subprocesses against a test
database and storage: a trimmed episode renders only its kept span, an export built from a
task's episodes holds the trimmed span with its video, and a bad filter writes nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import av
import httpx
import pyarrow.parquet as pq
import redis
from sqlalchemy.orm import Session

from backend.config import Settings
from bots.demonstrations import announce, record_demonstrations, wait_until_registered
from tests.factories import bearer, make_user, token_for
from tests.services import ApiServer

TASK = "pick_place"
TRIM_S = (1.0, 4.0)


def dfactory(settings: Settings, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    env.update(
        DFACTORY_DATABASE_URL=str(settings.database_url),
        DFACTORY_STORAGE_DIR=str(settings.storage_dir),
        MUJOCO_GL="egl",
    )
    return subprocess.run(
        [sys.executable, "-m", "cli", *args], capture_output=True, text=True, env=env, timeout=300
    )


def frame_times(path: Path) -> tuple[list[float], float]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        times = [float(f.pts * f.time_base) for f in container.decode(stream)]
        assert stream.average_rate is not None
        return times, float(stream.average_rate)


def test_render_and_export_commands_honour_trims_and_refuse_a_bad_filter(
    api: ApiServer,
    http: httpx.Client,
    db: Session,
    settings: Settings,
    redis_client: redis.Redis,
    tmp_path: Path,
) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    demos = record_demonstrations(settings.storage_dir, 2, [TASK], [None], seed=5)
    announce(redis_client, demos)
    wait_until_registered(api.url, admin, [d.episode_id for d in demos])
    trimmed = demos[0].episode_id
    start_s, end_s = TRIM_S
    response = http.post(
        f"/api/episodes/{trimmed}/trim", headers=admin, json={"start_s": start_s, "end_s": end_s}
    )
    assert response.status_code == 200, response.text

    out = tmp_path / "head.mp4"
    done = dfactory(settings, "render", trimmed, "--out", str(out), "--fps", "5")
    assert done.returncode == 0, done.stderr
    times, fps = frame_times(out)
    # 1 s .. 4 s of a 50 Hz recording at 5 fps: 3 s of video, both ends shown.
    assert fps == 5 and len(times) == 16
    done = dfactory(settings, "render", trimmed, "--camera", "left_wrist_cam", "--fps", "2")
    assert done.returncode == 0, done.stderr
    videos = http.get(f"/api/episodes/{trimmed}", headers=admin).json()["videos"]
    assert list(videos) == ["left_wrist_cam"]
    assert http.get(videos["left_wrist_cam"], headers=admin).status_code == 200

    refused = dfactory(
        settings,
        "export",
        "lerobot",
        "--task",
        TASK,
        "--outcome",
        "nope",
        "--out",
        str(tmp_path / "x"),
    )
    assert refused.returncode == 2 and "matches none" in refused.stderr
    assert not (tmp_path / "x").exists()

    export = tmp_path / "lerobot"
    args = ["export", "lerobot", "--task", TASK, "--rate", "raw", "--rate-hz", "10"]
    args += ["--with-videos", "--camera", "head_cam", "--width", "32", "--height", "32"]
    done = dfactory(settings, *args, "--out", str(export))
    assert done.returncode == 0, done.stderr
    assert "with 1 videos" in done.stdout
    info = json.loads((export / "meta/info.json").read_text())
    assert info["total_episodes"] == 2 and info["fps"] == 10
    episodes = pq.read_table(export / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    lengths = {row["episode_id"]: row["length"] for row in episodes}
    assert lengths[trimmed] == 31  # 1 s .. 4 s at 10 Hz
    times, fps = frame_times(export / "videos/observation.images.head_cam/chunk-000/file-000.mp4")
    assert fps == 10 and len(times) == info["total_frames"]
    assert not list(tmp_path.glob(".export-*"))
