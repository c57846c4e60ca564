"""``dfactory bench takeover``: takeover request → first supervisor command applied.

A private stack (Redis, the API, one fleet shard) with one policy runner drives the
scripted expert on every robot; a supervisor then takes robots over one after the other
through the public API, drives each through the tutor socket until a state shows a
supervisor command applied by the shard, and hands it back (resume). Each takeover is
timed from the request to that state, each hand-back to the runner driving again.
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from bots.bench import PrivateStack

# A robot the runner does not drive again within this long counts as an error [s].
RESUME_TIMEOUT_S = 30.0
# The first supervisor command applied within this long, or the takeover is an error [s].
APPLIED_TIMEOUT_S = 10.0


def percentiles(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    p50, p99 = np.percentile(values, [50, 99])
    return round(float(p50), 1), round(float(p99), 1)


def register_baseline(database_url: str, storage_dir: Path, baseline: str) -> str:
    """A registered pick_place policy whose checkpoint names a baseline (``expert``,
    ``random``: `workers.evaluate.job.BASELINES`), as the runner loads it; its id."""
    from backend.db import make_engine, make_session_factory, session_scope
    from backend.fleet.service import get_task_by_name
    from backend.policies.models import Policy

    policy_id = str(uuid.uuid4())
    relative = f"artifacts/policies/{policy_id}"
    (storage_dir / relative).mkdir(parents=True)
    (storage_dir / relative / "config.json").write_text(json.dumps({"baseline": baseline}))
    engine = make_engine(database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            db.add(
                Policy(
                    id=policy_id,
                    name=f"{baseline} baseline (bench)",
                    task_id=get_task_by_name(db, "pick_place").id,
                    head="chunk",
                    objective="bc",
                    checkpoint_path=relative,
                )
            )
    finally:
        engine.dispose()
    return policy_id


def supervisor_token(
    database_url: str, username: str = "bench-supervisor", roles: tuple[str, ...] = ("supervisor",)
) -> str:
    """A new account with `roles` (a supervisor by default) and an API token for it."""
    from backend.auth import service as auth_service
    from backend.db import make_engine, make_session_factory, session_scope

    engine = make_engine(database_url)
    try:
        for db in session_scope(make_session_factory(engine)):
            user = auth_service.create_user(
                db, username=username, password=secrets.token_urlsafe(16), roles=list(roles)
            )
            token, _ = auth_service.create_api_token(db, user, "bench")
    finally:
        engine.dispose()
    return token


def start_pilot(stack: PrivateStack) -> subprocess.Popen[bytes]:
    """One ``dfactory pilot`` runner on the private stack (its log: ``pilot.log``), stopped
    with the stack."""
    return stack.spawn("pilot", ["pilot"])


def driven_robots(client: httpx.Client) -> set[str]:
    """The deployed robots their policy drives now (state ``policy``)."""
    items = client.get("/api/supervision/robots").json()["items"]
    return {r["robot_id"] for r in items if r["state"] == "policy"}


def wait_until(check: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if check():
            return True
        time.sleep(0.05)
    return False


def _take_over_once(client: httpx.Client, socket: Any, robot_id: str) -> float:
    """One takeover and hand-back; the ms from the request to the first applied command.

    Raises:
        RuntimeError: refused, or no command applied in time.
    """
    started = time.perf_counter()
    res = client.post(f"/api/robots/{robot_id}/takeover", json={"reason": "bench"})
    if res.status_code != 200:
        raise RuntimeError(f"takeover {res.status_code}: {res.text[:200]}")
    seq, applied_ms = 0, None
    deadline = time.monotonic() + APPLIED_TIMEOUT_S
    next_send = 0.0
    while applied_ms is None and time.monotonic() < deadline:
        if time.monotonic() >= next_send:  # a command every 10 ms, as a held key sends
            seq += 1
            socket.send(
                json.dumps(
                    {
                        "type": "command",
                        "kind": "delta",
                        "dpos": [[0.0, 0.0, 0.0005], [0.0, 0.0, 0.0]],
                        "seq": seq,
                        "t_client": time.time() * 1e3,
                    }
                )
            )
            next_send = time.monotonic() + 0.01
        try:
            message = json.loads(socket.recv(timeout=0.005))
        except TimeoutError:
            continue
        if (
            message.get("type") == "state"
            and message.get("robot_id") == robot_id
            and message.get("state") == "teleop"
            and message.get("seq", -1) >= 1
        ):
            applied_ms = (time.perf_counter() - started) * 1e3
    res = client.post(f"/api/robots/{robot_id}/handback", json={"action": "resume"})
    if res.status_code != 200:
        raise RuntimeError(f"handback {res.status_code}: {res.text[:200]}")
    if applied_ms is None:
        raise RuntimeError(f"no supervisor command applied on {robot_id}")
    return applied_ms


def run_takeover_benchmark(robots: int, takeovers: int) -> dict[str, Any]:
    """Run the benchmark on a private stack and return its result object."""
    from websockets.sync.client import connect

    latencies: list[float] = []
    resume_ms: list[float] = []
    errors: list[str] = []
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-takeover-") as tmp:
        stack = PrivateStack(Path(tmp), robots=robots)
        try:
            stack.start()
            stack.wait_until_ready()
            policy_id = register_baseline(stack.database_url, stack.root / "storage", "expert")
            token = supervisor_token(stack.database_url)
            start_pilot(stack)
            headers = {"Authorization": f"Bearer {token}"}
            with httpx.Client(base_url=stack.url, headers=headers, timeout=30.0) as client:
                res = client.post(f"/api/policies/{policy_id}/deploy", json={"count": robots})
                res.raise_for_status()
                ids = res.json()["robots"]

                def driven() -> set[str]:
                    return driven_robots(client)

                if not wait_until(lambda: driven() == set(ids), 120.0):
                    raise RuntimeError(f"the runner did not drive the robots: {stack.log('api')}")
                ws_url = stack.url.replace("http://", "ws://") + "/api/teleop/ws"
                with connect(ws_url, additional_headers=headers, open_timeout=10) as socket:
                    for k in range(takeovers):
                        robot_id = ids[k % len(ids)]
                        if not wait_until(lambda r=robot_id: r in driven(), RESUME_TIMEOUT_S):
                            errors.append(f"{robot_id} not driven by its policy")
                            continue
                        try:
                            latencies.append(_take_over_once(client, socket, robot_id))
                        except RuntimeError as exc:
                            errors.append(str(exc))
                            continue
                        handed_back = time.perf_counter()
                        if wait_until(lambda r=robot_id: r in driven(), RESUME_TIMEOUT_S):
                            resume_ms.append((time.perf_counter() - handed_back) * 1e3)
                        else:
                            errors.append(f"{robot_id} not resumed by its policy")
        finally:
            stack.stop()
    p50, p99 = percentiles(latencies)
    resume_p50, _ = percentiles(resume_ms)
    return {
        "robots": robots,
        "takeovers": len(latencies),
        "takeover_p50_ms": p50,
        "takeover_p99_ms": p99,
        "takeover_max_ms": round(max(latencies), 1) if latencies else None,
        "resume_p50_ms": resume_p50,
        "errors": len(errors),
        "error_samples": errors[:5],
        "cpu_count": os.cpu_count(),
    }
