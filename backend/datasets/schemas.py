"""Dataset bodies, and the parameters of the velocity-normalization job that builds one."""

from __future__ import annotations

import dataclasses
import datetime as dt
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from kit.schemas import DbId, IsoDatetime, ReadSchema, WriteSchema
from workers.vn import VNInputError, VNParams

VN_FIELDS = tuple(f.name for f in dataclasses.fields(VNParams))
EpisodeModeName = Literal["teleop", "policy", "supervised"]
# Demonstrations and corrections; a policy's own episodes are not demonstrations.
DEFAULT_MODES: tuple[EpisodeModeName, ...] = ("teleop", "supervised")


class VNJobParams(WriteSchema):
    """``params`` of a ``velocity_normalization`` job.

    The episodes are the finished or recovered episodes of ``task`` that have a file, were
    recorded in one of ``modes`` and match every filter given; ``episode_ids`` alone picks
    them by id. They are resolved when the job is submitted, so the job, and any re-run of
    it, reads exactly those episodes.
    The reward artifact is resolved then too (``reward_artifact_id``, None when the task has
    none).
    """

    task: str = Field(min_length=1, max_length=64, description="task name, e.g. pick_place")
    name: str | None = Field(default=None, min_length=1, max_length=128, description="dataset")
    episode_ids: list[str] | None = Field(default=None, min_length=1, max_length=10_000)
    tutor_id: DbId | None = None
    robot_id: str | None = Field(default=None, max_length=32)
    outcome: str | None = Field(default=None, max_length=16, description="e.g. success")
    started_after: IsoDatetime | None = Field(default=None, description="naive means UTC")
    started_before: IsoDatetime | None = Field(default=None, description="naive means UTC")
    limit: int | None = Field(default=None, ge=1, le=100_000, description="first N by start")
    modes: list[EpisodeModeName] = Field(
        default_factory=lambda: list(DEFAULT_MODES),
        min_length=1,
        max_length=3,
        description="episode modes to include: teleop (demonstrations), supervised (policy "
        "episodes a supervisor corrected), policy (the policy alone; not demonstrations, "
        "left out by default)",
    )
    vn: dict[str, Any] = Field(
        default_factory=dict,
        validate_default=True,
        description=f"velocity-normalization parameters, any of {list(VN_FIELDS)}",
    )
    selection: Literal["vn", "uniform"] = Field(
        default="vn",
        description="vn: velocity-normalized frame selection; uniform: the raw-rate "
        "baseline, the recorded frames nearest each multiple of 1 / rate_hz",
    )
    reward_artifact_id: str | None = Field(
        default=None,
        min_length=1,
        max_length=36,
        description="the rewards artifact (of the task, at its recorded frames) whose "
        "reward and reward_prog the frames get; default: the task's newest one",
    )

    @field_validator("modes")
    @classmethod
    def _unique_modes(cls, value: list[str]) -> list[str]:
        return list(dict.fromkeys(value))

    @field_validator("started_after", "started_before")
    @classmethod
    def _utc(cls, value: dt.datetime | None) -> dt.datetime | None:
        if value is not None and value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value

    @field_validator("vn")
    @classmethod
    def _vn_params(cls, value: dict[str, Any]) -> dict[str, Any]:
        unknown = sorted(set(value) - set(VN_FIELDS))
        if unknown:
            raise ValueError(
                f"unknown velocity-normalization parameter(s) {unknown}; "
                f"expected any of {list(VN_FIELDS)}"
            )
        try:
            return dict(VNParams(**value).to_dict())
        except VNInputError as exc:
            raise ValueError(str(exc)) from None

    @model_validator(mode="after")
    def _window(self) -> VNJobParams:
        after, before = self.started_after, self.started_before
        if after is not None and before is not None and after >= before:
            raise ValueError(
                f"started_after ({after.isoformat()}) must be before "
                f"started_before ({before.isoformat()})"
            )
        return self


class DatasetPublic(ReadSchema):
    id: str
    name: str
    task_id: int
    job_id: str
    episode_count: int
    frame_count: int
    path: str = Field(description="folder relative to the storage dir")
    created_at: dt.datetime


class DatasetDetail(DatasetPublic):
    manifest: dict[str, Any]


class DatasetsPublic(ReadSchema):
    items: list[DatasetPublic]
    total: int
