"""``/api/admin``: the dashboard's overview (admins) and throughput series (supervisors too).

Both are reads: the page polls the overview every 2 s and the throughput every 30 s.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request

from backend.admin import schemas as s
from backend.admin import service, throughput
from backend.auth.dependencies import AdminOnly, SupervisorOnly
from backend.db import utcnow
from backend.dependencies import RedisDep, SessionDep, SettingsDep
from backend.health.monitor import HealthMonitor
from kit.errors import InvalidInput

router = APIRouter(prefix="/api/admin", tags=["admin"])

MAX_HOURS = 24 * 90


@router.get("/overview", response_model=s.Overview)
def overview(
    _: AdminOnly, request: Request, db: SessionDep, redis_client: RedisDep, settings: SettingsDep
) -> s.Overview:
    """The factory now: robots by state, queue and waits, people at work, jobs, labeling
    coverage and backlog, shard tick timing and the health of every component."""
    monitor: HealthMonitor = request.app.state.health
    return service.overview(
        db, redis_client, settings.heartbeat_timeout_s, monitor.report().components
    )


@router.get("/throughput", response_model=s.Throughput)
def throughput_series(
    _: SupervisorOnly,
    db: SessionDep,
    hours: Annotated[
        int, Query(ge=1, le=MAX_HOURS, description="how far back, in [h] (1 to 2160)")
    ] = 168,
    bucket: Annotated[
        Literal["hour", "day"], Query(description="bucket length: hour or day")
    ] = "hour",
) -> s.Throughput:
    """Robot-hours, demonstration-hours, episodes (by task and mode) and success rate per
    hour or day, over the last ``hours`` (at most 744 buckets)."""
    count = -(-hours * 3600 // throughput.BUCKET_S[bucket])
    if count > throughput.MAX_BUCKETS:
        raise InvalidInput(
            f"{hours} h in {bucket} buckets is {count} buckets; at most "
            f"{throughput.MAX_BUCKETS}: ask for fewer hours or bucket=day",
            detail={"max_buckets": throughput.MAX_BUCKETS},
        )
    return throughput.throughput(db, utcnow(), hours, bucket)
