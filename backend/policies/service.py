"""Policy rules for the API: the registry's lists and detail, retiring, downloading a
checkpoint as a tar stream, and registering a checkpoint trained elsewhere."""

from __future__ import annotations

import json
import re
import shutil
import tarfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.auth.models import User
from backend.datasets import service as datasets_service
from backend.datasets.models import Dataset
from backend.db import utcnow
from backend.fleet import service as fleet_service
from backend.fleet.models import Task
from backend.policies import repository
from backend.policies import schemas as s
from backend.policies.models import Policy, PolicyEvaluation, PolicyStatus
from backend.rewards.models import RewardArtifact
from kit.errors import Conflict, InvalidInput, NotFound
from kit.pagination import PageParams
from workers.datasets.publish import make_durable, publish_dir, staging_dir

POLICIES_SUBDIR = "policies"
# Files a checkpoint folder may hold (what ``workers.train.checkpoint`` writes).
MODEL_FILES = ("model.safetensors", "model.pt")
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
_MAX_MEMBERS = 64
_CHUNK_BYTES = 1 << 20


# --- reading -------------------------------------------------------------------------------


def get_policy(db: Session, policy_id: str) -> Policy:
    """Raises NotFound when there is no policy with that id."""
    policy = db.get(Policy, policy_id)
    if policy is None:
        raise NotFound(f"no policy with id {policy_id!r}")
    return policy


def _task_names(db: Session, task_ids: set[int]) -> dict[int, str]:
    if not task_ids:
        return {}
    return dict(db.execute(select(Task.id, Task.name).where(Task.id.in_(task_ids))).all())


def _latest_evaluations(db: Session, policy_ids: list[str]) -> dict[str, PolicyEvaluation]:
    if not policy_ids:
        return {}
    rows = db.scalars(
        select(PolicyEvaluation)
        .where(PolicyEvaluation.policy_id.in_(policy_ids))
        .order_by(PolicyEvaluation.created_at, PolicyEvaluation.id)
    )
    return {row.policy_id: row for row in rows}  # the newest wins


def _public(policy: Policy, task_name: str, latest: PolicyEvaluation | None) -> dict[str, Any]:
    return {
        **{c.key: getattr(policy, c.key) for c in Policy.__table__.columns},
        "task": task_name,
        "latest_evaluation": (
            None if latest is None else s.EvaluationSummary.model_validate(latest)
        ),
    }


def list_policies(
    db: Session, page: PageParams, *, task: str | None = None, status: PolicyStatus | None = None
) -> s.PoliciesPublic:
    """Policies, newest first, optionally of one task (by name) and one status.

    Raises NotFound for an unknown task."""
    query = select(Policy)
    if task is not None:
        query = query.where(Policy.task_id == fleet_service.get_task_by_name(db, task).id)
    if status is not None:
        query = query.where(Policy.status == status.value)
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    ordered = query.order_by(Policy.created_at.desc(), Policy.id)
    rows = list(db.scalars(ordered.limit(page.limit).offset(page.offset)))
    names = _task_names(db, {p.task_id for p in rows})
    latest = _latest_evaluations(db, [p.id for p in rows])
    items = [
        s.PolicyPublic.model_validate(_public(p, names.get(p.task_id, ""), latest.get(p.id)))
        for p in rows
    ]
    return s.PoliciesPublic(items=items, total=total)


def policy_detail(db: Session, policy: Policy) -> s.PolicyDetail:
    evaluations = repository.evaluations_of(db, policy.id)
    name = _task_names(db, {policy.task_id}).get(policy.task_id, "")
    body = _public(policy, name, evaluations[0] if evaluations else None)
    body["evaluations"] = [s.EvaluationPublic.model_validate(e) for e in evaluations]
    return s.PolicyDetail.model_validate(body)


def list_evaluations(db: Session, policy: Policy, page: PageParams) -> s.EvaluationsPublic:
    """The policy's evaluations, newest first."""
    query = select(PolicyEvaluation).where(PolicyEvaluation.policy_id == policy.id)
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = db.scalars(
        query.order_by(PolicyEvaluation.created_at.desc(), PolicyEvaluation.id.desc())
        .limit(page.limit)
        .offset(page.offset)
    )
    return s.EvaluationsPublic(
        items=[s.EvaluationPublic.model_validate(e) for e in rows], total=total
    )


