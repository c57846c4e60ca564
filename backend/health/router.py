"""``GET /api/health``: public, so load balancers and ``dfactory up`` can poll it."""

from __future__ import annotations

from fastapi import APIRouter, Request

from backend.health import service
from backend.health.schemas import HealthReport

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=HealthReport)
def health(request: Request) -> HealthReport:
    state = request.app.state
    return service.health_report(
        {
            "database": service.database_health(state.session_factory),
            "redis": service.redis_health(state.redis),
            "fleet": service.fleet_health(state.redis, state.settings.heartbeat_timeout_s),
            "workers": service.workers_health(state.celery),
        }
    )
