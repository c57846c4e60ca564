"""The API's request latency histogram and the ASGI middleware that fills it.

A request is labelled by its route template (``/api/episodes/{episode_id}``, never the raw
path, so ids do not multiply series), its method and its status class (``2xx``…``5xx``).
Requests no route matched are labelled ``<unmatched>``. The histogram lives in the API
process: with several replicas each one serves its own, and Prometheus sums them.
"""

from __future__ import annotations

import time

from prometheus_client import Histogram
from prometheus_client.registry import CollectorRegistry
from starlette.types import ASGIApp, Message, Receive, Scope, Send

# Upper bounds in [s]: a list page answers in milliseconds, a checkpoint upload in seconds.
LATENCY_BUCKETS_S = (
    0.001,
    0.0025,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
    10.0,
    30.0,
)
UNMATCHED = "<unmatched>"
# The scrape itself is left out: Prometheus reports its own scrape_duration_seconds.
EXCLUDED_PATHS = frozenset({"/metrics"})


def request_histogram(registry: CollectorRegistry | None = None) -> Histogram:
    """A fresh ``dfactory_http_request_duration_seconds`` (``registry=None``: registered
    nowhere; the metrics endpoint adds it to each scrape's registry)."""
    return Histogram(
        "dfactory_http_request_duration_seconds",
        "Time from a request's arrival to the last byte of its response, in seconds.",
        ("route", "method", "status"),
        buckets=LATENCY_BUCKETS_S,
        registry=registry,
    )


def route_template(scope: Scope) -> str:
    """The path template of the route that served ``scope`` (the router stores the route
    in the scope), or ``UNMATCHED``."""
    route = scope.get("route")
    template = getattr(route, "path_format", None) or getattr(route, "path", None)
    return str(template) if template else UNMATCHED


def status_class(status: int) -> str:
    """``404`` → ``"4xx"``."""
    return f"{status // 100}xx"


class HttpMetricsMiddleware:
    """Observe every HTTP request's duration into ``histogram`` (WebSockets pass through)."""

    def __init__(self, app: ASGIApp, histogram: Histogram) -> None:
        self.app = app
        self.histogram = histogram

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] in EXCLUDED_PATHS:
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500  # what the server answers when the app raises before responding

        async def send_noting_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_noting_status)
        finally:
            self.histogram.labels(
                route_template(scope), scope["method"], status_class(status)
            ).observe(time.perf_counter() - started)
