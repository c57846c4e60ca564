"""Leaderboard bodies: tutors per task, labelers, and the drift of their numbers."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, Field

from backend.labeling.schemas import KindValues


class DriftPublic(BaseModel):
    """A metric over the recent window against everything before it."""

    recent: float | None = Field(description="over the last window_days")
    history: float | None = Field(description="over everything before the window")
    recent_n: int = Field(description="items in the window (episodes, labels)")
    history_n: int = Field(description="items before it")
    delta: float | None = Field(description="recent minus history")
    flagged: bool = Field(description="the difference counts as drift (see drift_rule)")
    direction: Literal["up", "down"] | None = Field(description="when flagged")


class DriftRule(BaseModel):
    """When a difference between the recent window and the history is flagged."""

    window_days: int
    min_items: int = Field(description="items needed on each side")
    z: float = Field(description="standard errors (Welch) the difference must exceed")
    thresholds: dict[str, float] = Field(
        description="per metric, the smallest difference flagged (labels_per_hour: relative)"
    )


class TrendPoint(BaseModel):
    start: dt.datetime = Field(description="the window starts here and lasts window_days")
    episodes: int
    success_rate: float | None
    mean_reward: float | None


class TutorDrift(BaseModel):
    mean_reward: DriftPublic
    success_rate: DriftPublic


class TutorRow(BaseModel):
    tutor_id: int
    username: str
    task: str
    episodes: int = Field(description="teleoperated episodes (finished, recovered or failed)")
    episodes_recent: int = Field(description="of those, started within window_days")
    mean_reward: float | None = Field(description="mean R over the episodes that have one")
    rewarded_episodes: int = Field(description="episodes with an R")
    stale_rewards: int = Field(
        description="episodes whose labels changed since their R was computed (or that wait "
        "for a first R)"
    )
    success_rate: float | None = Field(
        description="share that succeeded: the simulator's check, else the tutor's outcome"
    )
    tutor_success_rate: float | None = Field(
        description="share the tutor ended as a success, of those ended success or failure"
    )
    median_success_s: float | None = Field(description="median length of successful episodes")
    teleop_hours: float = Field(description="time at a robot (sessions, resets included)")
    episodes_per_hour: float | None = Field(description="episodes per hour of teleop time")
    fumbles_per_episode: float | None = Field(description="fumbled grasps, over fumble_episodes")
    fumble_episodes: int = Field(description="episodes whose grasps are counted so far")
    thumbs_down_per_min: float | None = Field(
        description="labelers' thumbs-downs per minute of episodes that got thumbs"
    )
    thumbs_episodes: int = Field(description="episodes that got thumbs")
    drift: TutorDrift
    trend: list[TrendPoint] = Field(description="consecutive windows, oldest first")


class TutorMedians(BaseModel):
    """Per task, the median over its tutors of each metric (no names)."""

    task: str
    tutors: int
    episodes: int
    mean_reward: float | None
    success_rate: float | None
    median_success_s: float | None
    episodes_per_hour: float | None
    fumbles_per_episode: float | None
    thumbs_down_per_min: float | None


class TutorLeaderboardPublic(BaseModel):
    task: str | None
    window_days: int
    generated_at: dt.datetime
    own_rows_only: bool = Field(description="true: the caller sees their own rows only")
    success_counted: str = Field(description="which success success_rate counts")
    drift_rule: DriftRule
    rows: list[TutorRow] = Field(description="by mean R, best first (none last)")
    medians: list[TutorMedians]


class LabelerDrift(BaseModel):
    gold_agreement: DriftPublic
    peer_agreement: DriftPublic
    labels_per_hour: DriftPublic


class LabelerRow(BaseModel):
    labeler_id: int
    username: str
    labels: int = Field(description="current labels of every kind")
    labels_recent: int = Field(description="of those, given within window_days")
    submissions: int = Field(description="every label submitted, replaced ones included")
    labels_per_hour: float | None = Field(description="submissions per hour of active time")
    median_seconds_per_label: float | None
    gold_agreement: float | None = Field(description="mean agreement with gold, 0–1, all kinds")
    gold_items: int = Field(description="labels compared with gold")
    peer_agreement: float | None = Field(
        description="mean agreement with the other labelers of the same items, 0–1, all kinds"
    )
    peer_items: int = Field(description="labels that share their item with another labeler")
    drift: LabelerDrift


class LabelerMedians(BaseModel):
    labelers: int
    labels_per_hour: float | None
    gold_agreement: float | None
    peer_agreement: float | None


class LabelerLeaderboardPublic(BaseModel):
    task: str | None
    window_days: int
    generated_at: dt.datetime
    own_rows_only: bool
    drift_rule: DriftRule
    rows: list[LabelerRow] = Field(description="by gold agreement, then peer agreement")
    medians: LabelerMedians
    alpha: KindValues = Field(description="Krippendorff's α per kind, over all labelers")
