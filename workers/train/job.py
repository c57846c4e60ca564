"""The body of the ``train`` job: a published dataset in, one registered policy out.

The run trains in ``{artifacts}/policies/.work-{policy_id}/``, a folder every attempt of
the job shares: the trainer checkpoints there every ``checkpoint_every`` steps, so an
attempt that starts after a worker died (SIGKILL, out of memory, a reboot) resumes from the
last checkpoint instead of step 0. The finished policy folder is copied to a staging folder
and made durable; `run_job`'s final transaction renames it to
``{artifacts}/policies/{policy_id}`` and inserts its ``policy`` row, so a job has exactly
one policy, however often it ran. The policy id is derived from the job id.

Progress (step, epoch, train/val loss) goes to the job row as it trains: ``progress`` and
``message``, and the loss history so far in ``result`` (the /policies page plots it).
Cancelling the job stops the trainer at its next step.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import uuid
from functools import cache
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend import __version__
from backend.db import session_scope
from backend.jobs.errors import JobCancelled, JobStopped
from backend.jobs.models import Job
from backend.policies import repository
from backend.policies.models import Policy, PolicyStatus
from workers.datasets.publish import make_durable, publish_dir, staging_dir
from workers.runtime import JobContext, JobInputError, JobOutcome
from workers.train.configuration import PolicyConfig, TrainConfig

POLICIES_SUBDIR = "policies"
WORK_PREFIX = ".work-"
_NAMESPACE = uuid.UUID("3c0f8e5a-7a41-4d8e-b0c6-2f9d1e6a5b17")
_REPO = Path(__file__).resolve().parents[2]


def policy_id_for(job_id: str) -> str:
    """The id of the job's policy: the same for every attempt of the job."""
    return str(uuid.uuid5(_NAMESPACE, job_id))


