"""Parameters of the ``export_lerobot`` job."""

from __future__ import annotations

from pydantic import Field, model_validator

from backend.kit.schemas import WriteSchema


class ExportLeRobotParams(WriteSchema):
    """``params`` of an ``export_lerobot`` job: a built dataset (by id, or the newest of
    ``task``; build one with a ``velocity_normalization`` job, ``selection`` vn or uniform),
    optionally only some of its episodes. Resolved when the job is submitted."""

    dataset_id: str | None = Field(default=None, min_length=1, max_length=36)
    task: str | None = Field(
        default=None, min_length=1, max_length=64, description="e.g. pick_place"
    )
    episode_ids: list[str] | None = Field(
        default=None, min_length=1, max_length=10_000, description="only these episodes"
    )

    @model_validator(mode="after")
    def _names_a_dataset(self) -> ExportLeRobotParams:
        if self.dataset_id is None and self.task is None:
            raise ValueError("give dataset_id or task (its newest dataset is exported)")
        return self
