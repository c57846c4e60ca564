"""Series read at scrape time from the database and Redis (``FactoryCollector``).

Nothing runs between scrapes: each scrape runs the counts of `backend.metrics.service` and
one Redis pipeline over the hashes the fleet, the policy runners and the workers keep
(``fleet:robots``, ``fleet:shards``, ``fleet:deployments``, ``fleet:pilots``,
``workers:heartbeat``). These series are the same whichever API replica answers. A source
that cannot be read is reported by ``dfactory_metrics_source_up{source=…} 0`` and its series
are left out, so the scrape still answers with the rest.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import orjson
import redis
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from backend import __version__
from backend.episodes.ingest import DEAD_LETTER_STREAM
from backend.metrics import service
from sim_fleet import bus
from sim_fleet.pilot import deployments
from workers.heartbeat import HEARTBEAT_KEY, HEARTBEAT_TIMEOUT_S, decode_beats

log = logging.getLogger("dfactory.metrics")

QUANTILES = (("0.5", "p50"), ("0.99", "p99"))
# Timing a shard publishes as ``<key>_p50_ms``/``<key>_p99_ms`` → (series, help).
SHARD_TIMINGS = {
    "tick": (
        "dfactory_shard_tick_duration_seconds",
        "Wall time of one shard tick over its last heartbeat period, by quantile.",
    ),
    "late": (
        "dfactory_shard_tick_lateness_seconds",
        "How late shard ticks started against their schedule, by quantile.",
    ),
    "publish_after": (
        "dfactory_shard_state_publish_delay_seconds",
        "How far into a tick robot states were published, by quantile.",
    ),
    "command_age": (
        "dfactory_teleop_command_apply_delay_seconds",
        "Teleop and policy command latency the server sees: the API's publish to the tick "
        "that applied the command, by quantile.",
    ),
}
PILOT_TIMINGS = {
    "inference_ms": (
        "dfactory_policy_runner_inference_seconds",
        "Policy inference time per batch, by quantile.",
    ),
    "staleness_ms": (
        "dfactory_policy_runner_chunk_staleness_seconds",
        "Observation to action chunk in hand, in seconds of sim time, by quantile.",
    ),
}


def _gauge(name: str, doc: str, labels: Iterable[str] = ()) -> GaugeMetricFamily:
    return GaugeMetricFamily(name, doc, labels=list(labels))


def _quantile_gauges(
    specs: Mapping[str, tuple[str, str]],
    label: str,
    sources: Mapping[str, Mapping[str, Any]],
    key_format: str,
) -> Iterator[Metric]:
    """One gauge per spec, labelled (``label``, quantile), from values in [ms] found in
    each source under ``key_format.format(key=…, q=p50|p99)``."""
    for key, (name, doc) in specs.items():
        family = _gauge(name, doc, (label, "quantile"))
        for source_id, stats in sources.items():
            for quantile, suffix in QUANTILES:
                value = stats.get(key_format.format(key=key, q=suffix))
                if isinstance(value, int | float):
                    family.add_metric([source_id, quantile], float(value) / 1000.0)
        yield family


class FactoryCollector(Collector):
    """The factory's state as Prometheus series, read when ``collect`` is called.

    Args:
        db: a session for the counts (read only).
        client: a redis-py client (bytes responses) for the fleet's hashes.
        heartbeat_timeout_s: a robot or shard heartbeat older than this is offline [s].
    """

    def __init__(self, db: Session, client: redis.Redis, heartbeat_timeout_s: float) -> None:
        self.db = db
        self.client = client
        self.heartbeat_timeout_s = heartbeat_timeout_s

    def collect(self) -> Iterator[Metric]:
        info = GaugeMetricFamily("dfactory_build_info", "The API's version.", labels=["version"])
        info.add_metric([__version__], 1.0)
        yield info
        up = _gauge(
            "dfactory_metrics_source_up",
            "1 when the source of the series below could be read in this scrape.",
            ("source",),
        )
        database = self._database_series()
        fleet = self._redis_series()
        up.add_metric(["database"], 1.0 if database is not None else 0.0)
        up.add_metric(["redis"], 1.0 if fleet is not None else 0.0)
        yield up
        yield from database or ()
        yield from fleet or ()

    # -- database -----------------------------------------------------------------------

    def _database_series(self) -> list[Metric] | None:
        try:
            return list(self._database_metrics())
        except SQLAlchemyError as exc:
            log.warning("metrics: database unreadable: %s", exc)
            self.db.rollback()
            return None

    def _database_metrics(self) -> Iterator[Metric]:
        db = self.db
        jobs = _gauge("dfactory_jobs", "Jobs by kind and state.", ("kind", "state"))
        for (kind, state), n in sorted(service.jobs_by_kind_and_state(db).items()):
            jobs.add_metric([kind, state], n)
        yield jobs

        episodes = _gauge(
            "dfactory_episodes", "Episodes not deleted, by mode and status.", ("mode", "status")
        )
        recorded = _gauge(
            "dfactory_episodes_recorded_seconds",
            "Recorded time of the episodes not deleted, by mode and status, in seconds.",
            ("mode", "status"),
        )
        for (mode, state), (n, seconds) in sorted(service.episodes_by_mode_and_status(db).items()):
            episodes.add_metric([mode, state], n)
            recorded.add_metric([mode, state], seconds)
        yield episodes
        yield recorded

        stored = CounterMetricFamily(
            "dfactory_labels_stored",
            "Labels stored, by kind (a label replaced by its labeler counts, as does its "
            "replacement).",
            labels=["kind"],
        )
        last_minute = _gauge(
            "dfactory_labels_last_minute",
            "Labels stored in the last 60 seconds, by kind.",
            ("kind",),
        )
        for kind, (total, recent) in sorted(service.labels_by_kind(db).items()):
            stored.add_metric([kind], total)
            last_minute.add_metric([kind], recent)
        yield stored
        yield last_minute

        waiting, oldest_s = service.queue_waiting(db)
        queue = _gauge("dfactory_queue_waiting_tutors", "Tutors waiting in the queue for a robot.")
        queue.add_metric([], waiting)
        yield queue
        wait = _gauge(
            "dfactory_queue_oldest_wait_seconds",
            "How long the tutor waiting longest has waited, in seconds (0 when none waits).",
        )
        wait.add_metric([], oldest_s)
        yield wait
        sessions = _gauge(
            "dfactory_teleop_sessions_active", "Teleop sessions holding a robot (tutors on robots)."
        )
        sessions.add_metric([], service.active_teleop_sessions(db))
        yield sessions

        alerts = _gauge(
            "dfactory_alerts_open", "Unresolved supervision alerts, by reason.", ("reason",)
        )
        for reason, n in sorted(service.open_alerts_by_reason(db).items()):
            alerts.add_metric([reason], n)
        yield alerts
        interventions = _gauge(
            "dfactory_interventions_active",
            "Policy robots a supervisor has taken over and not yet handed back.",
        )
        interventions.add_metric([], service.active_interventions(db))
        yield interventions

    # -- redis --------------------------------------------------------------------------

    def _redis_series(self) -> list[Metric] | None:
        try:
            pipe = self.client.pipeline(transaction=False)
            for key in (
                bus.ROBOTS_KEY,
                bus.SHARDS_KEY,
                deployments.DEPLOYMENTS_KEY,
                deployments.PILOTS_KEY,
                HEARTBEAT_KEY,
            ):
                pipe.hgetall(key)
            pipe.xlen(DEAD_LETTER_STREAM)
            robots, shards, deployed, pilots, beats, dead_letters = pipe.execute()
            now = time.time()
            metrics = [
                *self._robot_metrics(robots, now),
                *self._shard_metrics(shards, now),
                *self._pilot_metrics(deployed, pilots, now),
            ]
        except (redis.RedisError, ValueError, KeyError, TypeError) as exc:
            # Unreachable, or an entry not in the shape its writer documents.
            log.warning("metrics: redis unreadable: %s", exc)
            return None
        alive = sum(b.alive(now, HEARTBEAT_TIMEOUT_S) for b in decode_beats(beats))
        workers = _gauge("dfactory_workers_up", "Job workers whose heartbeat is fresh.")
        workers.add_metric([], alive)
        metrics.append(workers)
        dead = _gauge(
            "dfactory_fleet_events_dead_letters",
            "Fleet events the database refused repeatedly, kept in fleet:events:dead.",
        )
        dead.add_metric([], int(dead_letters))
        metrics.append(dead)
        return metrics

    def _robot_metrics(self, raw: Mapping[bytes, bytes], now: float) -> Iterator[Metric]:
        states: Counter[str] = Counter()
        for entry in bus.decode_registry(raw):
            online = entry.online(now, self.heartbeat_timeout_s)
            states[entry.state if online else "offline"] += 1
        robots = _gauge(
            "dfactory_robots",
            "Robots in the fleet registry, by state (offline: silent).",
            ("state",),
        )
        for state, n in sorted(states.items()):
            robots.add_metric([state], n)
        yield robots

    def _shard_metrics(self, raw: Mapping[bytes, bytes], now: float) -> Iterator[Metric]:
        up = _gauge("dfactory_shard_up", "1 while the shard's heartbeat is fresh.", ("shard",))
        age = _gauge(
            "dfactory_shard_heartbeat_age_seconds", "Age of the shard's last heartbeat.", ("shard",)
        )
        ticks = CounterMetricFamily(
            "dfactory_shard_ticks", "Ticks the shard process has run.", labels=["shard"]
        )
        robots = _gauge("dfactory_shard_robots", "Robots the shard simulates.", ("shard",))
        driven = _gauge(
            "dfactory_shard_driven_robots", "Robots driven by a tutor or a policy.", ("shard",)
        )
        phases = _gauge(
            "dfactory_shard_phase_seconds",
            "Mean time per tick spent in each phase of the tick.",
            ("shard", "phase"),
        )
        pace = _gauge(
            "dfactory_shard_real_time_factor",
            "Sim seconds the shard ran per wall second over its last heartbeat period "
            "(below 1: its ticks fall behind real time).",
            ("shard",),
        )
        online: dict[str, dict[str, Any]] = {}
        for value in raw.values():
            status: dict[str, Any] = orjson.loads(value)
            shard = str(status.get("shard", ""))
            age_s = max(0.0, now - float(status.get("heartbeat_at", 0.0)))
            fresh = age_s <= self.heartbeat_timeout_s
            up.add_metric([shard], 1.0 if fresh else 0.0)
            age.add_metric([shard], age_s)
            if not fresh:  # a dead shard's last timings would read as current
                continue
            online[shard] = status
            ticks.add_metric([shard], int(status.get("ticks", 0)))
            robots.add_metric([shard], int(status.get("robots", 0)))
            driven.add_metric([shard], int(status.get("driven", 0)))
            if (factor := status.get("real_time_factor")) is not None:
                pace.add_metric([shard], float(factor))
            for key, spent_ms in status.items():
                if key.startswith("phase_") and key.endswith("_ms"):
                    phase = key.removeprefix("phase_").removesuffix("_ms")
                    phases.add_metric([shard, phase], float(spent_ms) / 1000.0)
        yield from (up, age, ticks, robots, driven, phases, pace)
        yield from _quantile_gauges(SHARD_TIMINGS, "shard", online, "{key}_{q}_ms")

    def _pilot_metrics(
        self, deployed: Mapping[bytes, bytes], raw: Mapping[bytes, bytes], now: float
    ) -> Iterator[Metric]:
        by_status: Counter[str] = Counter({"driven": 0, "taken_over": 0, "unclaimed": 0})
        for value in deployed.values():
            entry = deployments.Deployment.decode(value)
            if entry.paused_by is not None:
                by_status["taken_over"] += 1
            else:
                by_status["driven" if entry.held(now) else "unclaimed"] += 1
        robots = _gauge(
            "dfactory_deployed_robots",
            "Robots deployed to a policy: driven by a runner, taken over by a supervisor, "
            "or waiting for a runner.",
            ("status",),
        )
        for status, n in sorted(by_status.items()):
            robots.add_metric([status], n)
        yield robots

        online: dict[str, dict[str, Any]] = {}
        for key, value in raw.items():
            stats: dict[str, Any] = orjson.loads(value)
            if now - float(stats.get("heartbeat_at", 0.0)) <= deployments.PILOT_TIMEOUT_S:
                online[key.decode() if isinstance(key, bytes) else str(key)] = stats
        runners = _gauge("dfactory_policy_runners", "Policy runners whose stats are fresh.")
        runners.add_metric([], len(online))
        yield runners
        per_runner = {
            "robots": ("dfactory_policy_runner_robots", "Robots the runner holds."),
            "commands_per_s": (
                "dfactory_policy_runner_commands_per_second",
                "Commands the runner sent per second.",
            ),
            "cpu_cores": ("dfactory_policy_runner_cpu_cores", "CPU the runner used, in cores."),
        }
        for stat, (name, doc) in per_runner.items():
            family = _gauge(name, doc, ("runner",))
            for runner, stats in sorted(online.items()):
                number = stats.get(stat)
                if isinstance(number, int | float):
                    family.add_metric([runner], float(number))
            yield family
        yield from _quantile_gauges(PILOT_TIMINGS, "runner", online, "{key}_{q}")
