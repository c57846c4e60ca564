"""Request and response bodies of the policy endpoints, and the params of the train job."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from pydantic import ConfigDict, Field, model_validator

from backend.policies.models import PolicyStatus
from kit.schemas import ReadSchema, WriteSchema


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


RobotId = Annotated[str, Field(min_length=1, max_length=32, description="e.g. s00-r003")]


class DeployRequest(WriteSchema):
    """``POST /api/policies/{id}/deploy``: robots by id, or a count of idle robots."""

    robots: list[RobotId] | None = Field(
        default=None, min_length=1, max_length=1000, description="robot ids"
    )
    count: int | None = Field(default=None, ge=1, le=1000, description="how many idle robots")
    task: str | None = Field(
        default=None, min_length=1, max_length=64, description="default: the policy's task"
    )

    @model_validator(mode="after")
    def _one_of(self) -> DeployRequest:
        if (self.robots is None) == (self.count is None):
            raise ValueError("give either robots (a list of ids) or count, not both")
        return self


class UndeployRequest(WriteSchema):
    """``POST /api/deployments/undeploy``: the robots to give back to the tutors."""

    robots: list[RobotId] = Field(min_length=1, max_length=1000, description="robot ids")


class DeployResult(ReadSchema):
    policy_id: str
    version: str = Field(description="digest of the checkpoint's files")
    task: str
    robots: list[str]


class UndeployResult(ReadSchema):
    robots: list[str]


class DeploymentPublic(ReadSchema):
    robot_id: str
    policy_id: str
    version: str
    task: str
    runner: str | None = Field(description="the policy runner driving it; null: none (holds)")
    lease_s: float | None = Field(description="seconds left on the runner's lease")
    deployed_at: dt.datetime


class PilotPublic(ReadSchema):
    runner: str
    online: bool
    robots: int
    heartbeat_age_s: float
    stats: dict[str, float] = Field(
        description="inference_ms_p50/p99, batch_robots_mean, staleness_ms_p50/p99, cpu_cores…"
    )


class DeploymentsPublic(ReadSchema):
    items: list[DeploymentPublic]
    pilots: list[PilotPublic]
