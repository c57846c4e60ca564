"""Request and response bodies of the reward endpoints, and the params of the two jobs."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import Field, StrictBool, model_validator

from backend.rewards.shaping import DEFAULT_WIDTH_S
from kit.schemas import ReadSchema, WriteSchema

MAX_WEIGHT = 1000.0
ARTIFACT_FILES = (
    "rewards.parquet",
    "manifest.json",
    "reward_distribution.png",
    "value_curves.png",
    "episode_track.png",
    "rating_ladder.png",
)
ArtifactFile = Literal[
    "rewards.parquet",
    "manifest.json",
    "reward_distribution.png",
    "value_curves.png",
    "episode_track.png",
    "rating_ladder.png",
]

# --- ratings -------------------------------------------------------------------------------


class RatingEntry(ReadSchema):
    episode_id: str
    rank: int = Field(description="1 for the strongest")
    mu: float = Field(description="strength in logits (0: a typical episode of the task)")
    sigma: float = Field(description="its standard error in logits")
    score: float = Field(description="rescaled to [0, 10]: 10 · σ(mu)")
    score_low: float = Field(description="10 · σ(mu − 1.96 sigma): the 95 % interval's low end")
    score_high: float = Field(description="10 · σ(mu + 1.96 sigma)")
    comparisons: int = Field(description="current comparisons it takes part in")
    method: Literal["online", "bt"] = Field(description="online update or batch re-fit")
    updated_at: dt.datetime
    tutor_id: int | None = Field(description="who recorded it; null for labelers, who judge blind")


class RatingsPublic(ReadSchema):
    task: str
    items: list[RatingEntry]
    total: int


# --- weights -------------------------------------------------------------------------------


class RewardWeightsCreate(WriteSchema):
    """A new version of the task's fusion weights; R = Σ w_k s_k / Σ w_k over the kinds an
    episode has, so only the ratios matter and a weight of 0 turns a kind off."""

    mcq: float = Field(ge=0, le=MAX_WEIGHT, description="weight of the MCQ rubric score")
    comparison: float = Field(ge=0, le=MAX_WEIGHT, description="weight of the rescaled rating")
    quality: float = Field(ge=0, le=MAX_WEIGHT, description="weight of the quality label")

    @model_validator(mode="after")
    def _one_positive(self) -> RewardWeightsCreate:
        if not (self.mcq > 0 or self.comparison > 0 or self.quality > 0):
            raise ValueError("at least one of mcq, comparison and quality must be > 0")
        return self


class RewardWeightsVersion(ReadSchema):
    version: int
    weights: dict[str, float]
    created_by: int | None = Field(description="null for the seeded unit weights")
    created_at: dt.datetime | None = Field(description="null for implicit unit weights")


class RewardWeightsPublic(RewardWeightsVersion):
    task: str
    versions: list[RewardWeightsVersion] = Field(description="every stored version, newest first")


# --- episode rewards -----------------------------------------------------------------------


class RewardTrack(ReadSchema):
    """The per-frame reward of one episode as its artifact holds it."""

    artifact_id: str
    dataset_id: str | None = Field(
        description="the frames are this dataset's selected frames; null: the recorded ones"
    )
    frame_index: list[int] = Field(description="the dataset's frame_index, or the recorded one")
    t_s: list[float] = Field(description="episode time of each frame [s]")
    r_prog: list[float] = Field(description="progress reward; sums to R")
    r: list[float] = Field(description="r_prog − 10/T, plus R on the last frame")


class EpisodeRewardPublic(ReadSchema):
    episode_id: str
    task: str
    reward: float | None = Field(description="R in [0, 10]; null until computed or unscored")
    stale: bool = Field(description="labels or weights changed since R was computed")
    computed_at: dt.datetime | None
    weights_version: int | None
    breakdown: dict[str, Any] | None = Field(
        description="per-kind scores {score, labels}, weights, marker source, thumbs counted"
    )
    track: RewardTrack | None = Field(description="null when not computed or not asked for")


class EpisodeRewardSummary(ReadSchema):
    episode_id: str
    reward: float | None
    stale: bool
    computed_at: dt.datetime | None
    weights_version: int | None
    breakdown: dict[str, Any] | None


class EpisodeRewardsPublic(ReadSchema):
    task: str
    items: list[EpisodeRewardSummary]
    total: int


# --- artifacts -----------------------------------------------------------------------------


class RewardArtifactPublic(ReadSchema):
    id: str
    job_id: str
    task_id: int
    dataset_id: str | None
    path: str = Field(description="folder relative to the storage dir")
    episode_count: int
    frame_count: int
    weights_version: int
    manifest: dict[str, Any]
    created_at: dt.datetime
    files: list[str] = Field(description="what GET …/files/{name} serves")


class RewardArtifactsPublic(ReadSchema):
    items: list[RewardArtifactPublic]
    total: int


# --- job params ----------------------------------------------------------------------------


class RewardJobParams(WriteSchema):
    """``params`` of a ``rewards`` job: one task's labeled episodes at their recorded frames,
    or one dataset's episodes at its selected frames."""

    task: str | None = Field(default=None, min_length=1, max_length=64, description="task name")
    dataset_id: str | None = Field(
        default=None, min_length=1, max_length=36, description="a VN dataset's id"
    )
    width_s: float = Field(
        default=DEFAULT_WIDTH_S, gt=0, le=10, description="std. dev. of a thumb's bump [s]"
    )
    refit: StrictBool = Field(
        default=True,
        description="re-fit Bradley–Terry ratings over all current comparisons first (and "
        "store them); false: use the stored ratings as they are",
    )

    @model_validator(mode="after")
    def _one_source(self) -> RewardJobParams:
        if (self.task is None) == (self.dataset_id is None):
            raise ValueError("give exactly one of task and dataset_id")
        return self


class RatingRefitParams(WriteSchema):
    """``params`` of a ``rating_refit`` job."""

    task: str = Field(min_length=1, max_length=64, description="task name, e.g. pick_place")
