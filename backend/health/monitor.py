"""The health monitor: probes in a thread of its own, so ``GET /api/health`` never waits.

A load balancer, ``dfactory up`` and anyone on the internet may call the endpoint as often as
they like: it answers from the last report, on the event loop, without a thread of the pool
or a round trip to any component. The monitor refreshes the report every `PERIOD_S`; each
probe is bounded by `PROBE_TIMEOUT_S`. A report older than `STALE_AFTER_S` (the monitor
itself is stuck) is served with every component failing, so a hang shows as unhealthy.
"""

from __future__ import annotations

import logging
import threading
import time

from backend.config import Settings
from backend.health import service
from backend.health.schemas import ComponentHealth, HealthReport
from kit.redis import connect

log = logging.getLogger("dfactory.health")

PERIOD_S = 1.0
PROBE_TIMEOUT_S = 2.0
# Four bounded probes take at most 4 × PROBE_TIMEOUT_S; past this the monitor is stuck.
STALE_AFTER_S = 15.0


class HealthMonitor:
    """Keeps a fresh `HealthReport` of the database, Redis, the fleet and the workers."""

    def __init__(self, settings: Settings, *, period_s: float = PERIOD_S) -> None:
        self.settings = settings
        self.period_s = period_s
        self.engine = service.probe_engine(settings.database_url, PROBE_TIMEOUT_S)
        self.redis = connect(settings.require_redis_url(), timeout_s=PROBE_TIMEOUT_S)
        self._report: HealthReport | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="health-monitor", daemon=True)

    def probe(self) -> HealthReport:
        """Probe every component now (blocking, bounded) and keep the report."""
        checked_at = time.time()
        report = service.health_report(
            {
                "database": service.database_health(self.engine),
                "redis": service.redis_health(self.redis),
                "fleet": service.fleet_health(self.redis, self.settings.heartbeat_timeout_s),
                "workers": service.workers_health(self.redis),
            },
            checked_at,
        )
        self._report = report
        return report

    def report(self, now_s: float | None = None) -> HealthReport:
        """The last report; every component failing when there is none or it is stale."""
        report = self._report
        now = time.time() if now_s is None else now_s
        if report is not None and now - report.checked_at <= STALE_AFTER_S:
            return report
        since = "yet" if report is None else f"for {now - report.checked_at:.0f} s"
        stale = ComponentHealth(status="failing", detail=f"health probes have not answered {since}")
        names = ("database", "redis", "fleet", "workers")
        return service.health_report(
            {name: stale for name in names}, report.checked_at if report else 0.0
        )

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2 * PROBE_TIMEOUT_S)
        self.redis.close()
        self.engine.dispose()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.probe()
            except Exception:  # a probe bug must not end the monitor; the report goes stale
                log.exception("health probe failed")
