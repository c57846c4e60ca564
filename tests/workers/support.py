"""Test data and processes for the job system: recorded episodes in SQL, a real worker."""

from __future__ import annotations

import contextlib
import datetime as dt
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.config import Settings
from backend.episodes.models import Episode, EpisodeStatus
from backend.fleet.models import Robot, Task
from backend.jobs.models import Job
from workers.celery_app import make_celery
from workers.datasets.synthetic import record_synthetic_episodes

TASK = "synthetic_pick_place"
STARTED_AT = dt.datetime(2025, 2, 3, 9, 0, tzinfo=dt.UTC)


def make_task(db: Session, name: str = TASK) -> Task:
    task = Task(name=name, title=name.replace("_", " "), subtasks=["pick", "place"], rubric=[])
    robot = db.get(Robot, "s00r00") or Robot(id="s00r00", shard=0, allowed_tasks=[])
    db.add_all([task, robot])
    db.commit()
    return task


def register_episodes(
    db: Session,
    task: Task,
    tutor: User,
    file_paths: list[str],
    *,
    started_at: dt.datetime = STARTED_AT,
    outcome: str = "success",
    mode: str = "teleop",
) -> list[str]:
    """One finished ``episode`` row per file path (relative to the storage dir)."""
    ids = []
    for k, path in enumerate(file_paths):
        episode_id = Path(path).name.removesuffix(".mcap")
        start = started_at + dt.timedelta(minutes=k)
        db.add(
            Episode(
                id=episode_id,
                robot_id="s00r00",
                task_id=task.id,
                tutor_id=tutor.id,
                status=EpisodeStatus.finished,
                outcome=outcome,
                mode=mode,
                started_at=start,
                ended_at=start + dt.timedelta(seconds=30),
                file_path=path,
            )
        )
        ids.append(episode_id)
    db.commit()
    return ids


def record_episodes(
    db: Session, settings: Settings, task: Task, tutor: User, n: int, seed: int = 0
) -> list[str]:
    """Record ``n`` synthetic demonstrations with the real recorder and register them."""
    files = record_synthetic_episodes(settings.episodes_dir, n, seed=seed, started_at=STARTED_AT)
    return register_episodes(db, task, tutor, [f"episodes/{f.relpath}" for f in files])


def worker_env(settings: Settings, **overrides: str) -> dict[str, str]:
    """The environment of a worker for the test's database, Redis and storage."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    env.update(
        DFACTORY_ENVIRONMENT="test",
        DFACTORY_DATABASE_URL=settings.database_url,
        DFACTORY_REDIS_URL=str(settings.redis_url),
        DFACTORY_STORAGE_DIR=str(settings.storage_dir),
    )
    env.update(overrides)
    return env


def start_worker(settings: Settings, **env: str) -> subprocess.Popen[bytes]:
    """Start `dfactory worker` in its own process group; returns once it answers a ping."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli", "worker", "--concurrency", "1"],
        env=worker_env(settings, **env),
        start_new_session=True,
    )
    control = make_celery(str(settings.redis_url)).control
    deadline = time.monotonic() + 30
    while not control.ping(timeout=0.3):
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_worker(proc)
            raise RuntimeError(f"the worker did not start (exit status {proc.returncode})")
    return proc


def stop_worker(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> None:
    """Signal the worker's whole process group and wait for it (SIGKILL after 15 s)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@contextlib.contextmanager
def running_worker(settings: Settings, **env: str) -> Iterator[subprocess.Popen[bytes]]:
    proc = start_worker(settings, **env)
    try:
        yield proc
    finally:
        stop_worker(proc)


def wait_for_job(
    http: httpx.Client, job_id: str, headers: dict[str, str], timeout_s: float = 60.0
) -> dict[str, object]:
    """Poll ``GET /api/jobs/{id}`` until the job has ended; returns its body."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        body: dict[str, object] = http.get(f"/api/jobs/{job_id}", headers=headers).json()
        if body["status"] in ("succeeded", "failed", "cancelled"):
            return body
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not end within {timeout_s} s: {body}")


def job_row(db: Session, job_id: str) -> Job:
    db.expire_all()
    job = db.get(Job, job_id)
    assert job is not None
    return job
