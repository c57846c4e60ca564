"""Reading and writing the policy tables, shared by the API and the train/evaluate jobs.

Both writers are idempotent by job id: a job that runs again after a crash updates the row
its earlier attempt wrote instead of adding a second one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.policies.models import Policy, PolicyEvaluation
from kit.errors import NotFound

# The fields an evaluation result carries, as ``record_evaluation`` reads them.
EVALUATION_FIELDS = (
    "task",
    "episodes",
    "successes",
    "success_rate",
    "ci_low",
    "ci_high",
    "median_success_s",
    "subtask_rates",
    "per_seed",
)


def register_policy(db: Session, policy: Policy) -> Policy:
    """Insert ``policy``, or update the one its job registered before (same ``job_id``)."""
    row = None
    if policy.job_id is not None:
        row = db.scalar(select(Policy).where(Policy.job_id == policy.job_id))
    if row is None:
        db.add(policy)
        db.flush()
        return policy
    for name in (
        "name",
        "task_id",
        "head",
        "objective",
        "dataset_id",
        "reward_artifact_id",
        "config",
        "code_version",
        "metrics",
        "checkpoint_path",
    ):
        setattr(row, name, getattr(policy, name))
    db.flush()
    return row


def policy_of_job(db: Session, job_id: str) -> Policy | None:
    """The policy a train job registered, if any."""
    return db.scalar(select(Policy).where(Policy.job_id == job_id))


def record_evaluation(
    db: Session, policy_id: str, job_id: str | None, result: Mapping[str, Any] | Any
) -> PolicyEvaluation:
    """Store one evaluation of a policy, in the caller's transaction (it only flushes).

    ``result`` is a mapping (or a dataclass) with:

    - ``task`` (str): the task name evaluated on;
    - ``episodes`` (int), ``successes`` (int): rollouts run and how many succeeded;
    - ``success_rate`` (float in [0, 1]), ``ci_low``, ``ci_high`` (float): the rate and its
      95 % Wilson interval;
    - ``median_success_s`` (float | None): median time to success [s] of the successful
      episodes, None when none succeeded;
    - ``subtask_rates`` (dict[str, float]): per subtask name, the fraction of episodes that
      completed it;
    - ``per_seed`` (list[dict]): one JSON-able row per episode, e.g.
      ``{"seed": 1000, "success": True, "time_s": 7.2, "subtasks": 2}``.

    Idempotent by ``job_id``: a rerun of the same evaluate job replaces its row. Call it in
    the transaction that marks the job succeeded (``run_job``'s ``on_success``).

    Raises:
        NotFound: no policy with that id.
        ValueError: a field is missing from ``result``.
    """
    if db.get(Policy, policy_id) is None:
        raise NotFound(f"no policy with id {policy_id!r}")
    if dataclasses.is_dataclass(result) and not isinstance(result, type):
        result = dataclasses.asdict(result)
    if not isinstance(result, Mapping):
        raise ValueError(f"an evaluation result is a mapping or a dataclass, not {result!r}")
    missing = [name for name in EVALUATION_FIELDS if name not in result]
    if missing:
        raise ValueError(f"evaluation result lacks {missing}; expected {list(EVALUATION_FIELDS)}")
    values: dict[str, Any] = {
        "task": str(result["task"]),
        "episodes": int(result["episodes"]),
        "successes": int(result["successes"]),
        "success_rate": float(result["success_rate"]),
        "ci_low": float(result["ci_low"]),
        "ci_high": float(result["ci_high"]),
        "median_success_s": (
            None if result["median_success_s"] is None else float(result["median_success_s"])
        ),
        "subtask_rates": {str(k): float(v) for k, v in dict(result["subtask_rates"]).items()},
        "per_seed": [dict(row) for row in result["per_seed"]],
    }
    row = None
    if job_id is not None:
        row = db.scalar(select(PolicyEvaluation).where(PolicyEvaluation.job_id == job_id))
    if row is None:
        row = PolicyEvaluation(policy_id=policy_id, job_id=job_id, **values)
        db.add(row)
    else:
        row.policy_id = policy_id
        for name, value in values.items():
            setattr(row, name, value)
    db.flush()
    return row


def evaluations_of(db: Session, policy_id: str) -> list[PolicyEvaluation]:
    """The policy's evaluations, newest first."""
    query = (
        select(PolicyEvaluation)
        .where(PolicyEvaluation.policy_id == policy_id)
        .order_by(PolicyEvaluation.created_at.desc(), PolicyEvaluation.id.desc())
    )
    return list(db.scalars(query))