@cache
def code_version() -> str:
    """The dfactory version, with the git revision (and ``+dirty``) when run from a clone."""
    try:
        rev = subprocess.run(
            ["git", "-C", str(_REPO), "describe", "--always", "--dirty=+dirty"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__} ({rev})"[:64] if rev else __version__


def progress_message(record: dict[str, Any]) -> str:
    """``step 400/2000, epoch 3, train loss 0.21, val loss 0.25``."""
    parts = [f"step {record['step']}/{record['steps']}", f"epoch {record['epoch']}"]
    for key in ("train_loss", "val_loss"):
        value = record.get(key)
        if isinstance(value, float):
            parts.append(f"{key.replace('_', ' ')} {value:.4g}")
    return ", ".join(parts)


class JobReporter:
    """The trainer's ``progress`` and ``should_stop`` callbacks for one job attempt.

    ``progress`` (after every epoch) records the epoch's losses on the job row, with the
    history so far as the partial result. ``should_stop`` (before every step) renews the
    heartbeat every `BEAT_INTERVAL_S`, so a long epoch does not look like a dead worker and
    a cancel is noticed within seconds. A report that finds the job cancelled (or taken
    over) is remembered rather than raised inside the trainer: ``should_stop`` then answers
    True, the trainer stops before its next step, and `raise_if_stopped` raises it.
    """

    BEAT_INTERVAL_S = 2.0

    def __init__(
        self, ctx: JobContext, policy_id: str, steps: int, history: list[dict[str, Any]]
    ) -> None:
        self.ctx = ctx
        self.policy_id = policy_id
        self.steps = steps
        # Epochs an earlier attempt reported (the partial result it left); a resumed run
        # reports only its new ones.
        self.history = history
        self.fraction = 0.0
        self.message = "training"
        self.stopped: JobStopped | None = None
        self._last_beat = time.monotonic()

    def progress(self, record: Any) -> None:
        row = dict(record.to_dict())
        self.history = [h for h in self.history if int(h.get("step", 0)) < row["step"]]
        self.history.append(row)
        self.fraction = 0.99 * row["step"] / max(self.steps, 1)
        self.message = progress_message(row)
        partial = {"policy_id": self.policy_id, "progress": row, "history": self.history}
        self._report(force=True, result=partial)

    def should_stop(self) -> bool:
        if self.stopped is None and time.monotonic() - self._last_beat >= self.BEAT_INTERVAL_S:
            self._report(force=True)
        return self.stopped is not None

    def _report(self, *, force: bool, result: dict[str, Any] | None = None) -> None:
        self._last_beat = time.monotonic()
        try:
            self.ctx.report(self.fraction, self.message, force=force, result=result)
        except JobStopped as exc:
            self.stopped = exc

    def raise_if_stopped(self) -> None:
        if self.stopped is not None:
            raise self.stopped


def partial_history(ctx: JobContext) -> list[dict[str, Any]]:
    """The loss history an earlier attempt of the job left as its partial result."""
    for db in session_scope(ctx.sessions):
        job = db.get(Job, ctx.job_id)
        result = (job.result if job is not None else None) or {}
    rows = result.get("history") if isinstance(result, dict) else None
    return [dict(r) for r in rows if isinstance(r, dict)] if isinstance(rows, list) else []


def run_train_job(ctx: JobContext) -> JobOutcome:
    """Train the job's policy; see the module docstring.

    Raises JobInputError for a dataset that cannot be read, and what the trainer raises
    (ValueError for data the configuration cannot train on: the job fails with it).
    """
    from workers.datasets.training_view import load_training_frames
    from workers.train import trainer

    params = ctx.params
    policy_config = PolicyConfig.from_dict(dict(params["policy"]))
    train_config = TrainConfig.from_dict(dict(params["train"]))
    policy_id = policy_id_for(ctx.job_id)
    root = ctx.settings.artifacts_dir / POLICIES_SUBDIR
    work = root / f"{WORK_PREFIX}{policy_id}"
    dataset_dir = ctx.settings.storage_dir / str(params["dataset_path"])
    ctx.report(0.0, f"reading dataset {params['dataset_id']}", force=True)
    try:
        frames = load_training_frames(dataset_dir)
    except (OSError, ValueError, KeyError) as exc:
        raise JobInputError(f"dataset {params['dataset_id']} cannot be read: {exc}") from exc

    ctx.report(0.0, f"training on {frames.frame_count} frames", force=True)
    work.mkdir(parents=True, exist_ok=True)
    reporter = JobReporter(ctx, policy_id, train_config.steps, partial_history(ctx))
    try:
        try:
            result = trainer.train(
                policy_config,
                train_config,
                frames,
                work,
                progress=reporter.progress,
                should_stop=reporter.should_stop,
                resume=True,
            )
        except trainer.TrainingCancelled:
            reporter.raise_if_stopped()
            raise
        reporter.raise_if_stopped()
    except JobCancelled:
        shutil.rmtree(work, ignore_errors=True)
        raise
    except ValueError:
        # The dataset cannot train this configuration (a missing column or reward): an
        # attempt after a fix starts over.
        shutil.rmtree(work, ignore_errors=True)
        raise

    staging = staging_dir(root, policy_id, ctx.attempt)
    try:
        shutil.copytree(Path(result.checkpoint_dir), staging, dirs_exist_ok=True)
        make_durable(staging)
        config = read_json_object(staging / "config.json")
        metrics = read_json_object(staging / "metrics.json")
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / policy_id
    relative = final.relative_to(ctx.settings.storage_dir).as_posix()
    history = [dict(r) for r in result.history]

    def publish(db: Session) -> None:
        publish_dir(staging, final)
        job = db.get(Job, ctx.job_id)
        repository.register_policy(
            db,
            Policy(
                id=policy_id,
                name=str(params["name"]),
                task_id=int(params["task_id"]),
                head=policy_config.head,
                objective=train_config.objective,
                dataset_id=params["dataset_id"],
                reward_artifact_id=params.get("reward_artifact_id"),
                job_id=ctx.job_id,
                config=config,
                code_version=code_version(),
                metrics=metrics,
                checkpoint_path=relative,
                status=PolicyStatus.active,
                created_by=None if job is None else job.created_by_id,
            ),
        )
        # Published: the resumable states are no longer needed.
        shutil.rmtree(work, ignore_errors=True)

    summary = {k: v for k, v in dict(result.metrics).items() if k != "history"}
    return JobOutcome(
        result={
            "policy_id": policy_id,
            "path": relative,
            "steps": int(result.steps_done),
            "resumed_from_step": result.resumed_from_step,
            "metrics": summary,
            "history": history,
        },
        publish=publish,
        discard=lambda: shutil.rmtree(staging, ignore_errors=True),
    )


def read_json_object(path: Path) -> dict[str, Any]:
    """A JSON object file of the policy folder ({} when absent)."""
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    return data if isinstance(data, dict) else {}
