"""Request and response bodies of the policy endpoints, and the params of the train job."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import ConfigDict, Field

from backend.kit.schemas import ReadSchema, WriteSchema
from backend.policies.models import PolicyStatus


class TrainJobParams(WriteSchema):
    """``params`` of a ``train`` job: the dataset, and any field of the policy and training
    configurations (``workers.train.configuration``: ``head``, ``horizon``, ``hidden_dim``…,
    ``objective``, ``steps``, ``batch_size``, ``lr``…) at the top level. Fields not given take
    the configurations' defaults; each is checked when the job is submitted."""

    # The configuration fields are checked by the torch-free dataclasses, which name the
    # bad field (``backend.policies.training``).
    model_config = ConfigDict(extra="allow", str_strip_whitespace=True, allow_inf_nan=False)

    dataset_id: str = Field(min_length=1, max_length=36, description="a published dataset")
    name: str | None = Field(default=None, min_length=1, max_length=128, description="policy")


class EvaluationSummary(ReadSchema):
    """An evaluation's headline numbers (the list shows the newest of each policy)."""

    id: int
    task: str
    episodes: int
    successes: int
    success_rate: float = Field(description="successes / episodes")
    ci_low: float = Field(description="95 % Wilson interval, low end")
    ci_high: float = Field(description="95 % Wilson interval, high end")
    median_success_s: float | None = Field(description="median time to success [s]")
    created_at: dt.datetime


class EvaluationPublic(EvaluationSummary):
    policy_id: str
    job_id: str | None
    subtask_rates: dict[str, float] = Field(description="subtask name → completion rate")
    per_seed: list[dict[str, Any]] = Field(description="one row per episode: seed, outcome…")


class EvaluationsPublic(ReadSchema):
    items: list[EvaluationPublic]
    total: int


class PolicyPublic(ReadSchema):
    id: str
    name: str
    task: str = Field(description="task name")
    task_id: int
    head: str = Field(description="chunk | flow")
    objective: str = Field(description="bc | awbc | filter")
    dataset_id: str | None = Field(description="null: trained on a dataset not registered here")
    reward_artifact_id: str | None
    job_id: str | None = Field(description="the train job; null for an uploaded policy")
    code_version: str
    metrics: dict[str, Any] = Field(description="steps, final and per-epoch train/val losses")
    checkpoint_path: str = Field(description="folder relative to the storage dir")
    status: PolicyStatus
    created_by: int | None
    created_at: dt.datetime
    retired_at: dt.datetime | None
    latest_evaluation: EvaluationSummary | None = Field(description="the newest evaluation")


class PolicyDetail(PolicyPublic):
    config: dict[str, Any] = Field(description="the checkpoint's config.json")
    evaluations: list[EvaluationPublic] = Field(description="newest first")


class PoliciesPublic(ReadSchema):
    items: list[PolicyPublic]
    total: int


class PolicyUpload(WriteSchema):
    """What ``POST /api/policies`` reads besides the tar (query parameters)."""

    name: str | None = Field(default=None, min_length=1, max_length=128)
    dataset_id: str | None = Field(default=None, min_length=1, max_length=36)
    reward_artifact_id: str | None = Field(default=None, min_length=1, max_length=36)
