"""The ``train`` job's params, checked without torch: the API process never imports it.

The policy and training configurations are the dataclasses of
``workers.train.configuration`` (plain Python), so a bad field is refused at submission
with a 422 naming it, exactly as the trainer would refuse it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from sqlalchemy.orm import Session

from backend.datasets import service as datasets_service
from backend.fleet.models import Task
from backend.policies.schemas import TrainJobParams
from kit.errors import InvalidInput
from workers.train.configuration import ConfigError, PolicyConfig, TrainConfig

POLICY_FIELDS = tuple(f.name for f in dataclasses.fields(PolicyConfig))
TRAIN_FIELDS = tuple(f.name for f in dataclasses.fields(TrainConfig))


def build_configs(fields: dict[str, Any]) -> tuple[PolicyConfig, TrainConfig]:
    """Split flat ``fields`` into the two configurations.

    Raises:
        InvalidInput: an unknown field (listing the valid ones) or an invalid value, with
            ``detail`` in the shape of request validation errors (``params.<field>``).
    """
    unknown = sorted(set(fields) - set(POLICY_FIELDS) - set(TRAIN_FIELDS))
    if unknown:
        raise InvalidInput(
            f"unknown train job parameter(s) {unknown}",
            detail=[
                {
                    "field": f"params.{name}",
                    "message": "unknown field; expected dataset_id, name or one of "
                    f"{[*POLICY_FIELDS, *TRAIN_FIELDS]}",
                    "type": "extra_forbidden",
                }
                for name in unknown
            ],
        )
    try:
        policy = PolicyConfig.from_dict({k: v for k, v in fields.items() if k in POLICY_FIELDS})
        train = TrainConfig.from_dict({k: v for k, v in fields.items() if k in TRAIN_FIELDS})
    except ConfigError as exc:
        raise InvalidInput(
            f"invalid params for a train job: {exc}",
            detail=[{"field": f"params.{exc.field}", "message": str(exc), "type": "value_error"}],
        ) from None
    return policy, train


def prepare_train_params(db: Session, params: TrainJobParams) -> dict[str, Any]:
    """Check a train job's dataset and configuration; returns what the job row stores:
    ``dataset_id``, ``dataset_path``, ``task``, ``task_id``, ``name``, ``reward_artifact_id``
    and the full ``policy`` and ``train`` configurations (defaults filled in).

    Raises:
        NotFound: no published dataset with that id.
        InvalidInput: a bad configuration field.
    """
    policy, train = build_configs(dict(params.model_extra or {}))
    dataset = datasets_service.get_dataset(db, params.dataset_id)
    task = db.get(Task, dataset.task_id)
    assert task is not None  # a dataset's task is a foreign key
    manifest = dataset.manifest or {}
    reward = manifest.get("reward_artifact_id") or (manifest.get("rewards") or {}).get("id")
    name = params.name or f"{task.name} {policy.head} {train.objective} {train.steps} steps"
    return {
        "dataset_id": dataset.id,
        "dataset_path": dataset.path,
        "task": task.name,
        "task_id": task.id,
        "name": name,
        "reward_artifact_id": reward if isinstance(reward, str) else None,
        "policy": policy.to_dict(),
        "train": train.to_dict(),
    }
