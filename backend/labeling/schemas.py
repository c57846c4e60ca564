"""Labeling bodies: rubrics, targets, the five label kinds, gold labels, queue and stats.

Write bodies check what they can alone (types, ranges, lengths, unique keys); what needs
the database (the rubric's keys, the episode's duration and task) is checked by the service,
which answers a 422 naming the field the same way.
"""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationInfo, field_validator

from kit.schemas import DbId, ReadSchema, WriteSchema

EpisodeRef = Annotated[str, Field(min_length=1, max_length=36, description="an episode id")]
QuestionKey = Annotated[
    str,
    Field(
        pattern=r"^[a-z][a-z0-9_]{0,47}$",
        description="a question key: lowercase letters, digits and _, starting with a letter",
    ),
]
SecondsSpent = Annotated[
    float | None,
    Field(ge=0, le=3600, description="time the labeler spent on the item [s], 0 to 3600"),
]
Target = Annotated[int, Field(ge=0, le=100, description="labels per episode; 0 turns it off")]
Quality = Literal["good", "medium", "bad"]
Winner = Literal["left", "right", "tie"]
EpisodeKind = Literal["mcq", "quality", "thumbs", "markers"]
Kind = Literal["mcq", "quality", "thumbs", "markers", "comparison"]
MAX_QUESTIONS = 50
MAX_SUBTASKS = 64
MAX_THUMBS = 200


class StrictWrite(WriteSchema):
    """A write body whose numbers are numbers: no ``true`` for 1, no ``"1.5"`` for 1.5."""

    model_config = ConfigDict(strict=True)


# --- rubrics -------------------------------------------------------------------------------


class RubricQuestion(StrictWrite):
    key: QuestionKey
    text: str = Field(min_length=1, max_length=300, description="a yes/no question")
    weight: float = Field(gt=0, le=100, description="its weight in the score, > 0")
    subtask: int | None = Field(
        default=None,
        ge=0,
        lt=MAX_SUBTASKS,
        description="index into the task's subtasks; null asks about the whole episode",
    )


class RubricCreate(StrictWrite):
    questions: list[RubricQuestion] = Field(min_length=1, max_length=MAX_QUESTIONS)

    @field_validator("questions")
    @classmethod
    def _unique_keys(cls, questions: list[RubricQuestion]) -> list[RubricQuestion]:
        seen: set[str] = set()
        for question in questions:
            if question.key in seen:
                raise ValueError(f"question key {question.key!r} appears twice; keys are unique")
            seen.add(question.key)
        return questions


class RubricQuestionPublic(BaseModel):
    key: str
    text: str
    weight: float
    subtask: int | None


class RubricPublic(BaseModel):
    id: int
    task: str
    version: int
    questions: list[RubricQuestionPublic]
    created_by: int | None = Field(description="the admin who wrote it; null when seeded")
    created_at: dt.datetime


class RubricsPublic(BaseModel):
    items: list[RubricPublic]
    total: int


# --- targets -------------------------------------------------------------------------------


class LabelTargetsUpdate(StrictWrite):
    """Targets to change; a kind left out keeps its target."""

    mcq: Target | None = None
    quality: Target | None = None
    thumbs: Target | None = None
    markers: Target | None = None
    comparison: Target | None = None


class LabelTargetsPublic(BaseModel):
    """Current labels each episode of the task should get, per kind (comparison: the
    comparisons each episode should take part in)."""

    task: str
    mcq: int
    quality: int
    thumbs: int
    markers: int
    comparison: int


# --- label bodies --------------------------------------------------------------------------


class McqAnswers(StrictWrite):
    rubric_id: DbId = Field(description="the rubric version answered (any version of the task's)")
    answers: dict[QuestionKey, StrictBool] = Field(
        max_length=MAX_QUESTIONS, description="every question key of that rubric → yes (true)"
    )


class McqLabelCreate(McqAnswers):
    seconds_spent: SecondsSpent = None


class QualityAnswer(StrictWrite):
    quality: Quality


