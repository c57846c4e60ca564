"""One bot tutor speaking the public tutor protocol (docs/protocol.md) over HTTP and WebSocket.

The bot logs in like anyone else (``POST /api/auth/login``, or an API token), opens
``/api/teleop/ws``, joins the queue, starts an episode once a robot is assigned, and drives it
with a `Pilot` at `command_hz`: each tick it rebuilds the robot's frame from the latest
``state`` message and sends the pilot's ``command``, ``subtask`` and ``finish`` messages.

Latency is measured as the robot sees it: from sending a command to the first ``state``
whose ``seq`` has reached it, using the ``t_client`` the state echoes (same machine clock).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import ssl
import time
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
import orjson
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed
from websockets.protocol import State

from bots.messages import command_message, frame_from_state
from bots.pilot import Pilot
from bots.style import OperatorStyle

SESSION_COOKIE = "dfactory_session"
# A 'start' waits behind the commands already queued on the socket; allow for a backlog.
START_TIMEOUT_S = 30.0
STATE_TIMEOUT_S = 5.0
# How long a finished episode may take to be registered, then to be listed, in [s].
REGISTRY_WAIT_S = 10.0
LISTING_WAIT_S = 5.0
LEAVE_TIMEOUT_S = 10.0
# Many bots logging in from one address meet the API's login limits (429, 503): wait as told.
LOGIN_RETRY_S = 180.0
# A session that drops (the API restarting, a shard that stopped under the robot) is opened
# again after RECONNECT_DELAY_S, at most RECONNECT_TRIES times per bot: the bot queues again.
RECONNECT_TRIES = 30
RECONNECT_DELAY_S = 1.0
DRIVEN_STATES = ("teleop", "hold")


@functools.cache
def _tls_context() -> ssl.SSLContext:
    # Building a context loads the CA bundle (~40 ms); a hundred bots share one.
    return ssl.create_default_context()


class BotError(RuntimeError):
    """A step of the bot's session failed (login, start, state stream); the message says which."""


@dataclass(frozen=True, slots=True)
class Credentials:
    """How a bot authenticates: a password (logged in over HTTP) or an API token."""

    username: str
    password: str | None = None
    token: str | None = None


@dataclass
class BotReport:
    """What one bot did.

    Attributes:
        username: the bot's account.
        latencies_ms: command → reflecting state latencies in [ms].
        to_server_ms: per latency sample, the part until the shard published the state
            (its ``t_server``): client → API → shard → the tick that applied it → publish.
        commands_sent: command messages sent.
        finished: (episode id, outcome) of every episode the bot sent ``finish`` for.
        acknowledged: ids of the episodes the server announced as ended and registered
            (its ``episode`` ``finished`` message): what the platform confirmed it kept.
        driven: ids of every episode the bot drove, finished or not (a session that
            dropped mid-episode leaves one the platform must still end).
        registered: ids of finished episodes that ``GET /api/episodes`` lists as ended.
        subtasks_pressed: subtask buttons pressed.
        fumbles: fumbled (and redone) grasps.
        errors: one line per ``error`` message or failure.
        driving_s: wall time from the first assignment to the last finish in [s].
        registration_delays_s: per registered episode, the time from sending ``finish`` to
            the server's ``episode`` ``finished`` message (sent once the registry row is
            committed) in [s].
        reconnects: sessions opened again after one dropped.
        finishes_resent: ``finish`` messages sent again on a new session, for an episode
            its robot still recorded after the earlier ``finish`` was lost (`_finish_lost`).
    """

    username: str
    latencies_ms: list[float] = field(default_factory=list)
    to_server_ms: list[float] = field(default_factory=list)
    commands_sent: int = 0
    finished: list[tuple[str, str]] = field(default_factory=list)
    acknowledged: set[str] = field(default_factory=set)
    driven: list[str] = field(default_factory=list)
    registered: set[str] = field(default_factory=set)
    subtasks_pressed: int = 0
    fumbles: int = 0
    errors: list[str] = field(default_factory=list)
    driving_s: float = 0.0
    registration_delays_s: list[float] = field(default_factory=list)
    reconnects: int = 0
    finishes_resent: int = 0


