"""Bot supervisors: answer needs-help alerts through the public API, as a person at /supervise.

A `BotSupervisor` polls ``GET /api/alerts?open=true`` (every `poll_s`), filters out robots
someone has taken over (``GET /api/supervision/robots``), and takes the most urgent robot
over (``POST /api/robots/{id}/takeover`` with its ``alarm_id``). A 409 is normal (another
supervisor got it first, or the episode ended): the bot counts a refusal and moves on. It
then drives the robot through the tutor socket (``/api/teleop/ws``) with a fresh
`ScriptedExpert` planned from the current frame, one ``target`` command per tick at
`command_hz`, until the next subtask completes (``until="subtask"``), the task is complete
(``until="done"``) or `correction_limit_s` passes, and hands the robot back: ``resume`` (the
policy drives on from the corrected state) or, past the limit or when the script ran out
without reaching the goal, ``end`` with outcome ``failure``.

`run_bot_supervisors` is the ``dfactory bot-supervisor`` command: accounts
(``bot-supervisor-000``, … with the supervisor role), one API token each for the run
(revoked at the end), the bots in one event loop, and `summarize`'s JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import httpx
import numpy as np
import orjson
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from bots import accounts
from bots.client import RECONNECT_DELAY_S, RECONNECT_TRIES, BotError, Credentials
from bots.messages import MalformedStateError, command_message, frame_from_state
from bots.pilot import PERCEPTION_PERIOD_S
from bots.runner import BaseUrls, replica_url
from sim_fleet.robot import workcell
from sim_fleet.tasks import TaskProgress, get_task
from sim_fleet.tasks.expert import ScriptedExpert

__all__ = [
    "BotSupervisor",
    "SupervisorReport",
    "Until",
    "run_bot_supervisors",
    "run_supervisors",
    "summarize",
]

Until = Literal["subtask", "done"]
SUPERVISOR_ROLE = "supervisor"
SUPERVISOR_PREFIX = "bot-supervisor"
SUPERVISOR_TOKEN_NAME = "bot supervisor run"
# No state of the robot taken over for this long: the correction is given up [s].
STATE_TIMEOUT_S = 10.0
# The script ran to its end without reaching the goal: look this long, then give up [s].
SETTLE_S = 1.0
# An alert refused with a 409 is not tried again for this long [s] (its episode is ending).
REFUSED_BACKOFF_S = 3.0
ARRIVAL_INTERVAL_S = 0.05


@dataclass
class SupervisorReport:
    """What one bot supervisor did.

    Attributes:
        username: the bot's account.
        alerts_seen: ids of the open alerts its polls showed.
        takeovers: takeovers the server granted.
        refused: takeovers refused with a 409 (someone else was first, the episode ended).
        corrections_resumed: hand-backs with ``resume`` (goal reached).
        corrections_ended: hand-backs with ``end`` (time limit, or the script ran out).
        takeover_ms: per takeover, request → the first state showing its command applied [ms].
        correction_s: per hand-back, the first applied command → the hand-back [s].
        interventions: (robot id, episode id, hand-back action) per hand-back.
        errors: one line per failure.
    """

    username: str
    alerts_seen: set[int] = field(default_factory=set)
    takeovers: int = 0
    refused: int = 0
    corrections_resumed: int = 0
    corrections_ended: int = 0
    takeover_ms: list[float] = field(default_factory=list)
    correction_s: list[float] = field(default_factory=list)
    interventions: list[tuple[str, str, str]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class _Taken:
    robot_id: str
    episode_id: str
    task: str
    requested_at: float  # perf_counter at the takeover request


class BotSupervisor:
    """One bot supervisor (module docstring).

    Args:
        base_url: the API, e.g. ``http://127.0.0.1:8000``.
        credentials: the bot's account, with an API token.
        duration_s: wall time after which no robot is taken over [s]; a correction under
            way is finished.
        until: correct until the next ``subtask`` completes or the task is ``done``.
        correction_limit_s: a correction still short of its goal after this long ends the
            episode as a failure [s].
        poll_s: period of the alert polls [s].
        command_hz: command rate while driving [Hz].

    Raises:
        ValueError: no token, or `until` not one of subtask, done.
    """

    def __init__(
        self,
        base_url: str,
        credentials: Credentials,
        *,
        duration_s: float,
        until: Until = "subtask",
        correction_limit_s: float = 40.0,
        poll_s: float = 0.5,
        command_hz: float = 30.0,
    ) -> None:
        if credentials.token is None:
            raise ValueError(f"bot supervisor {credentials.username} needs an API token")
        if until not in ("subtask", "done"):
            raise ValueError(f"until {until!r}; expected 'subtask' or 'done'")
        self.base_url = base_url.rstrip("/")
        self.headers = {"Authorization": f"Bearer {credentials.token}"}
        self.duration_s = duration_s
        self.until = until
        self.correction_limit_s = correction_limit_s
        self.poll_s = poll_s
        self.period_s = 1.0 / command_hz
        self.report = SupervisorReport(credentials.username)
        self._robot_id: str | None = None
        self._state: dict[str, Any] | None = None
        self._refused_at: dict[int, float] = {}
        self._reconnects = 0

    async def run(self) -> SupervisorReport:
        """Answer alerts until `duration_s` has passed; never raises. A connection that
        drops (the API restarting) is opened again, at most `RECONNECT_TRIES` times."""
        deadline = time.monotonic() + self.duration_s
        while True:
            failed = await self._connected(deadline)
            if failed is None:
                return self.report
            self.report.errors.append(failed)
            if time.monotonic() >= deadline or self._reconnects >= RECONNECT_TRIES:
                return self.report
            self._reconnects += 1
            await asyncio.sleep(RECONNECT_DELAY_S)

    async def _connected(self, deadline: float) -> str | None:
        """One connection's work until `deadline` (monotonic [s]); the failure, if any."""
        url = "ws" + self.base_url.removeprefix("http") + "/api/teleop/ws"
        try:
            async with (
                httpx.AsyncClient(
                    base_url=self.base_url, headers=self.headers, timeout=30.0
                ) as http,
                connect(
                    url, additional_headers=self.headers, compression=None, open_timeout=30
                ) as ws,
            ):
                receiver = asyncio.create_task(self._receive(ws))
                try:
                    await self._watch(http, ws, deadline)
                finally:
                    receiver.cancel()
                    with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
                        await receiver
        except BotError as exc:
            return str(exc)
        except (OSError, ConnectionClosed, httpx.HTTPError) as exc:
            return f"{type(exc).__name__}: {exc}"
        return None

    # ------------------------------------------------------------------ alerts

    async def _watch(self, http: httpx.AsyncClient, ws: ClientConnection, deadline: float) -> None:
        while time.monotonic() < deadline:
            alert = await self._pick(http)
            if alert is None:
                await asyncio.sleep(self.poll_s)
                continue
            taken = await self._take_over(http, alert)
            if taken is not None:
                await self._correct(http, ws, taken)

    async def _pick(self, http: httpx.AsyncClient) -> dict[str, Any] | None:
        """The most urgent open alert whose robot no one has taken over, or None."""
        res = await http.get("/api/alerts", params={"open": "true"})
        if res.status_code != 200:
            raise BotError(f"GET /api/alerts: {res.status_code} {res.text[:200]}")
        now = time.monotonic()
        alerts = []
        for alert in res.json()["items"]:  # most urgent first, then oldest first
            self.report.alerts_seen.add(int(alert["id"]))
            if now - self._refused_at.get(int(alert["id"]), -REFUSED_BACKOFF_S) >= (
                REFUSED_BACKOFF_S
            ):
                alerts.append(alert)
        if not alerts:
            return None
        res = await http.get("/api/supervision/robots")
        if res.status_code != 200:
            raise BotError(f"GET /api/supervision/robots: {res.status_code} {res.text[:200]}")
        taken = {r["robot_id"] for r in res.json()["items"] if r["taken_over_by"] is not None}
        return next((a for a in alerts if a["robot_id"] not in taken), None)

    async def _take_over(self, http: httpx.AsyncClient, alert: dict[str, Any]) -> _Taken | None:
        robot_id = str(alert["robot_id"])
        self._robot_id, self._state = robot_id, None
        requested_at = time.perf_counter()
        res = await http.post(f"/api/robots/{robot_id}/takeover", json={"alarm_id": alert["id"]})
        if res.status_code == 409:
            self.report.refused += 1
            self._refused_at[int(alert["id"])] = time.monotonic()
            self._robot_id = None
            return None
        if res.status_code != 200:
            self.report.errors.append(f"takeover of {robot_id}: {res.status_code} {res.text[:200]}")
            self._refused_at[int(alert["id"])] = time.monotonic()
            self._robot_id = None
            return None
        self.report.takeovers += 1
        body = res.json()
        return _Taken(robot_id, str(body["episode_id"]), str(body["task"]), requested_at)

    # ------------------------------------------------------------------ driving

    async def _receive(self, ws: ClientConnection) -> None:
        async for raw in ws:
            message = orjson.loads(raw)
            kind = message.get("type")
            if kind == "state" and message.get("robot_id") == self._robot_id:
                self._state = message
            elif kind == "error" and message.get("code") != "no_robot":
                self.report.errors.append(f"{message.get('code')}: {message.get('message')}")

    async def _correct(self, http: httpx.AsyncClient, ws: ClientConnection, taken: _Taken) -> None:
        """Drive the robot taken over toward the goal, then hand it back."""
        action = await self._drive(ws, taken)
        body: dict[str, Any] = {"action": action}
        if action == "end":
            body["outcome"] = "failure"
        res = await http.post(f"/api/robots/{taken.robot_id}/handback", json=body)
        self._robot_id, self._state = None, None
        if res.status_code != 200:
            self.report.errors.append(
                f"handback of {taken.robot_id}: {res.status_code} {res.text[:200]}"
            )
            return
        if action == "resume":
            self.report.corrections_resumed += 1
        else:
            self.report.corrections_ended += 1
        self.report.interventions.append((taken.robot_id, taken.episode_id, action))

    async def _drive(self, ws: ClientConnection, taken: _Taken) -> str:
        """Send the expert's commands at the command rate; the hand-back action."""
        task = get_task(taken.task)
        expert = ScriptedExpert(task, workcell.OBJECT_NAMES)
        progress = TaskProgress(task, workcell.OBJECT_NAMES)
        baseline: int | None = None
        perceived_at_s = -float("inf")
        applied_at: float | None = None
        script_over_at: float | None = None
        seq = 0
        started = last_state_at = time.monotonic()
        next_tick = started
        while True:
            now = time.monotonic()
            if now - started > self.correction_limit_s:
                self._record_correction(applied_at, now)
                return "end"
            state = self._state
            ours = (
                state is not None
                and state.get("episode_id") == taken.episode_id
                and state.get("state") == "teleop"
            )
            if not ours:
                if now - last_state_at > STATE_TIMEOUT_S:
                    self.report.errors.append(
                        f"no state of {taken.robot_id} taken over for {STATE_TIMEOUT_S:.0f} s"
                    )
                    self._record_correction(applied_at, now)
                    return "end"
                await asyncio.sleep(self.period_s / 3)
                continue
            assert state is not None
            last_state_at = now
            if applied_at is None and int(state.get("seq", -1)) >= 1:
                applied_at = now
                self.report.takeover_ms.append((time.perf_counter() - taken.requested_at) * 1e3)
            try:
                frame = frame_from_state(state)
            except MalformedStateError as exc:
                raise BotError(f"state of {taken.robot_id}: {exc}") from None
            if frame.t_s - perceived_at_s >= PERCEPTION_PERIOD_S:
                perceived_at_s = frame.t_s
                progress.update(frame)
                if baseline is None:
                    baseline = len(progress.completed)  # what was done before the takeover
            reached = progress.success or (
                self.until == "subtask" and len(progress.completed) > (baseline or 0)
            )
            if reached and applied_at is not None:
                self._record_correction(applied_at, now)
                return "resume"
            if expert.done:
                script_over_at = script_over_at or now
                if now - script_over_at > SETTLE_S:
                    self._record_correction(applied_at, now)
                    return "end"
            seq += 1
            message = command_message(expert.next_command(frame), seq, time.time() * 1e3)
            await ws.send(orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY).decode())
            next_tick += self.period_s
            delay = next_tick - time.monotonic()
            if delay < -self.period_s:
                next_tick = time.monotonic()  # fell behind: skip ticks rather than burst
            await asyncio.sleep(max(0.0, delay))

    def _record_correction(self, applied_at: float | None, now: float) -> None:
        if applied_at is not None:
            self.report.correction_s.append(now - applied_at)


