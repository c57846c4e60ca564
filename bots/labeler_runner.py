"""Run N bot labelers in one asyncio process and summarize what they did.

`run_labelers` runs already-authenticated bots (one `LabelerBot` each, gathered);
`summarize_labelers` turns their reports into the one JSON object ``dfactory bot-labeler``
and ``dfactory bench label`` print. `run_bot_labelers` is the whole ``dfactory
bot-labeler`` command: accounts, one API token per bot, the run, and revoking the tokens.

Each bot waits most of its time (it "watches" the replay), so one event loop carries
fifty of them with little CPU.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from bots import accounts
from bots.client import RECONNECT_DELAY_S, RECONNECT_TRIES, Credentials
from bots.labeler import KINDS, LabelerBot, LabelerReport
from bots.labeler_noise import quality_band, sample_noise
from bots.runner import BaseUrls, _event_loop_runner, replica_url

ARRIVAL_INTERVAL_S = 0.05
# Comparisons of episodes closer than this in true quality are not scored for agreement.
AGREEMENT_MIN_GAP = 0.5


def labeler_seed(seed: int, index: int) -> int:
    """The seed of bot labeler `index` in a run seeded with `seed` (its noise, its draws)."""
    return seed * 100_003 + index


async def run_labelers(
    base_url: BaseUrls,
    credentials: Sequence[Credentials],
    *,
    kinds: Sequence[str] = KINDS,
    duration_s: float | None = None,
    seed: int = 0,
    speedup: float = 1.0,
    arrival_interval_s: float = ARRIVAL_INTERVAL_S,
) -> list[LabelerReport]:
    """Run one bot labeler per credential (each with an API token) until the time is up
    or, without `duration_s`, until nothing is left for it. Bots arrive one every
    arrival_interval_s in [s], as labelers starting a shift do. With several `base_url`
    replicas, labeler k talks to replica k mod their number.

    Raises:
        ValueError: a credential without a token, or kinds outside ``KINDS``.
    """
    bots = []
    for k, creds in enumerate(credentials):
        if creds.token is None:
            raise ValueError(f"bot labeler {creds.username} needs an API token")
        bots.append(
            LabelerBot(
                replica_url(base_url, k),
                creds.username,
                creds.token,
                sample_noise(labeler_seed(seed, k)),
                seed=labeler_seed(seed, k),
                kinds=kinds,
                duration_s=duration_s,
                speedup=speedup,
            )
        )

    async def arrive(k: int, bot: LabelerBot) -> LabelerReport:
        await asyncio.sleep(k * arrival_interval_s)
        # The shift ends when it would have without a failure, not a shift after the first.
        deadline = time.monotonic() + (duration_s or 0.0)
        report = await bot.run()
        if duration_s is None:
            return report
        # A bot stopped by a failed request (the API restarting) starts again for what is
        # left of its shift, at most RECONNECT_TRIES times; its report adds up.
        for _ in range(RECONNECT_TRIES):
            if len(report.errors) == 0 or time.monotonic() >= deadline - RECONNECT_DELAY_S:
                break
            errors = len(report.errors)
            await asyncio.sleep(RECONNECT_DELAY_S)
            bot.duration_s = max(0.0, deadline - time.monotonic())
            stored = dict(report.stored or {})
            report = await bot.run()
            if report.stored is not None:
                report.stored = {k: stored.get(k, 0) + n for k, n in report.stored.items()}
            if len(report.errors) == errors:
                break  # the last run ended without a failure
        return report

    return list(await asyncio.gather(*(arrive(k, bot) for k, bot in enumerate(bots))))


def _percentile(values: Sequence[float], q: float, digits: int = 2) -> float | None:
    return round(float(np.percentile(values, q)), digits) if len(values) else None


def comparison_agreement(reports: Sequence[LabelerReport]) -> float | None:
    """Share of decided comparisons (not ties) of episodes at least AGREEMENT_MIN_GAP apart
    in true quality whose winner is the truly better one; None when there are none."""
    decided = [
        (left > right) == (winner == "left")
        for r in reports
        for left, right, winner in r.comparisons
        if winner != "tie" and abs(left - right) >= AGREEMENT_MIN_GAP
    ]
    return round(sum(decided) / len(decided), 3) if decided else None


def summarize_labelers(reports: Sequence[LabelerReport], wall_s: float) -> dict[str, Any]:
    """One flat summary of a run; wall_s is the run's duration in [s].

    ``labels_lost`` counts labels a bot had acknowledged (201) beyond those the API
    stores for it (``GET /api/labels``, counted before and after the run);
    ``labels_unacknowledged`` the stored ones beyond the acknowledged ones (a response
    lost on the way back). ``own_episodes_offered`` counts items that were the labeler's
    own episode.
    """
    submitted: Counter[str] = Counter()
    stored: Counter[str] = Counter()
    lost = unacknowledged = 0
    uncounted = 0
    for r in reports:
        submitted.update(r.submitted)
        if r.stored is None:
            uncounted += 1
            continue
        stored.update(r.stored)
        for kind in set(r.submitted) | set(r.stored):
            gap = r.submitted.get(kind, 0) - r.stored.get(kind, 0)
            lost += max(0, gap)
            unacknowledged += max(0, -gap)
    submit = [ms for r in reports for ms in r.submit_ms]
    replay = [ms for r in reports for ms in r.replay_ms]
    nexts = [ms for r in reports for ms in r.next_ms]
    queues = [ms for r in reports for ms in r.queue_ms]
    qualities = [(truth, label) for r in reports for truth, label in r.qualities]
    errors = [f"{r.username}: {e}" for r in reports for e in r.errors]
    total = sum(submitted.values())
    return {
        "labelers": len(reports),
        "wall_s": round(wall_s, 2),
        "labels": total,
        "labels_by_kind": {kind: submitted.get(kind, 0) for kind in KINDS},
        "labels_per_s": round(total / wall_s, 2) if wall_s > 0 else None,
        "label_submit_p50_ms": _percentile(submit, 50),
        "label_submit_p99_ms": _percentile(submit, 99),
        "label_submit_max_ms": _percentile(submit, 100),
        "replay_open_p50_ms": _percentile(replay, 50),
        "replay_open_p99_ms": _percentile(replay, 99),
        "replay_opens": len(replay),
        "replay_not_modified": sum(r.replay_not_modified for r in reports),
        "next_p50_ms": _percentile(nexts, 50),
        "next_p99_ms": _percentile(nexts, 99),
        "queue_p50_ms": _percentile(queues, 50),
        "queue_p99_ms": _percentile(queues, 99),
        "labels_stored": sum(stored.values()),
        "labels_lost": lost,
        "labels_unacknowledged": unacknowledged,
        "labelers_uncounted": uncounted,
        "own_episodes_offered": sum(r.own_offered for r in reports),
        "comparison_truth_agreement": comparison_agreement(reports),
        "quality_truth_agreement": round(
            sum(quality_band(truth) == label for truth, label in qualities) / len(qualities), 3
        )
        if qualities
        else None,
        "errors": len(errors),
        "error_samples": errors[:5],
    }


def run_bot_labelers(
    database_url: str,
    secret_key: str,
    base_url: str,
    *,
    count: int,
    kinds: Sequence[str] = KINDS,
    duration_s: float | None = None,
    seed: int = 0,
    speedup: float = 1.0,
) -> dict[str, Any]:
    """Ensure `count` bot labeler accounts exist, give each an API token for this run, run
    them against the API at base_url, revoke the tokens, summarize. The summary's
    ``cpu_cores_bots`` is the CPU of this process over the run."""
    usernames = accounts.ensure_bot_users(
        database_url,
        secret_key,
        count,
        role=accounts.LABELER_ROLE,
        prefix=accounts.LABELER_PREFIX,
    )
    credentials = accounts.mint_tokens(database_url, usernames, accounts.LABELER_TOKEN_NAME)
    started, cpu_before = time.monotonic(), time.process_time()
    try:
        reports = _event_loop_runner()(
            run_labelers(
                base_url,
                credentials,
                kinds=kinds,
                duration_s=duration_s,
                seed=seed,
                speedup=speedup,
            )
        )
    finally:
        accounts.revoke_tokens(database_url, usernames, accounts.LABELER_TOKEN_NAME)
    wall_s = time.monotonic() - started
    return {
        **summarize_labelers(reports, wall_s),
        "speedup": speedup,
        "cpu_cores_bots": round((time.process_time() - cpu_before) / wall_s, 2),
    }
