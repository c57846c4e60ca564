"""The policy runner (``dfactory pilot``): drives the deployed robots it holds a lease on.

Every `RENEW_PERIOD_S` the runner renews its leases and claims free ones up to its capacity
(`deployments.claim`), subscribes to the states of the robots it holds and publishes its
stats in ``fleet:pilots``. Robots are grouped by deployed checkpoint; each group is one
policy object and one `ChunkExecutor`, with one row per robot.

At the command rate (the fleet's control rate by default) it reads the newest state of each
robot, and:

- asynchronous inference: when any robot of a group will need a chunk within the last
  inference time, the group's newest states go to one batched ``act`` call on the inference
  thread, while the current chunks keep executing; the result is pushed for the time of the
  observation it was computed from, so the executor starts it where "now" is (its stale
  beginning is skipped). Staleness is how old that observation is when the chunk arrives;
- one command per robot from its executor, on ``robot:{id}:cmd`` with the deployment's
  session, exactly as a tutor's commands go, plus the ``uncertainty`` of the chunk it comes
  from (the shard's ``policy_unsure`` detector reads it).

A robot's new episode (its state names another episode id) starts its row afresh; a lease
renewal does not (the policy's per-robot state, such as the scripted expert's progress, lives
through the whole episode). A robot
time estimate is its state's ``t_s`` plus the wall time since that state arrived, times the
fleet's speed.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import redis

from sim_fleet import bus
from sim_fleet.frames import FrameBatch
from sim_fleet.pilot import deployments
from sim_fleet.pilot.deployments import Deployment

log = logging.getLogger("dfactory.pilot")

DEFAULT_CAPACITY = 64
# Robot states in which the runner sends commands (a held robot starts on the first one).
DRIVEN_STATES = ("policy", "hold")
# Samples kept for the stats (a bounded window).
STATS_WINDOW = 2000


@dataclass
class _Robot:
    robot_id: str
    deployment: Deployment
    state: dict[str, Any] | None = None
    received_s: float = 0.0  # wall time the state arrived (perf_counter)
    episode_id: str | None = None
    # The spread of the newest chunk pushed to the robot, sent with each command.
    uncertainty: float = 0.0


@dataclass
class _Group:
    """The robots of one checkpoint: one policy, one executor, row i is robots[i]."""

    checkpoint_path: str
    policy: Any
    make_executor: Callable[[int], Any]
    robots: list[str] = field(default_factory=list)
    executor: Any = None
    inflight: Future[Any] | None = None
    # The observation behind the inflight call: (robot ids with a state, their t_s, episodes).
    inflight_obs: tuple[list[int], np.ndarray, list[str | None]] | None = None
    inflight_started: float = 0.0
    inference_s: float = 0.0  # the last call's wall time


def frames_from_states(states: list[dict[str, Any]]) -> FrameBatch:
    """A `FrameBatch` of the ``state`` messages (flat float32 lists) of n robots."""

    def stack(name: str, shape: tuple[int, ...], dtype: Any = np.float64) -> np.ndarray:
        return np.asarray([s[name] for s in states], dtype=dtype).reshape(len(states), *shape)

    return FrameBatch(
        t_s=stack("t_s", ()),
        qpos=stack("qpos", (-1,)),
        qvel=stack("qvel", (-1,)),
        ee_pos=stack("ee_pos", (2, 3)),
        ee_quat=stack("ee_quat", (2, 4)),
        gripper=stack("gripper", (2,)),
        target_pos=stack("target_pos", (2, 3)),
        target_quat=stack("target_quat", (2, 4)),
        object_pos=stack("object_pos", (-1, 3)),
        object_quat=stack("object_quat", (-1, 4)),
        clamped=stack("clamped", (2,), bool),
    )


def load_checkpoint(folder: Path, device: str) -> tuple[Any, Callable[[int], Any]]:
    """The policy in ``folder`` (a trained one, or the baseline its config.json names) and
    its executor factory, as the evaluation runs them.

    Raises:
        JobInputError: the folder cannot be read or names no policy.
    """
    from workers.evaluate.job import DEFAULT_ACTION_STEPS, load_policy
    from workers.train.runtime import ChunkExecutor, LoadedPolicy

    policy = load_policy(folder, device)
    if isinstance(policy, LoadedPolicy):
        return policy, policy.make_executor
    return policy, lambda n: ChunkExecutor(n, n_action_steps=DEFAULT_ACTION_STEPS)


def _reset_row(policy: Any, row: int) -> None:
    reset_robot = getattr(policy, "reset_robot", None)
    if reset_robot is not None:
        reset_robot(row)


class PilotRunner:
    """One runner process's loop (module docstring).

    Args:
        client: Redis client (bytes responses).
        storage_dir: where the checkpoints' folders are (``checkpoint_path`` is relative).
        capacity: most robots held at once.
        command_hz: command rate per robot in [Hz].
        speed: the fleet's sim seconds per wall second.
        device: inference device ("cpu", "cuda", "auto").
        runner_id: the name in the deployment table (default host-pid).
    """

    def __init__(
        self,
        client: redis.Redis,
        storage_dir: Path,
        *,
        capacity: int = DEFAULT_CAPACITY,
        command_hz: float = 100.0,
        speed: float = 1.0,
        device: str = "cpu",
        runner_id: str | None = None,
    ) -> None:
        if capacity < 1 or command_hz <= 0 or speed <= 0:
            raise ValueError(
                f"capacity >= 1, command_hz > 0 and speed > 0 expected; got {capacity}, "
                f"{command_hz}, {speed}"
            )
        self.client = client
        self.storage_dir = Path(storage_dir)
        self.capacity = capacity
        self.period_s = 1.0 / command_hz
        self.speed = speed
        self.device = device
        self.runner_id = runner_id or f"{socket.gethostname()}-{os.getpid()}"
        self.robots: dict[str, _Robot] = {}
        self.groups: dict[str, _Group] = {}
        self._loaded: dict[str, tuple[Any, Callable[[int], Any]]] = {}
        self._failed: set[str] = set()
        self._pubsub = client.pubsub(ignore_subscribe_messages=True)
        self._inference = ThreadPoolExecutor(max_workers=1, thread_name_prefix="inference")
        self._renewed_at = -float("inf")
        self._seq = time.time_ns() // 1000  # above any earlier runner's: µs since the epoch
        self.stop_event = threading.Event()
        self.inference_ms: list[float] = []
        self.batch_robots: list[int] = []
        self.staleness_ms: list[float] = []
        self.commands = 0
        self._stats_at = (time.perf_counter(), time.process_time(), 0)

    # ------------------------------------------------------------------ lifecycle

    def run(self, max_s: float | None = None) -> None:
        """Loop at the command rate until `stop_event` is set (or ``max_s`` wall seconds)."""
        started = next_t = time.perf_counter()
        try:
            while not self.stop_event.is_set():
                if max_s is not None and time.perf_counter() - started > max_s:
                    break
                self.step()
                next_t += self.period_s
                wait = next_t - time.perf_counter()
                if wait > 0:
                    self.stop_event.wait(wait)
                elif wait < -1.0:
                    next_t = time.perf_counter()  # far behind: drop the backlog
        finally:
            self.close()

    def close(self) -> None:
        """Hand the robots to the other runners now and leave the stats table."""
        self._inference.shutdown(wait=True)
        try:
            deployments.release_runner(self.client, self.runner_id)
            self.client.hdel(deployments.PILOTS_KEY, self.runner_id)
        except redis.RedisError:
            log.warning("could not release the robots; their leases lapse in %.0f s", 3)
        self._pubsub.close()

    # ------------------------------------------------------------------ one step

    def step(self) -> None:
        now = time.perf_counter()
        if now - self._renewed_at >= deployments.RENEW_PERIOD_S:
            self._renewed_at = now
            self._renew()
        self._read_states()
        pipe = self.client.pipeline(transaction=False)
        for group in self.groups.values():
            self._collect(group)
            self._plan(group)
            self._command(group, pipe)
        if pipe:
            pipe.execute()

    def _renew(self) -> None:
        held = set(deployments.claim(self.client, self.runner_id, self.capacity))
        table = deployments.read_all(self.client)
        for rid in list(self.robots):
            if rid not in held or rid not in table:
                del self.robots[rid]
                self._pubsub.unsubscribe(bus.state_channel(rid))
        for rid in held:
            entry = table.get(rid)
            if entry is None:
                continue
            known = self.robots.get(rid)
            if known is None:
                self._pubsub.subscribe(bus.state_channel(rid))
                self.robots[rid] = _Robot(rid, entry)
            elif known.deployment.assignment != entry.assignment:  # redeployed meanwhile
                self.robots[rid] = _Robot(rid, entry)
            else:
                # Only the lease moved on: the robot keeps its state and its episode.
                known.deployment = entry
        self._regroup()
        self._publish_stats()

    def _regroup(self) -> None:
        """One group per checkpoint; a group whose robots changed starts its rows afresh."""
        wanted: dict[str, list[str]] = {}
        for rid, robot in sorted(self.robots.items()):
            wanted.setdefault(robot.deployment.checkpoint_path, []).append(rid)
        for path in list(self.groups):
            if path not in wanted:
                del self.groups[path]
        for path, rids in wanted.items():
            group = self.groups.get(path)
            if group is not None and group.robots == rids:
                continue
            loaded = self._load(path)
            if loaded is None:
                continue
            policy, make_executor = loaded
            group = _Group(path, policy, make_executor, rids)
            policy.reset(len(rids))
            group.executor = make_executor(len(rids))
            self.groups[path] = group
            for rid in rids:
                self.robots[rid].episode_id = None

    def _load(self, path: str) -> tuple[Any, Callable[[int], Any]] | None:
        if path in self._loaded:
            return self._loaded[path]
        if path in self._failed:
            return None
        try:
            loaded = load_checkpoint(self.storage_dir / path, self.device)
        except Exception as exc:  # its robots hold; the others keep running
            log.error("checkpoint %s cannot be loaded: %s", path, exc)
            self._failed.add(path)
            return None
        self._loaded[path] = loaded
        return loaded

    def _read_states(self) -> None:
        while True:
            message = self._pubsub.get_message(timeout=0.0)
            if message is None:
                return
            if message.get("type") != "message":
                continue
            rid = message["channel"].decode().split(":")[1]
            robot = self.robots.get(rid)
            if robot is None:
                continue
            try:
                robot.state = bus.decode_state(message["data"])
            except ValueError:
                continue
            robot.received_s = time.perf_counter()

    def _now_s(self, robot: _Robot) -> float:
        """The robot's sim time now in [s], from its newest state."""
        assert robot.state is not None
        return float(robot.state["t_s"]) + (time.perf_counter() - robot.received_s) * self.speed

    def _driven(self, robot: _Robot) -> bool:
        state = robot.state
        return (
            state is not None
            and robot.deployment.paused_by is None  # a supervisor has taken it over
            and state.get("state") in DRIVEN_STATES
            and state.get("episode_id") is not None
        )

    def _collect(self, group: _Group) -> None:
        """Push a finished inference's chunk rows to the robots still in that episode."""
        future = group.inflight
        if future is None or not future.done():
            return
        group.inflight = None
        obs = group.inflight_obs
        group.inflight_obs = None
        try:
            chunk = future.result()
        except Exception as exc:
            log.error("inference failed for %s: %s", group.checkpoint_path, exc)
            return
        group.inference_s = time.perf_counter() - group.inflight_started
        self.inference_ms.append(group.inference_s * 1000.0)
        assert obs is not None
        rows, t_obs, episodes = obs
        self.batch_robots.append(len(rows))
        for k, row in enumerate(rows):
            robot = self.robots.get(group.robots[row])
            if robot is None or robot.episode_id != episodes[k] or robot.state is None:
                continue  # gone, or a new episode began meanwhile
            now = self._now_s(robot)
            self.staleness_ms.append((now - float(t_obs[k])) * 1000.0 / self.speed)
            group.executor.push(row, chunk, k, float(t_obs[k]))
            robot.uncertainty = float(chunk.uncertainty[k])

    def _plan(self, group: _Group) -> None:
        """Start the group's next batched ``act`` when a robot will need a chunk by the time
        it returns."""
        if group.inflight is not None:
            return
        rows: list[int] = []
        due = False
        for row, rid in enumerate(group.robots):
            robot = self.robots[rid]
            if not self._driven(robot):
                # Taken over or between episodes: once driven again (after a hand-back), its
                # row starts afresh from the state it is in then.
                robot.episode_id = None
                continue
            assert robot.state is not None
            if robot.state["episode_id"] != robot.episode_id:
                robot.episode_id = robot.state["episode_id"]
                group.executor.reset(row)
                _reset_row(group.policy, row)
            rows.append(row)
            lookahead = group.inference_s * self.speed
            due = due or group.executor.needs_chunk(row, self._now_s(robot) + lookahead)
        if not rows or not due:
            return
        states = [self.robots[group.robots[row]].state for row in rows]
        frames = frames_from_states(states)  # type: ignore[arg-type]
        tasks = [self.robots[group.robots[row]].deployment.task for row in rows]
        episodes = [self.robots[group.robots[row]].episode_id for row in rows]
        policy = group.policy
        group.inflight_obs = (rows, frames.t_s.copy(), episodes)
        group.inflight_started = time.perf_counter()
        group.inflight = self._inference.submit(_act_rows, policy, frames, tasks, rows)

    def _command(self, group: _Group, pipe: Any) -> None:
        t_wall = time.time()
        for row, rid in enumerate(group.robots):
            robot = self.robots[rid]
            if not self._driven(robot) or robot.episode_id != robot.state["episode_id"]:  # type: ignore[index]
                continue
            command = group.executor.command(row, self._now_s(robot))
            if command is None:
                continue
            self._seq += 1
            payload = {
                "kind": "target",
                "pos": command.pos.tolist(),
                "quat": command.quat.tolist(),
                "gripper": command.gripper.tolist(),
                "seq": self._seq,
                "t_client": t_wall * 1e3,
                "t_api": t_wall,
                "session": robot.deployment.session,
                # The shard's policy_unsure detector follows it (`sim_fleet.tasks.needs_help`).
                "uncertainty": robot.uncertainty,
            }
            pipe.publish(bus.cmd_channel(rid), bus.pack(payload))
            self.commands += 1

    # ------------------------------------------------------------------ stats

    def stats(self) -> dict[str, Any]:
        """Since the last call: inference ms per batch, robots per batch, chunk staleness
        (observation → chunk in hand, in [ms] of sim time at speed 1), commands per second
        and the runner's CPU use in cores."""
        wall, cpu, commands = time.perf_counter(), time.process_time(), self.commands
        wall0, cpu0, commands0 = self._stats_at
        self._stats_at = (wall, cpu, commands)
        elapsed = max(wall - wall0, 1e-9)
        out: dict[str, Any] = {
            "runner": self.runner_id,
            "pid": os.getpid(),
            "robots": len(self.robots),
            "driving": sum(self._driven(r) for r in self.robots.values()),
            "policies": len(self.groups),
            "commands_per_s": round((commands - commands0) / elapsed, 1),
            "cpu_cores": round((cpu - cpu0) / elapsed, 3),
            "heartbeat_at": time.time(),
        }
        for name, values in (
            ("inference_ms", self.inference_ms),
            ("staleness_ms", self.staleness_ms),
        ):
            if values:
                p50, p99 = np.percentile(values, [50, 99])
                out[f"{name}_p50"], out[f"{name}_p99"] = round(float(p50), 2), round(float(p99), 2)
        if self.batch_robots:
            out["batch_robots_mean"] = round(float(np.mean(self.batch_robots)), 2)
        self.inference_ms, self.staleness_ms, self.batch_robots = [], [], []
        return out

    def _publish_stats(self) -> None:
        self.client.hset(deployments.PILOTS_KEY, self.runner_id, orjson.dumps(self.stats()))