# ---------------------------------------------------------------------- runs


async def run_supervisors(
    base_url: BaseUrls,
    credentials: Sequence[Credentials],
    *,
    duration_s: float,
    until: Until = "subtask",
    correction_limit_s: float = 40.0,
    poll_s: float = 0.5,
    arrival_interval_s: float = ARRIVAL_INTERVAL_S,
) -> list[SupervisorReport]:
    """Run one bot supervisor per credential for `duration_s` [s], arriving one every
    `arrival_interval_s` [s] (0: all at once). With several `base_url` replicas,
    supervisor k talks to replica k mod their number."""
    bots = [
        BotSupervisor(
            replica_url(base_url, k),
            creds,
            duration_s=duration_s,
            until=until,
            correction_limit_s=correction_limit_s,
            poll_s=poll_s,
        )
        for k, creds in enumerate(credentials)
    ]

    async def arrive(k: int, bot: BotSupervisor) -> SupervisorReport:
        await asyncio.sleep(k * arrival_interval_s)
        return await bot.run()

    return list(await asyncio.gather(*(arrive(k, bot) for k, bot in enumerate(bots))))


def _percentile(values: Sequence[float], q: float, digits: int = 1) -> float | None:
    return round(float(np.percentile(values, q)), digits) if values else None


def summarize(reports: Sequence[SupervisorReport], wall_s: float) -> dict[str, Any]:
    """One flat summary of a run of bot supervisors; wall_s is its duration in [s]."""
    takeover_ms = [ms for r in reports for ms in r.takeover_ms]
    correction_s = [s for r in reports for s in r.correction_s]
    errors = [f"{r.username}: {e}" for r in reports for e in r.errors]
    return {
        "supervisors": len(reports),
        "wall_s": round(wall_s, 2),
        "alerts_seen": len(set().union(*(r.alerts_seen for r in reports))),
        "takeovers": sum(r.takeovers for r in reports),
        "refused": sum(r.refused for r in reports),
        "corrections_resumed": sum(r.corrections_resumed for r in reports),
        "corrections_ended": sum(r.corrections_ended for r in reports),
        "takeover_p50_ms": _percentile(takeover_ms, 50),
        "takeover_p99_ms": _percentile(takeover_ms, 99),
        "correction_s_p50": _percentile(correction_s, 50, 2),
        "errors": len(errors),
        "error_samples": errors[:5],
    }


def run_bot_supervisors(
    database_url: str,
    secret_key: str,
    base_url: str,
    *,
    count: int,
    duration_s: float,
    until: Until = "subtask",
    correction_limit_s: float = 40.0,
) -> dict[str, Any]:
    """Ensure `count` bot supervisor accounts exist, give each a token for this run, run
    them against the API at base_url for `duration_s` [s], revoke the tokens, summarize."""
    usernames = accounts.ensure_bot_users(
        database_url, secret_key, count, role=SUPERVISOR_ROLE, prefix=SUPERVISOR_PREFIX
    )
    credentials = accounts.mint_tokens(database_url, usernames, SUPERVISOR_TOKEN_NAME)
    started = time.monotonic()
    try:
        reports = asyncio.run(
            run_supervisors(
                base_url,
                credentials,
                duration_s=duration_s,
                until=until,
                correction_limit_s=correction_limit_s,
            )
        )
    finally:
        accounts.revoke_tokens(database_url, usernames, SUPERVISOR_TOKEN_NAME)
    return summarize(reports, time.monotonic() - started)
