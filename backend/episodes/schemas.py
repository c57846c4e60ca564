"""Episode bodies."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field, model_validator

from backend.kit.schemas import ReadSchema, WriteSchema


class SubtaskMarkerPublic(ReadSchema):
    name: str | None
    index: int
    t_s: float
    source: str


class EpisodePublic(ReadSchema):
    id: str
    robot_id: str
    task: str
    tutor_id: int | None
    mode: str
    policy_id: str | None = None
    policy_version: str | None = None
    status: str
    outcome: str | None
    seed: int
    started_at: dt.datetime
    ended_at: dt.datetime | None
    duration_s: float | None
    bytes: int | None
    sha256: str | None
    frame_count: int
    summary: dict[str, Any]
    markers: list[SubtaskMarkerPublic] = Field(default_factory=list)
    trim_start_s: float | None
    trim_end_s: float | None
    deleted: bool
    download_url: str | None


class EpisodesPublic(ReadSchema):
    items: list[EpisodePublic]
    total: int


class EpisodeTrim(WriteSchema):
    start_s: float = Field(ge=0, description="keep from this episode time [s]")
    end_s: float = Field(gt=0, description="keep up to this episode time [s]")

    @model_validator(mode="after")
    def _ordered(self) -> EpisodeTrim:
        if self.end_s <= self.start_s:
            raise ValueError("end_s must be greater than start_s")
        return self
