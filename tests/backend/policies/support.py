"""Rows and folders for the policy tests: a published dataset, a policy with a checkpoint."""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend.config import Settings
from backend.datasets.models import Dataset
from backend.db import utcnow
from backend.fleet.service import get_task_by_name
from backend.jobs.models import Job, JobKind, JobStatus
from backend.policies.models import Policy, PolicyStatus
from workers.train.configuration import PolicyConfig, TrainConfig

TASK = "pick_place"
HISTORY = [
    {"epoch": 1, "step": 50, "train_loss": 0.9, "val_loss": 1.0},
    {"epoch": 2, "step": 100, "train_loss": 0.5, "val_loss": 0.7},
]


def make_dataset(db: Session, task: str = TASK, *, path: str | None = None) -> Dataset:
    """A dataset row published by a succeeded job (no files unless the test writes them)."""
    now = utcnow()
    job = Job(
        id=str(uuid.uuid4()),
        kind=JobKind.velocity_normalization,
        status=JobStatus.succeeded,
        params={},
        created_at=now,
        finished_at=now,
    )
    dataset_id = str(uuid.uuid4())
    dataset = Dataset(
        id=dataset_id,
        name=f"{task} test",
        task_id=get_task_by_name(db, task).id,
        job_id=job.id,
        episode_count=4,
        frame_count=400,
        path=path or f"artifacts/datasets/{dataset_id}",
        manifest={},
    )
    db.add(job)
    db.flush()
    db.add(dataset)
    db.commit()
    return dataset


def checkpoint_files(head: str = "chunk", objective: str = "bc") -> dict[str, bytes]:
    """The files of a small checkpoint folder, as the trainer lays it out."""
    config: dict[str, Any] = {
        "format": "dfactory.policy/1",
        "model_file": "model.safetensors",
        "policy": PolicyConfig(head=head, hidden_dim=32).to_dict(),  # type: ignore[arg-type]
        "train": TrainConfig(steps=100, objective=objective).to_dict(),  # type: ignore[arg-type]
        "features": {},
        "dataset": {"dataset_id": None, "task": TASK, "name": "elsewhere"},
        "code_version": {"dfactory": "0.1.0", "torch": "2.13.0"},
    }
    return {
        "config.json": json.dumps(config).encode(),
        "model.safetensors": bytes(range(256)) * 40,
        "stats.json": b"{}",
        "metrics.json": json.dumps({"steps": 100, "history": HISTORY}).encode(),
    }


def make_policy(
    db: Session,
    settings: Settings,
    *,
    task: str = TASK,
    head: str = "chunk",
    objective: str = "bc",
    dataset: Dataset | None = None,
    status: PolicyStatus = PolicyStatus.active,
) -> Policy:
    """A registered policy with its checkpoint folder under the storage dir."""
    policy_id = str(uuid.uuid4())
    folder = settings.artifacts_dir / "policies" / policy_id
    folder.mkdir(parents=True)
    files = checkpoint_files(head, objective)
    for name, data in files.items():
        (folder / name).write_bytes(data)
    policy = Policy(
        id=policy_id,
        name=f"{task} {head} {objective}",
        task_id=get_task_by_name(db, task).id,
        head=head,
        objective=objective,
        dataset_id=None if dataset is None else dataset.id,
        config=json.loads(files["config.json"]),
        code_version="test",
        metrics=json.loads(files["metrics.json"]),
        checkpoint_path=folder.relative_to(settings.storage_dir).as_posix(),
        status=status,
        created_at=utcnow(),
    )
    db.add(policy)
    db.commit()
    return policy


def evaluation_result(successes: int, episodes: int = 10, task: str = TASK) -> dict[str, Any]:
    rate = successes / episodes
    return {
        "task": task,
        "episodes": episodes,
        "successes": successes,
        "success_rate": rate,
        "ci_low": max(0.0, rate - 0.2),
        "ci_high": min(1.0, rate + 0.2),
        "median_success_s": 6.5 if successes else None,
        "subtask_rates": {"pick": min(1.0, rate + 0.1), "place": rate},
        "per_seed": [
            {"seed": 1000 + k, "success": k < successes, "time_s": 6.5 if k < successes else None}
            for k in range(episodes)
        ],
    }


def write_dir(folder: Path, files: dict[str, bytes]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return folder
