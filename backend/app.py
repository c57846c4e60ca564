"""The FastAPI application: ``create_app`` wires routers; ``lifespan`` owns every client."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from backend import __version__
from backend.auth.router import router as auth_router
from backend.config import Settings, get_settings
from backend.db import make_engine, make_session_factory
from backend.fleet.router import router as fleet_router
from backend.health.router import router as health_router
from backend.kit.errors import install_error_handlers
from backend.kit.redis import connect

WEBUI_DIR = Path(__file__).resolve().parent.parent / "webui"
# Every API router, in one place so the role-matrix test walks exactly what is served.
API_ROUTERS = (health_router, auth_router, fleet_router)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from workers.celery_app import make_celery

        engine = make_engine(settings.database_url)
        app.state.settings = settings
        app.state.engine = engine
        app.state.session_factory = make_session_factory(engine)
        app.state.redis = connect(settings.require_redis_url())
        app.state.celery = make_celery(settings.require_redis_url())
        try:
            yield
        finally:
            app.state.redis.close()
            engine.dispose()

    app = FastAPI(
        title="dfactory",
        version=__version__,
        description="Backend of a robot data factory: fleet, teleop, episodes, labels, jobs.",
        lifespan=lifespan,
    )
    install_error_handlers(app)
    for router in API_ROUTERS:
        app.include_router(router)

    if WEBUI_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=WEBUI_DIR), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(WEBUI_DIR / "index.html")

    return app