def _act_rows(policy: Any, frames: FrameBatch, tasks: list[str], rows: list[int]) -> Any:
    """``act`` on the group's rows; a policy keeps per-row state, so the batch is widened to
    every row up to the highest with filler rows (their chunks are not used)."""
    n = max(rows) + 1
    if rows == list(range(n)):
        return _select(policy.act(frames, tasks), rows)
    order = np.zeros(n, dtype=np.int64)
    names = [tasks[0]] * n
    for k, row in enumerate(rows):
        order[row] = k
        names[row] = tasks[k]
    wide = FrameBatch(*(getattr(frames, f.name)[order] for f in dataclasses.fields(frames)))
    return _select(policy.act(wide, names), rows)


def _select(chunk: Any, rows: list[int]) -> Any:
    """The chunk's rows ``rows`` in that order (row k of the result is rows[k])."""
    from workers.train.runtime import ActionChunk

    index = np.asarray(rows)
    return ActionChunk(
        chunk.pos[index],
        chunk.quat[index],
        chunk.gripper[index],
        chunk.uncertainty[index],
        chunk.dt_s,
    )


def run_pilot(settings: Any, *, capacity: int, command_hz: float | None, device: str) -> int:
    """Entry point of ``dfactory pilot``: run until SIGTERM/SIGINT; returns the exit status."""
    import signal

    logging.basicConfig(level=logging.WARNING)
    client = redis.Redis.from_url(settings.require_redis_url())
    runner = PilotRunner(
        client,
        Path(settings.storage_dir),
        capacity=capacity,
        command_hz=settings.fleet_control_hz if command_hz is None else command_hz,
        device=device,
    )

    def on_signal(_signum: int, _frame: object) -> None:
        runner.stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    runner.run()
    return 0
