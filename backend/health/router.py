"""``GET /api/health``: public, so load balancers and ``dfactory up`` can poll it.

The handler is ``async`` and only reads the monitor's last report (`backend.health.monitor`):
no thread of the pool and no round trip to any component per call, so no number of callers
can starve the other endpoints.
"""

from __future__ import annotations

from fastapi import APIRouter, Request

from backend.health.monitor import HealthMonitor
from backend.health.schemas import HealthReport

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=HealthReport)
async def health(request: Request) -> HealthReport:
    monitor: HealthMonitor = request.app.state.health
    return monitor.report()
