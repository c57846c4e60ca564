"""One bot labeler working through the public labeling API, as a person at ``/label`` does.

The bot authenticates with an API token, reads the queue (``GET /api/label/queue``), picks
a task and kind with something to label, and takes a stint of items there: ``GET
/api/label/next``, then for each episode of the item its detail (``GET /api/episodes/{id}``)
and its replay (``GET /api/episodes/{id}/replay``, blind for comparisons, revalidated with
the ETag it holds like a browser). It "watches" for the time a person of its pace would
(divided by ``speedup``), answers from the episode's ground truth seen through its noise
model (``bots.labeler_noise``), and submits the label, reporting that time as
``seconds_spent``. It never labels an episode it recorded itself (the queue should never
offer one; the bot counts it if it does).

Before and after the run it counts its labels of each kind the API stores (``GET
/api/labels?history=true``), so a label acknowledged with 201 but not stored shows up as
lost.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np

from backend.labeling.ground_truth import EpisodeTruth, assess_episode
from backend.replay.wire import PayloadError, decode_payload
from bots import labeler_noise as nm
from bots.labeler_noise import LabelerNoise

KINDS = ("mcq", "quality", "thumbs", "markers", "comparison")
EPISODE_PATHS = {
    "mcq": "labels/mcq",
    "quality": "labels/quality",
    "thumbs": "labels/thumbs",
    "markers": "labels/markers",
}
# Items per stint at one task and kind before looking at the queue again.
STINT = (3, 12)
# With nothing to label, look at the queue again after this long [s].
IDLE_POLL_S = 2.0
# After a failed request, or a stint that got nothing, wait this long [s].
ERROR_PAUSE_S = 0.5
# After this many stints in a row got nothing, the queue counts as empty for the bot.
MAX_EMPTY_STINTS = 5
# After this many failed requests in a row the bot stops.
MAX_ERRORS_IN_A_ROW = 10
REQUEST_TIMEOUT_S = 30.0


@dataclass
class LabelerReport:
    """What one bot labeler did.

    Attributes:
        username: the bot's account.
        submitted: labels acknowledged with 201, per kind.
        stored: after the run, its labels per kind the API stores that were not there
            before the run (None when they could not be counted).
        submit_ms: latency of each label submission in [ms].
        replay_ms: latency of each replay open (payload read in full) in [ms].
        replay_not_modified: replay opens answered 304 (the bot's copy was current).
        next_ms: latency of each ``GET /api/label/next`` in [ms].
        queue_ms: latency of each ``GET /api/label/queue`` in [ms].
        own_offered: items offered that were the bot's own episode (should stay 0).
        comparisons: (truth of left, truth of right, winner) of each comparison.
        qualities: (truth, quality label) of each quality label.
        errors: one line per failed request.
        active_s: wall time from the first to the last request in [s].
    """

    username: str
    submitted: Counter[str] = field(default_factory=Counter)
    stored: dict[str, int] | None = None
    submit_ms: list[float] = field(default_factory=list)
    replay_ms: list[float] = field(default_factory=list)
    replay_not_modified: int = 0
    next_ms: list[float] = field(default_factory=list)
    queue_ms: list[float] = field(default_factory=list)
    own_offered: int = 0
    comparisons: list[tuple[float, float, str]] = field(default_factory=list)
    qualities: list[tuple[float, str]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    active_s: float = 0.0


@dataclass
class _Replay:
    etag: str
    truth: EpisodeTruth
    markers: dict[str, list[dict[str, Any]]]


class LabelerBot:
    """One bot labeler.

    Args:
        base_url: the API, e.g. ``http://127.0.0.1:8000``.
        username: its account (for the report).
        token: its API token.
        noise: how it errs.
        seed: seeds its random draws.
        kinds: the label kinds it does.
        duration_s: wall time after which it stops in [s]; None: once nothing is left.
        speedup: how many times faster than a person it watches (its sleeps are the
            reported ``seconds_spent`` over this); 0 or less: no waiting at all.
    """

    def __init__(
        self,
        base_url: str,
        username: str,
        token: str,
        noise: LabelerNoise,
        *,
        seed: int = 0,
        kinds: Sequence[str] = KINDS,
        duration_s: float | None = None,
        speedup: float = 1.0,
    ) -> None:
        unknown = sorted(set(kinds) - set(KINDS))
        if unknown or not kinds:
            raise ValueError(f"kinds {list(kinds)!r}; expected some of {list(KINDS)}")
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.noise = noise
        self.kinds = tuple(kinds)
        self.duration_s = duration_s
        self.speedup = speedup
        self.rng = np.random.default_rng([seed, 0x1ABE1])
        self.report = LabelerReport(username)
        self._deadline = float("inf")
        self._me = -1
        self._tasks: dict[str, dict[str, Any]] = {}
        self._rubrics: dict[str, dict[str, Any]] = {}
        self._replays: dict[tuple[str, bool], _Replay] = {}

    # ------------------------------------------------------------------ public

    async def run(self) -> LabelerReport:
        """Label until the time is up (or nothing is left); never raises."""
        started = time.monotonic()
        if self.duration_s is not None:
            self._deadline = started + self.duration_s
        headers = {"Authorization": f"Bearer {self.token}", "Accept-Encoding": "gzip"}
        try:
            async with httpx.AsyncClient(
                base_url=self.base_url, headers=headers, timeout=REQUEST_TIMEOUT_S
            ) as http:
                before = await self._stored(http)
                await self._start(http)
                try:
                    await self._work(http)
                finally:
                    self.report.active_s = time.monotonic() - started
                    after = await self._stored(http)
                    self.report.stored = {k: after[k] - before.get(k, 0) for k in after}
        except (httpx.HTTPError, _RequestFailed) as exc:
            self.report.errors.append(_describe(exc))
        return self.report

    # ------------------------------------------------------------------ the work

    async def _start(self, http: httpx.AsyncClient) -> None:
        self._me = int(_ok(await http.get("/api/auth/me")).json()["id"])
        tasks = _ok(await http.get("/api/tasks")).json()
        self._tasks = {t["name"]: t for t in tasks}

    def _time_left(self) -> bool:
        return time.monotonic() < self._deadline

    async def _work(self, http: httpx.AsyncClient) -> None:
        """Stints until the time is up; a failed request is noted and the bot goes on, as a
        person reloads the page, unless MAX_ERRORS_IN_A_ROW fail one after another.

        Raises:
            _RequestFailed, httpx.TransportError: the last of too many failures in a row.
        """
        empty_stints = failures = 0
        while self._time_left():
            try:
                done = await self._stint(http, give_up=empty_stints >= MAX_EMPTY_STINTS)
            except (_RequestFailed, httpx.TransportError) as exc:
                failures += 1
                if failures >= MAX_ERRORS_IN_A_ROW:
                    raise
                self.report.errors.append(_describe(exc))
                await asyncio.sleep(ERROR_PAUSE_S)
                continue
            failures = 0
            if done is None:
                if self.duration_s is None:
                    return
                empty_stints = 0
                await asyncio.sleep(min(IDLE_POLL_S, max(0.0, self._deadline - time.monotonic())))
            elif done == 0:
                # The queue showed items that `next` did not give (taken meanwhile).
                empty_stints += 1
                await asyncio.sleep(ERROR_PAUSE_S)
            else:
                empty_stints = 0

    async def _stint(self, http: httpx.AsyncClient, *, give_up: bool) -> int | None:
        """Pick a task and kind the queue offers and label a few of its items; the number
        labeled, or None when the queue offers nothing (or ``give_up``)."""
        started = time.perf_counter()
        res = await http.get("/api/label/queue")
        self.report.queue_ms.append((time.perf_counter() - started) * 1000.0)
        queue = _ok(res).json()["items"]
        offered = [e for e in queue if e["kind"] in self.kinds and e["available"] > 0]
        if not offered or give_up:
            return None
        entry = offered[int(self.rng.integers(len(offered)))]
        done = 0
        for _ in range(int(self.rng.integers(*STINT))):
            if not self._time_left() or not await self._one(http, entry["task"], entry["kind"]):
                break
            done += 1
        return done

    async def _one(self, http: httpx.AsyncClient, task: str, kind: str) -> bool:
        """Label the next item of (task, kind); False when there is none."""
        started = time.perf_counter()
        res = await http.get("/api/label/next", params={"task": task, "kind": kind})
        self.report.next_ms.append((time.perf_counter() - started) * 1000.0)
        if res.status_code == 404:
            return False
        item = _ok(res).json()
        if kind == "comparison":
            return await self._compare(http, task, item)
        return await self._label_episode(http, task, kind, item["episode_id"])

    async def _label_episode(
        self, http: httpx.AsyncClient, task: str, kind: str, episode_id: str
    ) -> bool:
        detail, replay = await self._watch(http, episode_id, blind=False)
        if detail is None or replay is None:
            await asyncio.sleep(ERROR_PAUSE_S)
            return False
        truth = replay.truth
        lazy = nm.careless(self.noise, self.rng)
        body: dict[str, Any]
        if kind == "mcq":
            rubric = await self._rubric(http, task)
            answers = nm.mcq_answers(
                rubric["questions"], truth.quality, truth.subtasks, self.noise, self.rng, lazy=lazy
            )
            body = {"rubric_id": rubric["id"], "answers": answers}
        elif kind == "quality":
            quality = nm.quality_label(truth.quality, self.noise, self.rng, lazy=lazy)
            body = {"quality": quality}
            self.report.qualities.append((truth.quality, quality))
        elif kind == "thumbs":
            events = nm.thumbs_events(
                truth.notable, truth.duration_s, self.noise, self.rng, lazy=lazy
            )
            body = {"events": events}
        else:
            markers = nm.corrected_markers(
                self._tasks[task]["subtasks"],
                replay.markers.get("tutor", []),
                replay.markers.get("sim", []),
                truth.duration_s,
                self.noise,
                self.rng,
                lazy=lazy,
            )
            body = {"markers": markers}
        spent = nm.seconds_spent(kind, truth.duration_s, self.noise, self.rng, lazy=lazy)
        if not await self._think(spent):
            return False
        path = f"/api/episodes/{episode_id}/{EPISODE_PATHS[kind]}"
        await self._submit(http, kind, path, {**body, "seconds_spent": spent})
        return True

    async def _compare(self, http: httpx.AsyncClient, task: str, item: dict[str, Any]) -> bool:
        left_id, right_id = item["left_episode_id"], item["right_episode_id"]
        _, left = await self._watch(http, left_id, blind=True)
        _, right = await self._watch(http, right_id, blind=True)
        if left is None or right is None:
            await asyncio.sleep(ERROR_PAUSE_S)
            return False
        lazy = nm.careless(self.noise, self.rng)
        winner = nm.comparison_winner(
            left.truth.quality, right.truth.quality, self.noise, self.rng, lazy=lazy
        )
        longer_s = max(left.truth.duration_s, right.truth.duration_s)
        spent = nm.seconds_spent("comparison", longer_s, self.noise, self.rng, lazy=lazy)
        if not await self._think(spent):
            return False
        body = {
            "left_episode_id": left_id,
            "right_episode_id": right_id,
            "winner": winner,
            "seconds_spent": spent,
        }
        if await self._submit(http, "comparison", "/api/comparisons", body):
            self.report.comparisons.append((left.truth.quality, right.truth.quality, winner))
        return True

    async def _think(self, spent_s: float) -> bool:
        """Wait for the (compressed) time on the item; False when the run ends first."""
        if self.speedup > 0:
            wait_s = spent_s / self.speedup
            if time.monotonic() + wait_s > self._deadline:
                return False
            await asyncio.sleep(wait_s)
        return self._time_left()

    async def _submit(
        self, http: httpx.AsyncClient, kind: str, path: str, body: dict[str, Any]
    ) -> bool:
        """POST a label; a 409 (a concurrent write of the same item won) is sent again once."""
        for _attempt in range(2):
            started = time.perf_counter()
            res = await http.post(path, json=body)
            self.report.submit_ms.append((time.perf_counter() - started) * 1000.0)
            if res.status_code == 201:
                self.report.submitted[kind] += 1
                return True
            if res.status_code != 409:
                break
        self.report.errors.append(f"POST {path}: {res.status_code} {res.text[:200]}")
        return False

    # ------------------------------------------------------------------ reading an episode

    async def _watch(
        self, http: httpx.AsyncClient, episode_id: str, *, blind: bool
    ) -> tuple[dict[str, Any] | None, _Replay | None]:
        """The episode's detail and its replay with its ground truth (None, None when the
        episode is the bot's own or could not be read)."""
        res = await http.get(f"/api/episodes/{episode_id}")
        if res.status_code != 200:
            self.report.errors.append(f"GET episode {episode_id}: {res.status_code}")
            return None, None
        detail: dict[str, Any] = res.json()
        if detail.get("tutor_id") == self._me:
            self.report.own_offered += 1
            return None, None
        replay = await self._replay(http, detail, blind)
        return detail, replay

    async def _replay(
        self, http: httpx.AsyncClient, detail: dict[str, Any], blind: bool
    ) -> _Replay | None:
        key = (str(detail["id"]), blind)
        held = self._replays.get(key)
        headers = {"If-None-Match": held.etag} if held is not None else {}
        started = time.perf_counter()
        res = await http.get(
            f"/api/episodes/{key[0]}/replay", params={"blind": str(blind).lower()}, headers=headers
        )
        content = res.content
        self.report.replay_ms.append((time.perf_counter() - started) * 1000.0)
        if res.status_code == 304 and held is not None:
            self.report.replay_not_modified += 1
            return held
        if res.status_code != 200:
            self.report.errors.append(f"GET replay {key[0]}: {res.status_code}")
            return None
        try:
            header, arrays = decode_payload(content)
        except PayloadError as exc:
            self.report.errors.append(f"replay {key[0]}: {exc}")
            return None
        task = self._tasks.get(str(detail["task"]), {})
        truth = assess_episode(
            detail.get("summary") or {},
            float(header.get("duration_s") or detail.get("duration_s") or 0.0),
            task=str(detail["task"]),
            subtasks=task.get("subtasks", []),
            nominal_s=float(task.get("nominal_duration_s", 0.0)),
            t_s=arrays["t_s"],
            gripper=arrays["gripper"],
            object_pos=arrays["object_pos"],
            target_pos=arrays.get("target_pos"),
            outcome=detail.get("outcome"),
        )
        replay = _Replay(res.headers.get("etag", ""), truth, header.get("markers") or {})
        self._replays[key] = replay
        return replay

    async def _rubric(self, http: httpx.AsyncClient, task: str) -> dict[str, Any]:
        if task not in self._rubrics:
            self._rubrics[task] = _ok(await http.get(f"/api/tasks/{task}/rubric")).json()
        return self._rubrics[task]

    async def _stored(self, http: httpx.AsyncClient) -> dict[str, int]:
        """The bot's labels of each of its kinds the API stores, replaced ones included."""
        counts = {}
        for kind in self.kinds:
            res = await http.get(
                "/api/labels", params={"kind": kind, "history": "true", "limit": 1}
            )
            counts[kind] = int(_ok(res).json()["total"])
        return counts


def _describe(exc: Exception) -> str:
    return str(exc) if isinstance(exc, _RequestFailed) else f"{type(exc).__name__}: {exc}"


class _RequestFailed(RuntimeError):
    """A request the bot cannot go on without failed (the message says which)."""


def _ok(res: httpx.Response) -> httpx.Response:
    """The response, if it succeeded.

    Raises:
        _RequestFailed: a 4xx or 5xx answer (method, path, status and the start of the body).
    """
    if res.status_code >= 400:
        request = res.request
        raise _RequestFailed(
            f"{request.method} {request.url.path}: {res.status_code} {res.text[:200]}"
        )
    return res
