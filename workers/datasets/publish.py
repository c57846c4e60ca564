"""Atomic publication of a dataset folder: build aside, then rename into place.

A dataset is built in ``{root}/.staging-{dataset_id}-{attempt}`` and renamed to
``{root}/{dataset_id}`` only by the attempt that owns the job, inside the transaction that
registers it, so a crash leaves either the previous state or the complete dataset, never
half of one. The dataset id is derived from the job id, so every attempt of a job builds the
same dataset, and a re-run replaces a folder an earlier, interrupted attempt left behind.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

STAGING_PREFIX = ".staging-"
TRASH_PREFIX = ".trash-"
_NAMESPACE = uuid.UUID("6f1c2a3e-0d6b-4c55-9a57-3b1f0e2d9c41")


def dataset_id_for(job_id: str) -> str:
    """The dataset id of the job's dataset: the same for every attempt of the job."""
    return str(uuid.uuid5(_NAMESPACE, job_id))


def staging_dir(root: Path, dataset_id: str, attempt: int) -> Path:
    """A new, empty folder to build attempt ``attempt`` of the dataset in.

    Leftovers of earlier attempts of the same dataset (staging or trash) are removed first.
    """
    root.mkdir(parents=True, exist_ok=True)
    for prefix in (STAGING_PREFIX, TRASH_PREFIX):
        for old in root.glob(f"{prefix}{dataset_id}-*"):
            shutil.rmtree(old, ignore_errors=True)
    path = root / f"{STAGING_PREFIX}{dataset_id}-{attempt}"
    path.mkdir()
    return path


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def make_durable(staging: Path) -> None:
    """fsync every file of ``staging`` and the folder itself (before it is published)."""
    for child in staging.iterdir():
        _fsync(child)
    _fsync(staging)


def publish_dir(staging: Path, final: Path) -> None:
    """Rename the durable ``staging`` to ``final``, replacing what is there."""
    trash = None
    if final.exists():
        trash = final.with_name(f"{TRASH_PREFIX}{final.name}-{uuid.uuid4().hex[:8]}")
        os.rename(final, trash)
    os.rename(staging, final)
    _fsync(final.parent)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)
