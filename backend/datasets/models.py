"""The ``dataset`` table: one row per published dataset artifact.

A dataset is written by exactly one job (``job_id`` is unique), so a job that runs twice
after a crash replaces its own dataset instead of adding a second one.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import JSON, ForeignKey, Integer, String
from sqlalchemy.orm import Mapped, mapped_column

from backend.db import Base, UTCDateTime, utcnow


class Dataset(Base):
    __tablename__ = "dataset"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    task_id: Mapped[int] = mapped_column(ForeignKey("task.id"), index=True)
    job_id: Mapped[str] = mapped_column(ForeignKey("job.id"), unique=True)
    episode_count: Mapped[int] = mapped_column(Integer)
    frame_count: Mapped[int] = mapped_column(Integer)
    # Folder relative to the storage dir: artifacts/datasets/{id}.
    path: Mapped[str] = mapped_column(String(512))
    # The dataset's manifest.json: parameters, task statistics, variance, per-episode rows.
    manifest: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