# --- retiring ------------------------------------------------------------------------------


def retire_policy(db: Session, policy: Policy) -> Policy:
    """Mark the policy retired (its files and evaluations stay).

    Raises Conflict (409) when it is retired already."""
    if policy.status == PolicyStatus.retired:
        raise Conflict(
            f"policy {policy.id} was retired at {policy.retired_at}",
            detail={"status": policy.status, "expected": [PolicyStatus.active]},
        )
    policy.status = PolicyStatus.retired
    policy.retired_at = utcnow()
    db.flush()
    return policy


# --- downloading ---------------------------------------------------------------------------


def checkpoint_dir(storage_dir: Path, policy: Policy) -> Path:
    """The policy's folder. Raises NotFound when it has gone (or leads outside storage)."""
    root = storage_dir.resolve()
    folder = (root / policy.checkpoint_path).resolve()
    if not folder.is_relative_to(root) or not folder.is_dir():
        raise NotFound(f"the files of policy {policy.id} are missing")
    return folder


def tar_stream(folder: Path, prefix: str) -> Iterator[bytes]:
    """The files of ``folder`` as an uncompressed POSIX tar under ``prefix/``, in chunks of
    at most 1 MiB: a file is read while it is sent, never whole."""
    for path in sorted(folder.iterdir()):
        if not path.is_file():
            continue
        info = tarfile.TarInfo(f"{prefix}/{path.name}")
        stat = path.stat()
        info.size, info.mtime, info.mode = stat.st_size, int(stat.st_mtime), 0o644
        yield info.tobuf(format=tarfile.PAX_FORMAT)
        sent = 0
        with path.open("rb") as source:
            while sent < info.size and (chunk := source.read(min(_CHUNK_BYTES, info.size - sent))):
                sent += len(chunk)
                yield chunk
        if sent != info.size:
            raise OSError(f"{path} changed size while it was sent")
        remainder = info.size % tarfile.BLOCKSIZE
        if remainder:
            yield tarfile.NUL * (tarfile.BLOCKSIZE - remainder)
    # The end of the archive: two empty blocks.
    yield tarfile.NUL * (2 * tarfile.BLOCKSIZE)


# --- uploading -----------------------------------------------------------------------------


def _extract(tar_path: Path, into: Path) -> list[str]:
    """Extract the checkpoint files of the tar into ``into`` (flat); returns their names.

    Members are regular files at the top level or under one folder; anything else (links,
    devices, deeper paths, odd names) is refused. Raises InvalidInput."""
    names: list[str] = []
    try:
        with tarfile.open(tar_path, mode="r:*") as tar:
            members = tar.getmembers()
            if len(members) > _MAX_MEMBERS:
                raise InvalidInput(f"the tar holds {len(members)} entries; at most {_MAX_MEMBERS}")
            for member in members:
                parts = [p for p in member.name.split("/") if p not in ("", ".")]
                if member.isdir() and len(parts) <= 1:
                    continue
                name = parts[-1] if parts else ""
                if not member.isfile() or len(parts) > 2 or not _SAFE_NAME.fullmatch(name):
                    raise InvalidInput(
                        f"the tar entry {member.name!r} is not a checkpoint file; expected "
                        "plain files such as config.json and model.safetensors, at the top "
                        "level or in one folder"
                    )
                if name in names:
                    raise InvalidInput(f"the tar holds {name!r} twice")
                source = tar.extractfile(member)
                assert source is not None  # a regular file
                with source, (into / name).open("wb") as target:
                    shutil.copyfileobj(source, target, _CHUNK_BYTES)
                names.append(name)
    except tarfile.TarError as exc:
        raise InvalidInput(f"the body is not a readable tar archive: {exc}") from None
    return names


def _read_json(folder: Path, name: str) -> dict[str, Any]:
    try:
        data = json.loads((folder / name).read_text())
    except (OSError, ValueError) as exc:
        raise InvalidInput(f"{name} of the checkpoint is not readable JSON: {exc}") from None
    if not isinstance(data, dict):
        raise InvalidInput(f"{name} of the checkpoint must be a JSON object")
    return data


