"""Request and response bodies of the job endpoints.

``params`` is checked against the schema of the job's kind when the job is submitted; the
stored params are the validated ones, with defaults filled in and inputs resolved (for
velocity normalization: the episode filter resolved to ``episode_ids``).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field

from backend.jobs.models import JobKind, JobStatus
from kit.schemas import ReadSchema, WriteSchema


class JobSubmit(WriteSchema):
    kind: JobKind
    params: dict[str, Any] = Field(
        default_factory=dict, description="parameters of the kind (see the kind's schema)"
    )


class JobPublic(ReadSchema):
    id: str
    kind: JobKind
    status: JobStatus
    progress: float = Field(description="0-1 while running, 1 once succeeded")
    message: str
    params: dict[str, Any]
    result: dict[str, Any] | None
    error: str | None
    attempts: int
    created_by_id: int | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    heartbeat_at: dt.datetime | None


class JobsPublic(ReadSchema):
    items: list[JobPublic]
    total: int