class BotClient:
    """One bot tutor.

    Args:
        base_url: the API, e.g. ``http://127.0.0.1:8000``.
        credentials: the bot's account.
        task: the task the bot queues for.
        style: its operator style.
        seed: seeds each episode's random draws (with the episode number).
        episodes: episodes to finish; None means until `duration_s` has passed.
        duration_s: wall time after which no episode is started and the running one is
            finished as a failure, in [s]; None means no limit.
        command_hz: command rate in [Hz].
    """

    def __init__(
        self,
        base_url: str,
        credentials: Credentials,
        task: str,
        style: OperatorStyle,
        *,
        seed: int = 0,
        episodes: int | None = 1,
        duration_s: float | None = None,
        command_hz: float = 30.0,
    ) -> None:
        if episodes is None and duration_s is None:
            raise ValueError("give episodes, duration_s or both; otherwise the bot never stops")
        self.base_url = base_url.rstrip("/")
        self.credentials = credentials
        self.task = task
        self.style = style
        self.seed = seed
        self.episodes = episodes
        self.duration_s = duration_s
        self.period_s = 1.0 / command_hz
        self.report = BotReport(credentials.username)
        self._state: dict[str, Any] | None = None
        self._measured_seq = -1
        self._seq = 0
        self._assigned = asyncio.Event()
        self._left = asyncio.Event()
        self._finish_sent_at: dict[str, float] = {}
        self._registered_at: dict[str, float] = {}
        self._ws: ClientConnection | None = None
        self._limit: float | None = None
        self._number = 0
        self._done_ids: set[str] = set()

    # ------------------------------------------------------------------ public

    async def run(self, registry_checks: asyncio.Semaphore | None = None) -> BotReport:
        """Log in, drive episodes until done, check they were registered; never raises.

        Args:
            registry_checks: bounds how many bots query the registry at once.
        """
        try:
            async with httpx.AsyncClient(
                base_url=self.base_url, timeout=30.0, verify=_tls_context()
            ) as http:
                headers = await self._authenticate(http)
                if self.duration_s is not None:
                    self._limit = time.monotonic() + self.duration_s
                await self._sessions(headers)
                await self._check_registered(http, headers, registry_checks)
        except BotError as exc:
            self.report.errors.append(str(exc))
        except (OSError, ConnectionClosed, httpx.HTTPError) as exc:
            self.report.errors.append(f"{type(exc).__name__}: {exc}")
        self.report.acknowledged = set(self._registered_at)
        self.report.registration_delays_s = [
            self._registered_at[episode_id] - sent_at
            for episode_id, sent_at in self._finish_sent_at.items()
            if episode_id in self._registered_at
        ]
        return self.report

    # ------------------------------------------------------------------ HTTP

    async def _authenticate(self, http: httpx.AsyncClient) -> dict[str, str]:
        """Headers that authenticate the WebSocket handshake and GET requests."""
        creds = self.credentials
        if creds.token is not None:
            return {"Authorization": f"Bearer {creds.token}"}
        deadline = time.monotonic() + LOGIN_RETRY_S
        while True:
            response = await http.post(
                "/api/auth/login", json={"username": creds.username, "password": creds.password}
            )
            retry_after_s = float(response.headers.get("retry-after", "1"))
            if response.status_code not in (429, 503) or time.monotonic() > deadline:
                break
            await asyncio.sleep(retry_after_s)
        if response.status_code != 200:
            raise BotError(f"login of {creds.username} failed: {response.status_code}")
        cookie = response.cookies.get(SESSION_COOKIE)
        if cookie is None:
            raise BotError(f"login of {creds.username} set no {SESSION_COOKIE} cookie")
        return {"Cookie": f"{SESSION_COOKIE}={cookie}"}

    async def _check_registered(
        self,
        http: httpx.AsyncClient,
        headers: dict[str, str],
        registry_checks: asyncio.Semaphore | None,
        wait_s: float = LISTING_WAIT_S,
    ) -> None:
        """Poll the registry until it lists every finished episode as ended, or wait_s."""
        wanted = {episode_id for episode_id, _ in self.report.finished}
        deadline = time.monotonic() + wait_s
        while wanted - self.report.registered and time.monotonic() < deadline:
            async with registry_checks or contextlib.nullcontext():
                response = await http.get("/api/episodes", params={"limit": 500}, headers=headers)
            response.raise_for_status()
            for item in response.json()["items"]:
                if item["id"] in wanted and item["ended_at"] is not None:
                    self.report.registered.add(item["id"])
            if wanted - self.report.registered:
                await asyncio.sleep(1.0)

    # ------------------------------------------------------------------ WebSocket

    async def _sessions(self, headers: dict[str, str]) -> None:
        """Sessions until the bot is done; one that drops is opened again (a bounded number
        of times, see `RECONNECT_TRIES`) while the bot's time is not up."""
        while True:
            self._state = None
            self._assigned.clear()
            self._left.clear()
            try:
                await self._session(headers)
                return
            except (OSError, ConnectionClosed, BotError) as exc:
                over = self._limit is not None and time.monotonic() >= self._limit
                if over or self.report.reconnects >= RECONNECT_TRIES:
                    raise
                self.report.errors.append(f"session dropped, queueing again: {exc}")
                self.report.reconnects += 1
                await asyncio.sleep(RECONNECT_DELAY_S)

    async def _session(self, headers: dict[str, str]) -> None:
        url = "ws" + self.base_url.removeprefix("http") + "/api/teleop/ws"
        # No per-message compression: state messages are small and deflating 50 of them a
        # second per tutor costs the API more CPU than the bytes saved on a local network.
        async with connect(
            url, additional_headers=headers, compression=None, proxy=None, open_timeout=30
        ) as ws:
            self._ws = ws
            receiver = asyncio.create_task(self._receive(ws))
            try:
                await self._send({"type": "join", "tasks": [self.task]})
                await self._finish_lost()
                await self._drive()
                await self._await_registrations(REGISTRY_WAIT_S)
                await self._leave()
            finally:
                receiver.cancel()
                with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
                    await receiver

    async def _finish_lost(self) -> None:
        """Send ``finish`` again for an episode whose robot still records it.

        A ``finish`` the API lost (it stopped before acting on it) leaves the episode
        recording, never acknowledged; the ``start`` that follows would end it as a failure.
        An episode counts once the server acknowledged it, so one the first state of this
        session shows still driven is finished again, with the outcome sent before.
        """
        lost = {e: outcome for e, outcome in self.report.finished if e not in self._registered_at}
        if not lost:
            return
        deadline = time.monotonic() + START_TIMEOUT_S
        while self._state is None or not self._assigned.is_set():
            if time.monotonic() > deadline:
                return  # not given a robot back: that one was released, ending the episode
            await asyncio.sleep(self.period_s / 3)
        episode_id = str(self._state.get("episode_id"))
        if self._state.get("state") in DRIVEN_STATES and episode_id in lost:
            await self._send({"type": "finish", "outcome": lost[episode_id]})
            self.report.finishes_resent += 1

    async def _await_registrations(self, wait_s: float) -> None:
        """Stay connected until the server has announced every finished episode as
        registered, or wait_s in [s] has passed."""
        deadline = time.monotonic() + wait_s
        while set(self._finish_sent_at) - set(self._registered_at):
            if time.monotonic() > deadline:
                return
            await asyncio.sleep(0.05)

    async def _leave(self) -> None:
        """Give the robot back and wait for the acknowledgement before closing, so the
        server has handled every earlier message (the last ``finish`` among them)."""
        await self._send({"type": "release"})
        try:
            await asyncio.wait_for(self._left.wait(), timeout=LEAVE_TIMEOUT_S)
        except TimeoutError:
            self.report.errors.append(f"release not acknowledged within {LEAVE_TIMEOUT_S} s")

    async def _send(self, message: dict[str, Any]) -> None:
        assert self._ws is not None
        await self._ws.send(orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY).decode())

    def _send_command(self, message: dict[str, Any]) -> None:
        """Write a command frame now, without `send`'s flow-control wait.

        30 small frames a second never fill the socket's buffer, and skipping the wait keeps
        a hundred bots in one process from queueing behind each other's sends.

        Raises:
            ConnectionClosed: the connection is no longer open.
        """
        ws = self._ws
        assert ws is not None
        if ws.protocol.state is not State.OPEN:
            raise ws.protocol.close_exc
        ws.protocol.send_text(orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY))
        ws.send_data()

    async def _receive(self, ws: ClientConnection) -> None:
        async for raw in ws:
            message = orjson.loads(raw)
            kind = message.get("type")
            if kind == "state":
                self._on_state(message)
            elif kind == "assigned":
                self._assigned.set()
            elif kind == "error":
                self.report.errors.append(f"{message.get('code')}: {message.get('message')}")
            elif kind == "released":
                self._assigned.clear()
            elif kind == "queue" and message.get("status") == "left":
                self._left.set()
            elif kind == "episode" and message.get("status") == "finished":
                self._registered_at.setdefault(str(message.get("episode_id")), time.monotonic())

    def _on_state(self, message: dict[str, Any]) -> None:
        seq = int(message.get("seq", -1))
        if seq > self._measured_seq:
            self._measured_seq = seq
            t_client = float(message["t_client"])
            self.report.latencies_ms.append(time.time() * 1000.0 - t_client)
            t_server = message.get("t_server")
            if t_server is not None:
                self.report.to_server_ms.append(float(t_server) - t_client)
        self._state = message

    # ------------------------------------------------------------------ episodes

    async def _drive(self) -> None:
        limit = self._limit
        done_ids = self._done_ids
        driving_since: float | None = None
        while self.episodes is None or self._number < self.episodes:
            try:
                # Without a time limit a bot waits in the queue as long as it takes.
                timeout = None if limit is None else limit - time.monotonic()
                await asyncio.wait_for(self._assigned.wait(), timeout=timeout)
            except TimeoutError:
                return
            if limit is not None and time.monotonic() >= limit:
                return
            driving_since = driving_since or time.monotonic()
            await self._send({"type": "start"})
            episode_id = await self._wait_for_episode(done_ids)
            self.report.driven.append(episode_id)
            pilot = Pilot(self.task, self.style, np.random.default_rng([self.seed, self._number]))
            outcome = await self._drive_episode(episode_id, pilot, limit)
            done_ids.add(episode_id)
            if outcome is None:  # the robot was taken away: queue again
                await self._send({"type": "join", "tasks": [self.task]})
            else:
                self.report.finished.append((episode_id, outcome))
            self._number += 1
            self.report.driving_s = time.monotonic() - driving_since

    async def _wait_for_episode(self, done_ids: set[str]) -> str:
        """The id of the episode the shard started for us, from its first driven state."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            state = self._state
            if state is not None and state.get("state") in DRIVEN_STATES:
                episode_id = state.get("episode_id")
                if episode_id and episode_id not in done_ids:
                    return str(episode_id)
            await asyncio.sleep(self.period_s / 3)
        raise BotError(f"no episode started within {START_TIMEOUT_S} s of 'start'")

    async def _drive_episode(
        self, episode_id: str, pilot: Pilot, limit: float | None
    ) -> str | None:
        """Send the pilot's commands at the command rate until it calls the outcome.

        Returns the outcome sent with ``finish``, or None when the robot was taken away.

        Raises:
            BotError: no state of the episode arrived for STATE_TIMEOUT_S.
        """
        next_tick = last_state_at = time.monotonic()
        while True:
            state = self._state
            now = time.monotonic()
            if not self._assigned.is_set():
                self.report.errors.append(f"robot released during episode {episode_id}")
                return None
            if state is not None and state.get("episode_id") == episode_id:
                last_state_at = now
                action = pilot.step(frame_from_state(state))
                self._seq += 1
                self._send_command(command_message(action.command, self._seq, time.time() * 1e3))
                self.report.commands_sent += 1
                if action.subtask is not None:
                    await self._send({"type": "subtask", "name": action.subtask})
                    self.report.subtasks_pressed += 1
                outcome = action.outcome
                if outcome is None and limit is not None and now >= limit:
                    outcome = "failure"  # the shift is over: the episode ends unfinished
                if outcome is not None:
                    self._finish_sent_at[episode_id] = time.monotonic()
                    await self._send({"type": "finish", "outcome": outcome})
                    self.report.fumbles += pilot.fumbles
                    return outcome
            elif now - last_state_at > STATE_TIMEOUT_S:
                raise BotError(f"no state of episode {episode_id} for {STATE_TIMEOUT_S} s")
            next_tick += self.period_s
            delay = next_tick - time.monotonic()
            if delay < -self.period_s:
                next_tick = time.monotonic()  # fell behind: skip ticks rather than burst
            await asyncio.sleep(max(0.0, delay))
