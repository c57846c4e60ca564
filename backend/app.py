"""The FastAPI application: ``create_app`` wires routers; ``lifespan`` owns every client."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import redis
import redis.asyncio as aioredis
from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

from backend import __version__
from backend.admin.router import router as admin_router
from backend.auth.dependencies import RoleGuard
from backend.auth.router import router as auth_router
from backend.config import Settings, get_settings
from backend.datasets.router import router as datasets_router
from backend.db import make_engine, make_session_factory
from backend.episodes.ingest import EventConsumer
from backend.episodes.router import router as episodes_router
from backend.exports.router import router as exports_router
from backend.fleet.router import router as fleet_router
from backend.health.monitor import HealthMonitor
from backend.health.router import router as health_router
from backend.jobs.router import router as jobs_router
from backend.labeling.router import router as labeling_router
from backend.leaderboards.moments import MomentStore
from backend.leaderboards.router import router as leaderboards_router
from backend.metrics.http import HttpMetricsMiddleware, request_histogram
from backend.metrics.router import router as metrics_router
from backend.policies.compare import router as policy_compare_router
from backend.policies.router import router as policies_router
from backend.queue.matcher import Matcher
from backend.queue.router import router as queue_router
from backend.queue.signals import notify_user
from backend.replay.router import router as replay_router
from backend.replay.service import ReplayStore
from backend.rewards.router import router as rewards_router
from backend.supervision.router import router as supervision_router
from backend.teleop.hub import Hub
from backend.teleop.router import router as teleop_router
from backend.teleop.router import ws_router as teleop_ws_router
from backend.viewer.router import client_router as viewer_client_router
from backend.viewer.router import router as viewer_router
from backend.webui.router import router as pages_router
from kit.body_limit import BodyLimitMiddleware
from kit.errors import install_error_handlers
from kit.openapi import document_errors
from kit.ratelimit import ConcurrencyGate
from kit.redis import connect
from kit.security_headers import API_DOCS_POLICY, SecurityHeaders
from sim_fleet import bus

WEBUI_DIR = Path(__file__).resolve().parent.parent / "webui"
# Every API router, in one place so the role-matrix test walks exactly what is served.
API_ROUTERS = (
    health_router,
    auth_router,
    fleet_router,
    queue_router,
    teleop_router,
    episodes_router,
    jobs_router,
    datasets_router,
    viewer_router,
    labeling_router,
    replay_router,
    rewards_router,
    leaderboards_router,
    # Before the registry's router: /policies/compare is not a policy id.
    policy_compare_router,
    policies_router,
    supervision_router,
    metrics_router,
    admin_router,
    exports_router,
)


def notify_tutor(client: redis.Redis, kind: str, body: dict[str, Any]) -> None:
    """Tell the tutor's socket that their episode started, was registered or was recovered
    (its shard died while it recorded; the file holds what was recorded until then)."""
    statuses = {
        "episode_started": "started",
        "episode_finished": "finished",
        "episode_recovered": "recovered",
    }
    tutor = body.get("tutor_id") or (body.get("metadata") or {}).get("tutor")
    if not tutor or kind not in statuses:
        return
    notify_user(
        client,
        int(tutor),
        {
            "type": "episode",
            "status": statuses[kind],
            "episode_id": body.get("episode_id"),
            "outcome": body.get("outcome"),
        },
    )


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from workers.celery_app import make_celery

        engine = make_engine(settings.database_url, busy_timeout_s=settings.database_busy_timeout_s)
        app.state.settings = settings
        app.state.engine = engine
        app.state.session_factory = make_session_factory(engine)
        app.state.redis = connect(settings.require_redis_url())
        app.state.celery = make_celery(settings.require_redis_url())
        app.state.aioredis = aioredis.Redis.from_url(settings.require_redis_url())
        app.state.hub = Hub(settings.require_redis_url())
        app.state.replay = ReplayStore(settings.artifacts_dir)
        app.state.moments = MomentStore(settings.storage_dir, settings.artifacts_dir)
        app.state.password_gate = ConcurrencyGate(
            settings.login_hash_slots, settings.login_hash_wait_s, what="password checks"
        )
        await app.state.hub.start()
        app.state.matcher = Matcher(app.state.redis, app.state.session_factory, settings)
        app.state.matcher.start()
        await app.state.hub.handle(bus.ROBOT_FREE_CHANNEL, lambda _: app.state.matcher.wake.set())
        app.state.events = EventConsumer(
            app.state.redis,
            app.state.session_factory,
            settings.storage_dir,
            listener=lambda kind, body: notify_tutor(app.state.redis, kind, body),
        )
        app.state.events.start()
        # The first report is ready before the first request; the monitor refreshes it.
        app.state.health = HealthMonitor(settings)
        await run_in_threadpool(app.state.health.probe)
        app.state.health.start()
        try:
            yield
        finally:
            app.state.health.stop()
            app.state.events.stop()
            app.state.matcher.stop()
            await app.state.hub.close()
            await app.state.aioredis.aclose()
            app.state.redis.close()
            engine.dispose()

    app = FastAPI(
        title="dfactory",
        version=__version__,
        description="Backend of a robot data factory: fleet, teleop, episodes, labels, jobs.",
        lifespan=lifespan,
        # /docs and /redoc are pages of backend/webui with vendored assets (no CDN).
        docs_url=None,
        redoc_url=None,
    )
    install_error_handlers(app)
    app.add_middleware(
        BodyLimitMiddleware,
        max_bytes=settings.max_body_bytes,
        larger={("POST", "/api/policies"): settings.max_policy_upload_bytes},
    )
    # Pages with their own needs set their own policy (the viewer's client does).
    app.add_middleware(
        SecurityHeaders, policies={"/docs": API_DOCS_POLICY, "/redoc": API_DOCS_POLICY}
    )
    # Outermost, so a request's time includes the other middlewares; served at /metrics.
    app.state.http_requests = request_histogram()
    app.add_middleware(HttpMetricsMiddleware, histogram=app.state.http_requests)
    for router in (*API_ROUTERS, teleop_ws_router, viewer_client_router, pages_router):
        app.include_router(router)
    document_errors(app, API_ROUTERS, RoleGuard)

    if WEBUI_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=WEBUI_DIR), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(WEBUI_DIR / "index.html")

    return app
