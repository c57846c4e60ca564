"""What the bots of a load test did, what the platform stored, and the comparison of the two.

Pure: no I/O. The runner fills a `Ledger` while the bots work (ids the server handed back,
2xx counts, requests with their latency and time) and a `PlatformRecord` once the run is
over (read from the API and the database after a grace period); `compare` turns both into
the flat result ``dfactory loadtest`` prints.

An episode is lost when the server acknowledged it to its tutor bot (its ``episode``
``finished`` message, sent once the registry row is committed) but the registry has no
ended row with a file for it, or when a tutor drove it without that acknowledgement (the
``finish`` lost with a killed API, the shard killed under it) and the registry never ended
it: such an episode may end in any state, ``recovered`` from its partial file included,
but never stay missing or recording; a label is lost when a labeler got a 2xx for it but
its table holds fewer of that kind by that labeler; an intervention is lost when a
supervisor bot's hand-back was acknowledged but no intervention row of that episode and
action exists. A job is lost when its id is not listed, and duplicated when it was run
more than once (``attempts`` above one) or left more than one result row.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "JobRecord",
    "Ledger",
    "PlatformRecord",
    "Request",
    "compare",
    "percentile",
    "rate_per_minute",
]


@dataclass(frozen=True, slots=True)
class Request:
    """One REST request of the load test's clients.

    Attributes:
        t_s: when it was sent, in [s] since the run started.
        name: what it was, e.g. ``GET /api/episodes``.
        ms: its latency in [ms].
        ok: it got a 2xx (or an expected 4xx, see the runner).
    """

    t_s: float
    name: str
    ms: float
    ok: bool


@dataclass
class Ledger:
    """What the bots and clients of one run did, as they saw it.

    Attributes:
        episodes_recorded: ids of the episodes the server acknowledged to tutor bots as
            ended and registered.
        episodes_in_flight: ids of episodes tutor bots drove that the server never
            acknowledged as ended (the ``finish`` or its answer lost in a fault).
        labels_sent: labels acknowledged with a 2xx, per (labeler username, kind).
        interventions_made: (episode id, hand-back action) per acknowledged hand-back.
        jobs_submitted: ids of the jobs accepted with a 201, in submission order.
        requests: the REST clients' requests.
        errors: (t_s or None when unknown, source, message) per failure.
        teleop_latency_ms: the tutor bots' command → state latencies in [ms].
    """

    episodes_recorded: list[str] = field(default_factory=list)
    episodes_in_flight: list[str] = field(default_factory=list)
    labels_sent: Counter[tuple[str, str]] = field(default_factory=Counter)
    interventions_made: list[tuple[str, str]] = field(default_factory=list)
    jobs_submitted: list[str] = field(default_factory=list)
    requests: list[Request] = field(default_factory=list)
    errors: list[tuple[float | None, str, str]] = field(default_factory=list)
    teleop_latency_ms: list[float] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class JobRecord:
    """A job as the platform holds it: its status, how often it ran, its result rows."""

    status: str
    attempts: int
    results: int


@dataclass
class PlatformRecord:
    """What the platform stored of one run, read after it.

    Attributes:
        episodes_stored: ids of the recorded episodes the registry shows ended with a file.
        episodes_ended: ids of the episodes in flight the registry shows ended, in any
            state (``recovered`` included).
        labels_stored: label rows per (labeler username, kind) made during the run.
        interventions_stored: (episode id, action) of the bot supervisors' ended
            interventions made during the run.
        jobs: per submitted id that the platform lists, its record.
        jobs_listed: every id the job listing returned (an id twice is a duplicate).
        episodes_recovered: episodes started during the run that a restarted shard
            recovered from their partial file (status ``recovered``).
    """

    episodes_stored: set[str] = field(default_factory=set)
    episodes_ended: set[str] = field(default_factory=set)
    labels_stored: Counter[tuple[str, str]] = field(default_factory=Counter)
    interventions_stored: list[tuple[str, str]] = field(default_factory=list)
    jobs: dict[str, JobRecord] = field(default_factory=dict)
    jobs_listed: list[str] = field(default_factory=list)
    episodes_recovered: int = 0


def percentile(values: Sequence[float], q: float, digits: int = 1) -> float | None:
    """The q-th percentile of values, rounded; None when there are none."""
    return round(float(np.percentile(values, q)), digits) if len(values) else None


def rate_per_minute(times_s: Iterable[float], duration_s: float, bin_s: float) -> list[float]:
    """Events per minute in consecutive bins of `bin_s` [s] over [0, duration_s)."""
    bins = max(1, int(np.ceil(duration_s / bin_s)))
    counts = np.zeros(bins)
    for t in times_s:
        if 0.0 <= t < bins * bin_s:
            counts[int(t // bin_s)] += 1
    return [round(float(c) * 60.0 / bin_s, 2) for c in counts]


def _multiset_gap(made: Iterable[Any], stored: Iterable[Any]) -> tuple[int, int]:
    """(made but not stored, stored but not made), counting repeats."""
    want, have = Counter(made), Counter(stored)
    return sum((want - have).values()), sum((have - want).values())


def compare(ledger: Ledger, platform: PlatformRecord) -> dict[str, Any]:
    """The comparison of what the bots did with what the platform stored (module docstring).

    ``ledger_match`` is true when nothing the bots were told was kept is missing and no
    job ran twice; labels or interventions the platform holds beyond the ledger
    (``*_unacknowledged``: a response lost on the way back) do not break it.
    """
    recorded = set(ledger.episodes_recorded)
    in_flight = set(ledger.episodes_in_flight) - recorded
    in_flight_missing = len(in_flight - platform.episodes_ended)
    episodes_lost = len(recorded - platform.episodes_stored) + in_flight_missing
    labels_lost, labels_unacknowledged = _multiset_gap(
        ledger.labels_sent.elements(), platform.labels_stored.elements()
    )
    interventions_lost, interventions_unacknowledged = _multiset_gap(
        ledger.interventions_made, platform.interventions_stored
    )
    listed = Counter(platform.jobs_listed)
    submitted = list(dict.fromkeys(ledger.jobs_submitted))
    jobs_lost = sum(1 for job_id in submitted if job_id not in platform.jobs)
    jobs_duplicated = sum(
        1
        for job_id in submitted
        if listed[job_id] > 1
        or (
            (record := platform.jobs.get(job_id)) is not None
            and (record.attempts > 1 or record.results > 1)
        )
    )
    statuses = Counter(platform.jobs[j].status for j in submitted if j in platform.jobs)
    requests_ok = [r.ms for r in ledger.requests if r.ok]
    return {
        "episodes_recorded": len(recorded),
        "episodes_stored": len(recorded & platform.episodes_stored),
        "episodes_lost": episodes_lost,
        "episodes_in_flight": len(in_flight),
        "episodes_in_flight_missing": in_flight_missing,
        "labels_sent": sum(ledger.labels_sent.values()),
        "labels_stored": sum(platform.labels_stored.values()),
        "labels_lost": labels_lost,
        "labels_unacknowledged": labels_unacknowledged,
        "interventions_made": len(ledger.interventions_made),
        "interventions_stored": len(platform.interventions_stored),
        "interventions_lost": interventions_lost,
        "interventions_unacknowledged": interventions_unacknowledged,
        "jobs_submitted": len(submitted),
        "jobs_succeeded": statuses.get("succeeded", 0),
        "jobs_failed": statuses.get("failed", 0),
        "jobs_unfinished": sum(statuses.get(s, 0) for s in ("queued", "running")),
        "jobs_lost": jobs_lost,
        "jobs_duplicated": jobs_duplicated,
        "requests": len(ledger.requests),
        "errors": len(ledger.errors),
        "error_samples": [f"{source}: {message}" for _, source, message in ledger.errors[:5]],
        "ledger_match": episodes_lost == 0
        and labels_lost == 0
        and interventions_lost == 0
        and jobs_lost == 0
        and jobs_duplicated == 0,
        "teleop_latency_p50_ms": percentile(ledger.teleop_latency_ms, 50, 2),
        "teleop_latency_p99_ms": percentile(ledger.teleop_latency_ms, 99, 2),
        "rest_latency_p50_ms": percentile(requests_ok, 50),
        "rest_latency_p99_ms": percentile(requests_ok, 99),
    }
