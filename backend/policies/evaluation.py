"""The ``evaluate`` job's params, and the side-by-side comparison of policies' evaluations.

Torch-free and simulator-free: the API checks an evaluation request here and a worker runs
it (``workers.evaluate.job``). Seeds come from the held-out range (`sim_fleet.seeds`), so a
policy is never scored on a layout it could have been trained on, and two evaluations with
the same ``seed_start`` and ``episodes`` roll out the same layouts.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field, model_validator
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.fleet.models import Task
from backend.policies.models import Policy, PolicyEvaluation
from backend.policies.schemas import EvaluationSummary
from kit.errors import InvalidInput, NotFound
from kit.schemas import ReadSchema, WriteSchema
from sim_fleet.seeds import EVALUATION_SEED_START, EVALUATION_SEED_STOP
from sim_fleet.tasks.registry import TASKS

MAX_EPISODES = 10_000
MAX_ROBOTS = 100
MAX_COMPARED = 12


class EvaluateJobParams(WriteSchema):
    """``params`` of an ``evaluate`` job."""

    policy_id: str = Field(min_length=1, max_length=36, description="a registered policy")
    episodes: int = Field(default=100, ge=1, le=MAX_EPISODES, description="rollouts, one a seed")
    seed_start: int = Field(
        default=EVALUATION_SEED_START,
        ge=EVALUATION_SEED_START,
        lt=EVALUATION_SEED_STOP,
        description=f"first held-out layout seed (from 2^32 = {EVALUATION_SEED_START})",
    )
    task: str | None = Field(
        default=None, min_length=1, max_length=64, description="a task name; the policy's own"
    )
    robots: int = Field(default=10, ge=1, le=MAX_ROBOTS, description="robots simulated at once")

    @model_validator(mode="after")
    def _seeds_stay_held_out(self) -> EvaluateJobParams:
        if self.seed_start + self.episodes > EVALUATION_SEED_STOP:
            raise ValueError(
                f"seed_start + episodes must not pass {EVALUATION_SEED_STOP}, the end of the "
                "held-out seed range"
            )
        return self


def prepare_evaluate_params(db: Session, params: EvaluateJobParams) -> dict[str, Any]:
    """Resolve an ``evaluate`` job's policy and task; returns what the job row stores
    (the params with ``task`` filled in, plus ``checkpoint_path``).

    Raises:
        NotFound: no policy with that id.
        InvalidInput: a task the simulator has no definition of (listing those it has).
    """
    policy = db.get(Policy, params.policy_id)
    if policy is None:
        raise NotFound(f"no policy with id {params.policy_id!r}")
    task = params.task
    if task is None:
        row = db.get(Task, policy.task_id)
        assert row is not None  # a policy's task is a foreign key
        task = row.name
    if task not in TASKS:
        raise InvalidInput(
            f"task {task!r} has no simulation to evaluate in; expected one of {list(TASKS)}",
            detail=[
                {
                    "field": "params.task",
                    "message": f"expected one of {list(TASKS)}",
                    "type": "value_error",
                }
            ],
        )
    return {
        **params.model_dump(mode="json"),
        "task": task,
        "checkpoint_path": policy.checkpoint_path,
    }


# --- comparison ----------------------------------------------------------------------------


class ComparedEvaluation(EvaluationSummary):
    job_id: str | None
    subtask_rates: dict[str, float] = Field(description="subtask name → completion rate")
    seed_first: int | None = Field(description="lowest layout seed rolled out")
    seed_last: int | None = Field(description="highest layout seed rolled out")
    created_at: dt.datetime


class ComparedPolicy(ReadSchema):
    id: str
    name: str
    task: str = Field(description="the task the policy was trained for")
    head: str
    objective: str
    status: str
    evaluation: ComparedEvaluation | None = Field(description="its newest evaluation, if any")


class PolicyComparison(ReadSchema):
    items: list[ComparedPolicy] = Field(description="in the order asked for")
    subtasks: list[str] = Field(description="every subtask of the compared evaluations")
    same_seeds: bool = Field(
        description="whether every evaluation rolled out the same seeds (a like-for-like test)"
    )


def parse_ids(ids: str) -> list[str]:
    """Distinct policy ids from a comma-separated list, in order.

    Raises:
        InvalidInput: none, more than `MAX_COMPARED`, or an id longer than 36 characters.
    """
    parts = list(dict.fromkeys(p.strip() for p in ids.split(",") if p.strip()))
    bad = [p for p in parts if len(p) > 36]
    if not parts or len(parts) > MAX_COMPARED or bad:
        raise InvalidInput(
            f"ids: expected 1 to {MAX_COMPARED} comma-separated policy ids of at most 36 "
            f"characters, got {ids[:80]!r}",
            detail=[{"field": "ids", "message": "comma-separated policy ids", "type": "value"}],
        )
    return parts


def _compared(evaluation: PolicyEvaluation) -> ComparedEvaluation:
    seeds = [int(row["seed"]) for row in evaluation.per_seed if "seed" in row]
    return ComparedEvaluation.model_validate(
        {
            **{c.key: getattr(evaluation, c.key) for c in PolicyEvaluation.__table__.columns},
            "seed_first": min(seeds, default=None),
            "seed_last": max(seeds, default=None),
        }
    )


def compare_policies(db: Session, ids: list[str], task: str | None = None) -> PolicyComparison:
    """The newest evaluation (on ``task``, if given) of each policy, side by side.

    Raises:
        NotFound: one of the ids names no policy (listing which).
    """
    policies = {p.id: p for p in db.scalars(select(Policy).where(Policy.id.in_(ids)))}
    missing = [i for i in ids if i not in policies]
    if missing:
        raise NotFound(f"no policy with id {missing[0]!r}", detail={"missing": missing})
    query = select(PolicyEvaluation).where(PolicyEvaluation.policy_id.in_(ids))
    if task is not None:
        query = query.where(PolicyEvaluation.task == task)
    newest: dict[str, PolicyEvaluation] = {}
    for row in db.scalars(query.order_by(PolicyEvaluation.created_at, PolicyEvaluation.id)):
        newest[row.policy_id] = row  # the newest wins
    task_ids = {p.task_id for p in policies.values()}
    names = dict(db.execute(select(Task.id, Task.name).where(Task.id.in_(task_ids))).all())
    subtasks: list[str] = []
    items = []
    for policy_id in ids:
        policy = policies[policy_id]
        evaluation = newest.get(policy_id)
        compared = None if evaluation is None else _compared(evaluation)
        if compared is not None:
            subtasks += [n for n in compared.subtask_rates if n not in subtasks]
        items.append(
            ComparedPolicy(
                id=policy.id,
                name=policy.name,
                task=names.get(policy.task_id, ""),
                head=policy.head,
                objective=policy.objective,
                status=policy.status,
                evaluation=compared,
            )
        )
    ranges = {
        (i.evaluation.seed_first, i.evaluation.seed_last, i.evaluation.episodes)
        for i in items
        if i.evaluation is not None
    }
    return PolicyComparison(items=items, subtasks=subtasks, same_seeds=len(ranges) <= 1)