class QualityLabelCreate(QualityAnswer):
    seconds_spent: SecondsSpent = None


class ThumbEvent(StrictWrite):
    t_s: float = Field(ge=0, description="episode time [s], at most the episode's duration")
    up: StrictBool
    note: str = Field(default="", max_length=200)


class ThumbsAnswer(StrictWrite):
    events: list[ThumbEvent] = Field(
        max_length=MAX_THUMBS, description="the whole set of thumbs for the episode, 0–200"
    )


class ThumbsLabelCreate(ThumbsAnswer):
    seconds_spent: SecondsSpent = None


class MarkerCorrection(StrictWrite):
    index: int = Field(ge=0, lt=MAX_SUBTASKS, description="subtask index into task.subtasks")
    name: str | None = Field(
        default=None, max_length=64, description="the subtask's name; filled in when left out"
    )
    t_s: float = Field(ge=0, description="when it was completed, episode time [s]")


class MarkersAnswer(StrictWrite):
    markers: list[MarkerCorrection] = Field(
        max_length=MAX_SUBTASKS,
        description="the full corrected set: a left-out subtask was not completed",
    )

    @field_validator("markers")
    @classmethod
    def _one_per_subtask(cls, markers: list[MarkerCorrection]) -> list[MarkerCorrection]:
        seen: set[int] = set()
        for marker in markers:
            if marker.index in seen:
                raise ValueError(f"subtask index {marker.index} appears twice; one marker each")
            seen.add(marker.index)
        return markers


class MarkersLabelCreate(MarkersAnswer):
    seconds_spent: SecondsSpent = None


class ComparisonCreate(StrictWrite):
    left_episode_id: EpisodeRef
    right_episode_id: EpisodeRef
    winner: Winner = Field(description='"tie" is "can\'t tell"')
    seconds_spent: SecondsSpent = None

    @field_validator("right_episode_id")
    @classmethod
    def _two_episodes(cls, right: str, info: ValidationInfo) -> str:
        if right == info.data.get("left_episode_id"):
            raise ValueError("left and right are the same episode; compare two episodes")
        return right


# --- labels as read ------------------------------------------------------------------------


class LabelBase(BaseModel):
    id: int
    labeler_id: int
    created_at: dt.datetime
    superseded_at: dt.datetime | None = Field(
        description="null for the labeler's current label; set when a later one replaced it"
    )
    seconds_spent: float | None


class McqPayload(BaseModel):
    rubric_id: int
    rubric_version: int
    answers: dict[str, bool]
    score: float = Field(ge=0, le=10, description="weighted share of yes answers × 10")


class McqLabelPublic(LabelBase):
    kind: Literal["mcq"] = "mcq"
    episode_id: str
    payload: McqPayload


class QualityPayload(BaseModel):
    quality: Quality


class QualityLabelPublic(LabelBase):
    kind: Literal["quality"] = "quality"
    episode_id: str
    payload: QualityPayload


class ThumbEventPublic(BaseModel):
    t_s: float
    up: bool
    note: str


class ThumbsPayload(BaseModel):
    events: list[ThumbEventPublic]


class ThumbsLabelPublic(LabelBase):
    kind: Literal["thumbs"] = "thumbs"
    episode_id: str
    payload: ThumbsPayload


class MarkerPublic(BaseModel):
    index: int
    name: str
    t_s: float


class MarkersPayload(BaseModel):
    markers: list[MarkerPublic]


class MarkersLabelPublic(LabelBase):
    kind: Literal["markers"] = "markers"
    episode_id: str
    payload: MarkersPayload


class ComparisonPayload(BaseModel):
    winner: Winner


class ComparisonLabelPublic(LabelBase):
    kind: Literal["comparison"] = "comparison"
    task: str
    left_episode_id: str
    right_episode_id: str
    payload: ComparisonPayload


AnyLabelPublic = Annotated[
    McqLabelPublic
    | QualityLabelPublic
    | ThumbsLabelPublic
    | MarkersLabelPublic
    | ComparisonLabelPublic,
    Field(discriminator="kind"),
]