def checkpoint_summary(folder: Path, names: list[str]) -> dict[str, Any]:
    """Validate a checkpoint folder; returns its config, metrics, head, objective and task.

    Raises InvalidInput: no model file, no (or an invalid) config.json."""
    from backend.policies.training import build_configs

    if not any(m in names for m in MODEL_FILES):
        raise InvalidInput(f"the checkpoint has no model file; expected one of {MODEL_FILES}")
    if "config.json" not in names:
        raise InvalidInput("the checkpoint has no config.json")
    config = _read_json(folder, "config.json")
    policy_part, train_part = config.get("policy"), config.get("train")
    if not isinstance(policy_part, dict) or not isinstance(train_part, dict):
        raise InvalidInput(
            "config.json must hold the objects 'policy' and 'train' "
            "(workers.train.configuration's PolicyConfig and TrainConfig)"
        )
    policy, train = build_configs({**policy_part, **train_part})
    metrics = _read_json(folder, "metrics.json") if "metrics.json" in names else {}
    raw_dataset = config.get("dataset")
    dataset: dict[str, Any] = raw_dataset if isinstance(raw_dataset, dict) else {}
    task = dataset.get("task")
    versions = config.get("code_version")
    if isinstance(versions, dict):
        versions = " ".join(f"{k} {v}" for k, v in versions.items())
    return {
        "config": config,
        "metrics": metrics,
        "head": policy.head,
        "objective": train.objective,
        "task": task if isinstance(task, str) else None,
        "dataset_id": dataset.get("dataset_id"),
        "code_version": str(versions or ""),
    }


def register_upload(
    db: Session,
    storage_dir: Path,
    artifacts_dir: Path,
    tar_file: IO[bytes],
    meta: s.PolicyUpload,
    *,
    task_name: str | None,
    user: User,
) -> Policy:
    """Register a checkpoint trained elsewhere, sent as a tar of its folder.

    The folder is validated (config.json through the configuration dataclasses), then
    renamed into ``artifacts/policies/{id}`` and its row inserted; the caller commits.
    Raises InvalidInput for a bad archive or config, NotFound for an unknown task, dataset
    or reward artifact.
    """
    policy_id = str(uuid.uuid4())
    root = artifacts_dir / POLICIES_SUBDIR
    staging = staging_dir(root, policy_id, 1)
    try:
        tar_path = root / f".upload-{policy_id}.tar"
        with tar_path.open("wb") as out:
            shutil.copyfileobj(tar_file, out, _CHUNK_BYTES)
        try:
            names = _extract(tar_path, staging)
        finally:
            tar_path.unlink(missing_ok=True)
        summary = checkpoint_summary(staging, names)
        name = task_name or summary["task"]
        if not name:
            raise InvalidInput(
                "the checkpoint's config.json names no task; give it as ?task=",
                detail={"field": "task"},
            )
        task = fleet_service.get_task_by_name(db, name)
        dataset_id = meta.dataset_id
        if dataset_id is not None:
            datasets_service.get_dataset(db, dataset_id)
        else:
            # Trained on a copy of a dataset this registry published: link it.
            named = summary["dataset_id"]
            if isinstance(named, str) and db.get(Dataset, named) is not None:
                dataset_id = named
        if (
            meta.reward_artifact_id is not None
            and db.get(RewardArtifact, meta.reward_artifact_id) is None
        ):
            raise NotFound(f"no reward artifact with id {meta.reward_artifact_id!r}")
        make_durable(staging)
        final = root / policy_id
        policy = Policy(
            id=policy_id,
            name=meta.name or f"{task.name} {summary['head']} {summary['objective']} (upload)",
            task_id=task.id,
            head=summary["head"],
            objective=summary["objective"],
            dataset_id=dataset_id,
            reward_artifact_id=meta.reward_artifact_id,
            job_id=None,
            config=summary["config"],
            code_version=summary["code_version"][:64],
            metrics=summary["metrics"],
            checkpoint_path=final.relative_to(storage_dir).as_posix(),
            status=PolicyStatus.active,
            created_by=user.id,
            created_at=utcnow(),
        )
        repository.register_policy(db, policy)
        publish_dir(staging, final)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return policy
