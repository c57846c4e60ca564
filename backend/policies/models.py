"""The policy registry: trained policies and their evaluations.

- ``policy``: one row per published ``artifacts/policies/{id}/`` folder (a checkpoint:
  weights, config.json, stats.json, metrics.json, loss.png). A ``train`` job registers
  exactly one (``job_id`` is unique), in the transaction that marks the job succeeded; a
  policy trained elsewhere (``dfactory train --url``) is uploaded and has no job.
  ``status`` is "active" until an admin retires it; a retired policy keeps its files and
  evaluations, it only leaves the default lists.
- ``policy_evaluation``: one row per evaluation run of a policy (an ``evaluate`` job
  records exactly one, ``job_id`` is unique): success rate with its 95 % Wilson interval,
  subtask completion rates, median time to success and the per-seed outcomes.
"""

from __future__ import annotations

import datetime as dt
import enum
from typing import Any

from sqlalchemy import JSON, Float, ForeignKey, Integer, String
from sqlalchemy.orm import Mapped, mapped_column

# The tables the foreign keys name, so the mappers configure where this module is imported
# alone (a worker that trains imports no other domain's models).
import backend.auth.models
import backend.datasets.models
import backend.fleet.models
import backend.jobs.models
import backend.rewards.models  # noqa: F401
from backend.db import Base, UTCDateTime, utcnow


class PolicyStatus(enum.StrEnum):
    active = "active"
    retired = "retired"


class Policy(Base):
    __tablename__ = "policy"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id"), index=True)
    # The action head ("chunk" | "flow") and the training objective ("bc", "awbc", …).
    head: Mapped[str] = mapped_column(String(16))
    objective: Mapped[str] = mapped_column(String(32))
    # The dataset trained on; None for an upload whose dataset is not in this registry.
    dataset_id: Mapped[str | None] = mapped_column(
        ForeignKey("dataset.id", ondelete="SET NULL"), nullable=True, index=True
    )
    reward_artifact_id: Mapped[str | None] = mapped_column(
        ForeignKey("reward_artifact.id", ondelete="SET NULL"), nullable=True
    )
    # The train job that produced it; None for an upload.
    job_id: Mapped[str | None] = mapped_column(ForeignKey("job.id"), unique=True, nullable=True)
    # The checkpoint's config.json (policy and training configuration).
    config: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    # The dfactory version (and git revision where known) that trained it.
    code_version: Mapped[str] = mapped_column(String(64), default="")
    # The checkpoint's metrics.json: steps, final losses, per-epoch train/val losses.
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    # Folder relative to the storage dir: artifacts/policies/{id}.
    checkpoint_path: Mapped[str] = mapped_column(String(512))
    status: Mapped[str] = mapped_column(String(16), default=PolicyStatus.active, index=True)
    created_by: Mapped[int | None] = mapped_column(
        ForeignKey("user.id", ondelete="SET NULL"), nullable=True
    )
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
    retired_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)


class PolicyEvaluation(Base):
    __tablename__ = "policy_evaluation"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    policy_id: Mapped[str] = mapped_column(ForeignKey("policy.id", ondelete="CASCADE"), index=True)
    # The evaluate job that ran it (unique: a rerun after a crash replaces its own row).
    job_id: Mapped[str | None] = mapped_column(ForeignKey("job.id"), unique=True, nullable=True)
    # The task evaluated on, by name.
    task: Mapped[str] = mapped_column(String(64))
    episodes: Mapped[int] = mapped_column(Integer)
    successes: Mapped[int] = mapped_column(Integer)
    success_rate: Mapped[float] = mapped_column(Float)
    # The 95 % Wilson interval of the success rate.
    ci_low: Mapped[float] = mapped_column(Float)
    ci_high: Mapped[float] = mapped_column(Float)
    # Median time to success [s] over the successful episodes; None when none succeeded.
    median_success_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    # {subtask name: fraction of episodes that completed it}.
    subtask_rates: Mapped[dict[str, float]] = mapped_column(JSON, default=dict)
    # [{"seed": int, "success": bool, "time_s": float | None, "subtasks": int}, …].
    per_seed: Mapped[list[dict[str, Any]]] = mapped_column(JSON, default=list)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
