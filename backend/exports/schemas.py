"""Parameters of the ``export_lerobot`` job."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, StrictBool, ValidationError, field_validator, model_validator

from backend.datasets.schemas import DEFAULT_MODES, VN_FIELDS, EpisodeModeName, VNJobParams
from backend.episodes.schemas import CAMERAS, CameraName
from kit.schemas import DbId, IsoDatetime, WriteSchema

# The fields that pick and build a new dataset from a task's episodes.
BUILD_FIELDS = (
    "tutor_id",
    "robot_id",
    "outcome",
    "started_after",
    "started_before",
    "limit",
    "modes",
    "rate",
    "vn",
)
RATE_SELECTIONS = {"vn": "vn", "raw": "uniform"}


class ExportLeRobotParams(WriteSchema):
    """``params`` of an ``export_lerobot`` job.

    Either a built dataset (``dataset_id``; ``episode_ids`` narrows it to some of its
    episodes), or a new one built in the same job from ``task``'s episodes that match the
    episode filter (as a ``velocity_normalization`` job picks them), at the VN rate
    (``rate: vn``) or the raw-rate baseline (``rate: raw``). ``with_videos`` adds each
    camera rendered from the recorded states at the dataset's rate. Resolved when the job
    is submitted: a filter that matches no episode gets a 422 and makes no job.
    """

    dataset_id: str | None = Field(default=None, min_length=1, max_length=36)
    task: str | None = Field(
        default=None, min_length=1, max_length=64, description="e.g. pick_place"
    )
    episode_ids: list[str] | None = Field(
        default=None, min_length=1, max_length=10_000, description="only these episodes"
    )
    tutor_id: DbId | None = None
    robot_id: str | None = Field(default=None, max_length=32)
    outcome: str | None = Field(default=None, max_length=16, description="e.g. success")
    started_after: IsoDatetime | None = Field(default=None, description="naive means UTC")
    started_before: IsoDatetime | None = Field(default=None, description="naive means UTC")
    limit: int | None = Field(default=None, ge=1, le=100_000, description="first N by start")
    modes: list[EpisodeModeName] | None = Field(
        default=None,
        min_length=1,
        max_length=3,
        description=f"episode modes to include (default {list(DEFAULT_MODES)})",
    )
    rate: Literal["vn", "raw"] | None = Field(
        default=None,
        description="vn (default): velocity-normalized frames; raw: the recorded frames "
        "nearest each multiple of 1 / rate_hz",
    )
    vn: dict[str, Any] | None = Field(
        default=None, description=f"velocity-normalization parameters, any of {list(VN_FIELDS)}"
    )
    with_videos: StrictBool = Field(default=False, description="render observation.images.* videos")
    cameras: list[CameraName] = Field(
        default_factory=lambda: list(CAMERAS), min_length=1, max_length=3
    )
    width: int = Field(default=320, ge=16, le=640, multiple_of=2, description="[px], even")
    height: int = Field(default=240, ge=16, le=640, multiple_of=2, description="[px], even")

    @field_validator("cameras")
    @classmethod
    def _distinct(cls, cameras: list[CameraName]) -> list[CameraName]:
        return list(dict.fromkeys(cameras))

    @model_validator(mode="after")
    def _one_source(self) -> ExportLeRobotParams:
        if self.dataset_id is None and self.task is None:
            raise ValueError("give dataset_id (a built dataset) or task (build one)")
        if self.dataset_id is not None:
            given = [name for name in BUILD_FIELDS if getattr(self, name) is not None]
            if given:
                raise ValueError(
                    f"{given} pick and build a new dataset from a task's episodes; with "
                    "dataset_id only episode_ids applies (its rate was fixed when it was built)"
                )
        else:
            try:
                self.build_params()
            except ValidationError as exc:
                raise ValueError("; ".join(str(e["msg"]) for e in exc.errors())) from None
        return self

    def build_params(self) -> VNJobParams:
        """The ``velocity_normalization`` params of the dataset to build (task given)."""
        picked = self.model_dump(
            include={"task", "episode_ids", *BUILD_FIELDS} - {"rate"}, exclude_none=True
        )
        selection = RATE_SELECTIONS[self.rate or "vn"]
        return VNJobParams.model_validate({**picked, "selection": selection})