class EpisodeLabelsPublic(BaseModel):
    """The labels of one episode the caller may see, oldest first."""

    episode_id: str
    mcq: list[McqLabelPublic]
    quality: list[QualityLabelPublic]
    thumbs: list[ThumbsLabelPublic]
    markers: list[MarkersLabelPublic]
    comparisons: list[ComparisonLabelPublic]
    hidden: dict[str, int] = Field(
        description="per kind, others' labels held back until the caller labels it themself"
    )


class LabelsPublic(BaseModel):
    items: list[AnyLabelPublic]
    total: int


# --- gold ----------------------------------------------------------------------------------


class McqGold(StrictWrite):
    kind: Literal["mcq"]
    expected: McqAnswers


class QualityGold(StrictWrite):
    kind: Literal["quality"]
    expected: QualityAnswer


class ThumbsGold(StrictWrite):
    kind: Literal["thumbs"]
    expected: ThumbsAnswer


class MarkersGold(StrictWrite):
    kind: Literal["markers"]
    expected: MarkersAnswer


GoldCreate = Annotated[
    McqGold | QualityGold | ThumbsGold | MarkersGold, Field(discriminator="kind")
]


class GoldPublic(ReadSchema):
    id: int
    episode_id: str
    kind: EpisodeKind
    expected: dict[str, Any] = Field(description="the same shape as that kind's label body")
    created_by: int | None
    created_at: dt.datetime


class GoldLabelsPublic(BaseModel):
    episode_id: str
    items: list[GoldPublic]


# --- queue ---------------------------------------------------------------------------------


class QueueEntry(BaseModel):
    task: str
    kind: Kind
    target: int = Field(description="labels per episode (comparison: comparisons per episode)")
    episodes: int = Field(description="labelable episodes of the task")
    backlog: int = Field(description="episodes below target")
    available: int = Field(description="of those, the ones the caller may be given next")
    done_by_me: int = Field(description="the caller's current labels of this kind and task")
    done_by_me_since: int | None = Field(
        default=None, description="of those, the ones given at or after ``since`` (null: no since)"
    )


class QueuePublic(BaseModel):
    items: list[QueueEntry]


class NextEpisode(BaseModel):
    kind: EpisodeKind
    task: str
    episode_id: str


class NextPair(BaseModel):
    kind: Literal["comparison"] = "comparison"
    task: str
    left_episode_id: str
    right_episode_id: str


NextItem = Annotated[NextEpisode | NextPair, Field(discriminator="kind")]

# --- quality control -----------------------------------------------------------------------


class KindCounts(BaseModel):
    mcq: int = 0
    quality: int = 0
    thumbs: int = 0
    markers: int = 0
    comparison: int = 0


class KindValues(BaseModel):
    mcq: float | None = None
    quality: float | None = None
    thumbs: float | None = None
    markers: float | None = None
    comparison: float | None = None


class LabelerStats(BaseModel):
    labeler_id: int
    username: str
    labels: KindCounts = Field(description="current labels per kind")
    submissions: int = Field(description="every label submitted, replaced ones included")
    labels_per_hour: float | None = Field(
        description="over active time: the gaps between submissions, breaks over 10 min left out"
    )
    median_seconds_per_label: float | None = Field(description="of the reported seconds_spent")
    gold_agreement: KindValues = Field(description="mean agreement with gold, 0–1, per kind")
    gold_items: KindCounts = Field(description="gold episodes the labeler labeled, per kind")
    peer_agreement: KindValues = Field(
        description="mean agreement with other labelers' labels of the same items, 0–1"
    )
    first_label_at: dt.datetime | None
    last_label_at: dt.datetime | None


class LabelerStatsPublic(BaseModel):
    task: str | None
    labelers: list[LabelerStats]
    alpha: KindValues = Field(
        description="Krippendorff's α among all labelers per kind (null: undefined so far)"
    )
    alpha_units: KindCounts = Field(description="units with two or more labels, per kind")
