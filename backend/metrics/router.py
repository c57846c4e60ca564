"""``GET /metrics``: the factory in the Prometheus exposition format, for admins.

Prometheus scrapes it with an admin's API token (``authorization: {credentials: dft_…}``
in its scrape config). Each scrape builds a registry of its own: this process's request
histogram, the process collector (CPU, memory, open files of this API process) and the
`FactoryCollector` over the database and Redis.
"""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST
from prometheus_client.exposition import choose_encoder
from prometheus_client.openmetrics.exposition import CONTENT_TYPE_LATEST as OPENMETRICS_TYPE
from prometheus_client.process_collector import ProcessCollector
from prometheus_client.registry import CollectorRegistry

from backend.auth.dependencies import AdminOnly
from backend.dependencies import RedisDep, SessionDep, SettingsDep
from backend.metrics.collectors import FactoryCollector

router = APIRouter(tags=["metrics"])

_TEXT = {"schema": {"type": "string"}}


@router.get(
    "/metrics",
    response_class=Response,
    responses={
        200: {
            "description": "Every series in the Prometheus text format (OpenMetrics when the "
            "Accept header asks for it); docs/metrics.md lists them.",
            "content": {
                CONTENT_TYPE_LATEST.split(";")[0]: _TEXT,
                OPENMETRICS_TYPE.split(";")[0]: _TEXT,
            },
        }
    },
)
def metrics(
    request: Request,
    _principal: AdminOnly,
    db: SessionDep,
    redis_client: RedisDep,
    settings: SettingsDep,
) -> Response:
    registry = CollectorRegistry(auto_describe=False)
    registry.register(request.app.state.http_requests)
    registry.register(ProcessCollector(registry=None))
    registry.register(FactoryCollector(db, redis_client, settings.heartbeat_timeout_s))
    encode, content_type = choose_encoder(request.headers.get("accept", ""))
    return Response(encode(registry), media_type=content_type)
