"""Admin dashboard bodies: the overview (the factory now) and the throughput series."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, Field

from backend.health.schemas import ComponentHealth


class FleetRobot(BaseModel):
    id: str
    shard: int
    state: str = Field(description="idle, resetting, teleop, policy, hold, fault or offline")
    task: str | None
    mode: str | None = Field(description="teleop, policy or supervised while busy, else null")
    episode_id: str | None
    episode_t_s: float | None = Field(description="time into the running episode in [s]")
    maintenance: bool


class FleetOverview(BaseModel):
    total: int
    online: int
    by_state: dict[str, int] = Field(description="robots per state, offline included")
    robots: list[FleetRobot]


class QueueOverview(BaseModel):
    waiting: int = Field(description="tutors waiting for a robot now")
    longest_wait_s: float | None = Field(description="how long the first waiting tutor waits")
    assigned_last_hour: int = Field(description="tutors given a robot in the last hour")
    wait_p50_s: float | None = Field(description="median join-to-robot wait in the last hour")
    wait_p95_s: float | None = Field(description="95th percentile of those waits in [s]")


class PeopleOnline(BaseModel):
    """Who is at work now, one person counted once per role they work in."""

    tutors: int = Field(
        description="tutors with an active teleop session or a place in the queue whose "
        "socket is connected"
    )
    labelers: int = Field(description="labelers who submitted a label in the last window")
    supervisors: int = Field(
        description="supervisors signed in: a live browser session opened in the last shift"
    )
    window_min: int = Field(description="the labelers' activity window in [min]")
    shift_h: int = Field(description="the supervisors' shift in [h]")


class JobRow(BaseModel):
    id: str
    kind: str
    status: str
    progress: float = Field(description="0-1")
    message: str
    error: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None


class JobsOverview(BaseModel):
    running: int
    queued: int
    failed_24h: int = Field(description="jobs that failed in the last 24 h")
    succeeded_24h: int
    active: list[JobRow] = Field(description="running then queued jobs, oldest first (≤ 50)")
    recent_failures: list[JobRow] = Field(description="the last 24 h's failures, newest first")


class LabelingTask(BaseModel):
    task: str
    episodes: int = Field(description="labelable episodes (finished, recovered, failed)")
    labeled: int = Field(description="of those, episodes with at least one current label")
    unlabeled: int
    backlog: dict[str, int] = Field(description="per label kind, episodes below its target")


class LabelingOverview(BaseModel):
    episodes: int
    labeled: int
    unlabeled: int
    coverage: float | None = Field(description="labeled / episodes, null with no episodes")
    backlog: int = Field(description="episode-kind pairs still below target, all tasks")
    tasks: list[LabelingTask]


class ShardTiming(BaseModel):
    shard: int
    online: bool
    robots: int
    driven: int
    heartbeat_age_s: float
    ticks: int
    real_time_factor: float | None = Field(
        description="sim seconds per wall second over the last second (below 1: behind)"
    )
    timing_ms: dict[str, float] = Field(description="tick_p50, tick_p99, late_p99, … [ms]")


class Overview(BaseModel):
    generated_at: dt.datetime
    fleet: FleetOverview
    queue: QueueOverview
    people: PeopleOnline
    jobs: JobsOverview
    labeling: LabelingOverview
    shards: list[ShardTiming]
    health: dict[str, ComponentHealth] = Field(
        description="the health monitor's last report: database, redis, fleet, workers"
    )


Bucket = Literal["hour", "day"]


class TaskModeSeries(BaseModel):
    task: str
    mode: str
    episodes: list[int] = Field(description="episodes started per bucket")


class Throughput(BaseModel):
    """Episodes counted in the bucket they started in; durations are start to end."""

    bucket: Bucket
    bucket_s: int
    since: dt.datetime
    until: dt.datetime
    starts: list[float] = Field(description="UNIX time in [s] each bucket starts at")
    robot_hours: list[float] = Field(
        description="hours robots spent in ended episodes of any mode, discarded included"
    )
    demo_hours: list[float] = Field(
        description="hours of kept human demonstrations: teleop episodes not discarded"
    )
    episodes: list[int]
    success_rate: list[float | None] = Field(
        description="successes / episodes with an outcome, null in a bucket with none"
    )
    by_task_mode: list[TaskModeSeries]
