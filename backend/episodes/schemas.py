"""Episode bodies."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from kit.schemas import ReadSchema, WriteSchema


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
    tutor_name: str | None = Field(
        default=None,
        description="the tutor's username, for supervisors and admins (and a tutor's own "
        "episodes); null for labelers, who label blind",
    )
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
    videos: dict[str, str] = Field(
        default_factory=dict,
        description="camera → URL of its rendered MP4 (a render job); on the detail only",
    )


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


# The cameras of the Sonny model (`sim_fleet.robot.model.CAMERA_NAMES`).
CameraName = Literal["head_cam", "left_wrist_cam", "right_wrist_cam"]
CAMERAS: tuple[CameraName, ...] = ("head_cam", "left_wrist_cam", "right_wrist_cam")


class RenderJobParams(WriteSchema):
    """``params`` of a ``render`` job: an episode's cameras rendered from its recorded
    states to MP4 at ``fps`` [Hz] and ``width``×``height`` [px]."""

    episode_id: str = Field(min_length=1, max_length=64)
    cameras: list[CameraName] = Field(
        default_factory=lambda: list(CAMERAS),
        min_length=1,
        max_length=3,
    )
    fps: int = Field(default=10, ge=1, le=30, description="video frame rate [Hz]")
    width: int = Field(default=320, ge=16, le=640, multiple_of=2, description="[px], even")
    height: int = Field(default=240, ge=16, le=640, multiple_of=2, description="[px], even")

    @field_validator("cameras")
    @classmethod
    def _distinct(cls, cameras: list[CameraName]) -> list[CameraName]:
        return list(dict.fromkeys(cameras))
