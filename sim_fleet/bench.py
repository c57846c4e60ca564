"""``dfactory bench fleet``: a shard with every robot in an episode, recording, driven by a
scripted command stream from a separate process, timed tick by tick; optionally with idle
robots beside them that wait for a tutor (nobody's, their physics resting)."""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import redis

from sim_fleet import bus
from sim_fleet.collector import freeze_long_lived
from sim_fleet.shard import DEFAULT_CONTROL_HZ, Shard

_CLOCK_TICKS_S = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int, descendants: bool = False) -> float:
    """User + system CPU time in [s] used so far by process `pid` (Linux /proc), plus that of
    its live descendants when asked (a shard and its recorder process)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    total = (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS_S
    if descendants:
        for child in _children(pid):
            with contextlib.suppress(FileNotFoundError, ProcessLookupError):  # exited meanwhile
                total += cpu_seconds(child, descendants=True)
    return total


def _children(pid: int) -> list[int]:
    children: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            children += [int(c) for c in (task / "children").read_text().split()]
        except FileNotFoundError:
            continue
    return children


COMMAND_HZ = 30.0


def _command_stream(redis_url: str, robot_ids: list[str], seconds: float, ready: Any) -> None:
    """Publish target commands at COMMAND_HZ per robot: small circles in front of each arm."""
    client = redis.Redis.from_url(redis_url)
    ready.wait()
    start = time.perf_counter()
    seq = 0
    base = np.array([[0.45, 0.25, 1.0], [0.45, -0.25, 1.0]])
    while (elapsed := time.perf_counter() - start) < seconds:
        seq += 1
        pipe = client.pipeline(transaction=False)
        for k, rid in enumerate(robot_ids):
            phase = elapsed * 1.5 + k
            offset = 0.08 * np.array([math.cos(phase), math.sin(phase), 0.5 * math.sin(phase)])
            message = {
                "seq": seq,
                "session": f"bench-{rid}",
                "t_client": time.time() * 1000.0,
                "kind": "target",
                "pos": (base + offset).tolist(),
                "gripper": [0.5 + 0.5 * math.sin(phase), 1.0],
            }
            pipe.publish(bus.cmd_channel(rid), bus.pack(message))
        pipe.execute()
        time.sleep(max(0.0, start + seq / COMMAND_HZ - time.perf_counter()))


def machine_probe_us(seconds: float = 0.3) -> float:
    """How fast this machine is right now: the median wall time in [µs] of one physics step
    of an idle Sonny, over blocks of 200 steps for about ``seconds`` [s].

    Shared VMs drift in speed; a probe before and after a run tells whether two runs met
    the same machine.
    """
    import mujoco

    from sim_fleet.robot import model

    m = model.build_model()
    d = mujoco.MjData(m)
    blocks: list[float] = []
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline or len(blocks) < 3:
        started = time.perf_counter()
        for _ in range(200):
            mujoco.mj_step(m, d)
        blocks.append((time.perf_counter() - started) / 200 * 1e6)
    return round(float(np.median(blocks)), 2)


def _mujoco_us_per_robot_step(shard: Shard, rounds: int = 30) -> float:
    """CPU in [µs] of one bare physics step (``mj_step2`` + ``mj_step1``, as the World
    steps) of each of the shard's robots in turn, in their current state."""
    import mujoco

    # Each robot's state copied out of the batch, stepped by plain calls one after another.
    m = shard.world.model
    datas = [shard.world.data(i) for i in range(shard.world.n_robots)]
    started = time.process_time()
    for _ in range(rounds):
        for d in datas:
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)
    return round((time.process_time() - started) / (rounds * len(datas)) * 1e6, 2)


def run_fleet_benchmark(
    robots: int,
    seconds: float,
    task: str = "pick_place",
    redis_url: str | None = None,
    control_hz: float = DEFAULT_CONTROL_HZ,
    idle: int = 0,
    shards: int = 1,
) -> dict[str, Any]:
    """Run the benchmark; starts a private Redis unless ``redis_url`` is given.

    ``idle`` robots join the ``robots`` driven ones in the shard without a session; the
    per-robot figures then count every robot of the shard. With ``shards`` > 1, that many
    such shards run at once, each in its own process (as `dfactory up` runs them), timed
    over the same window; the result adds each shard's figures and the fleet's totals."""
    from kit.redis import free_port, start_redis_server

    probe_before = machine_probe_us()
    with tempfile.TemporaryDirectory(prefix="dfactory-bench-") as tmp:
        server = None
        if redis_url is None:
            port = free_port()
            server = start_redis_server(port, Path(tmp) / "redis")
            redis_url = f"redis://127.0.0.1:{port}/0"
        try:
            if shards == 1:
                result = _measure(
                    robots, seconds, task, redis_url, Path(tmp) / "episodes", control_hz, idle
                )
            else:
                args = (robots, seconds, task, redis_url, Path(tmp) / "episodes", control_hz, idle)
                result = _combine(_measure_shards(shards, *args))
        finally:
            if server is not None:
                server.terminate()
                server.wait()
    probe_after = machine_probe_us()
    bare_us = (probe_before + probe_after) / 2
    return {
        **result,
        "overhead_vs_bare_physics": round(result["cpu_us_per_robot_tick"] / bare_us, 2),
        # The same split in two: the physics as it ran, and the software around it.
        "physics_in_run_vs_bare": round(result["physics_in_run_us_per_robot_step"] / bare_us, 2),
        "non_physics_vs_bare_physics": round(result["non_physics_us_per_robot_tick"] / bare_us, 2),
        "machine_probe_us": [probe_before, probe_after],
    }


def _measure_child(
    conn: Any,
    barrier: Any,
    shard_number: int,
    robots: int,
    seconds: float,
    task: str,
    redis_url: str,
    episodes: Path,
    control_hz: float,
    idle: int,
) -> None:
    episodes = episodes / f"shard{shard_number}"  # each shard counts its own files
    result = _measure(
        robots,
        seconds,
        task,
        redis_url,
        episodes,
        control_hz,
        idle,
        shard_number=shard_number,
        barrier=barrier,
    )
    conn.send(result)
    conn.close()


def _measure_shards(shards: int, *args: Any) -> list[dict[str, Any]]:
    """`_measure` in ``shards`` spawned processes at once, their timed windows started
    together (a barrier after each shard's set-up); each shard's result, in shard order."""
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(shards)
    pipes, processes = [], []
    for k in range(shards):
        parent, child = ctx.Pipe(duplex=False)
        process = ctx.Process(target=_measure_child, args=(child, barrier, 90 + k, *args))
        process.start()
        pipes.append(parent)
        processes.append(process)
    try:
        return [pipe.recv() for pipe in pipes]
    finally:
        for process in processes:
            process.join(timeout=30)
            if process.is_alive():
                process.kill()


def _combine(per_shard: list[dict[str, Any]]) -> dict[str, Any]:
    """The fleet's figures from its shards': the slowest shard's real-time factor, the sum
    of their cores, CPU per robot tick over all of them."""
    ticks = [
        r["sim_seconds"] * r["control_hz"] * (r["robots"] + r["idle_robots"]) for r in per_shard
    ]
    factors = [r["real_time_factor"] for r in per_shard]
    cpu_us = sum(r["cpu_us_per_robot_tick"] * n for r, n in zip(per_shard, ticks, strict=True))
    return {
        "shards": len(per_shard),
        "robots": sum(r["robots"] for r in per_shard),
        "idle_robots": sum(r["idle_robots"] for r in per_shard),
        "seconds": max(r["seconds"] for r in per_shard),
        "real_time_factor": min(factors),
        "real_time_factor_mean": round(float(np.mean(factors)), 3),
        "tick_p99_ms": max(r["tick_p99_ms"] for r in per_shard),
        "cpu_cores_used": round(sum(r["cpu_cores_used"] for r in per_shard), 3),
        "cpu_us_per_robot_tick": round(cpu_us / max(sum(ticks), 1), 2),
        "mujoco_us_per_robot_step": round(
            float(np.mean([r["mujoco_us_per_robot_step"] for r in per_shard])), 2
        ),
        "physics_in_run_us_per_robot_step": round(
            float(np.mean([r["physics_in_run_us_per_robot_step"] for r in per_shard])), 2
        ),
        "non_physics_us_per_robot_tick": round(
            sum(
                r["non_physics_us_per_robot_tick"] * n
                for r, n in zip(per_shard, ticks, strict=True)
            )
            / max(sum(ticks), 1),
            2,
        ),
        "control_hz": per_shard[0]["control_hz"],
        "per_shard": per_shard,
    }


def _measure(
    robots: int,
    seconds: float,
    task: str,
    redis_url: str,
    episodes: Path,
    control_hz: float,
    idle: int = 0,
    *,
    shard_number: int = 90,
    barrier: Any = None,
) -> dict[str, Any]:
    client = redis.Redis.from_url(redis_url)
    total = robots + idle
    shard = Shard(
        client, shard=shard_number, n_robots=total, episodes_dir=episodes, control_hz=control_hz
    )
    shard.start()
    driven = shard.slots[:robots]
    for slot in driven:
        session = f"bench-{slot.robot_id}"
        bus.send_control(
            client, slot.robot_id, "assign", task=task, session=session, seed=slot.index
        )
        bus.send_control(client, slot.robot_id, "start_episode", session=session)
    shard.run(max_ticks=2)  # apply the control requests before timing
    ready = mp.get_context("spawn").Event()
    feeder = mp.get_context("spawn").Process(
        target=_command_stream,
        args=(redis_url, [s.robot_id for s in driven], seconds + 1.0, ready),
        daemon=True,
    )
    feeder.start()
    ready.set()
    time.sleep(0.2)
    # Idle robots settle after their start before they rest, as in a running fleet.
    shard.run(max_ticks=shard.tick + shard.rest_settle_ticks)
    freeze_long_lived()  # as `dfactory fleet` does
    shard.tick_ms.clear()
    shard.phase_s = dict.fromkeys(shard.phase_s, 0.0)
    ticks = round(seconds / shard.period_s)
    recorder_pid = shard.recorder_pid
    assert recorder_pid is not None
    if barrier is not None:  # every shard of a multi-shard run starts its window together
        barrier.wait()
    start_tick, wall0, cpu0 = shard.tick, time.perf_counter(), time.process_time()
    recorder_cpu0 = cpu_seconds(recorder_pid)
    shard.world.time_physics = True
    physics0 = shard.world.physics_cpu_s, shard.world.physics_robot_steps
    shard.run(max_ticks=shard.tick + ticks)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    recorder_cpu = cpu_seconds(recorder_pid) - recorder_cpu0
    physics_cpu = shard.world.physics_cpu_s - physics0[0]
    physics_steps = shard.world.physics_robot_steps - physics0[1]
    recording = all(slot.recorder is not None for slot in driven)
    applied = sum(max(slot.last_seq, 0) for slot in driven)
    feeder.terminate()
    feeder.join()
    physics_us = _mujoco_us_per_robot_step(shard)
    shard.close()
    ticks_run = shard.tick - start_tick
    tick_ms = np.asarray(shard.tick_ms)
    sim_s = ticks_run * shard.period_s
    robot_ticks = max(total * ticks_run, 1)
    cpu_us_per_robot_tick = (cpu + recorder_cpu) / robot_ticks * 1e6
    return {
        "robots": robots,
        "idle_robots": idle,
        "seconds": round(wall, 3),
        "sim_seconds": round(sim_s, 3),
        "real_time_factor": round(sim_s / wall, 3),
        "tick_p50_ms": round(float(np.percentile(tick_ms, 50)), 3),
        "tick_p99_ms": round(float(np.percentile(tick_ms, 99)), 3),
        "tick_max_ms": round(float(tick_ms.max()), 3),
        "cpu_cores_used": round((cpu + recorder_cpu) / wall, 3),
        "cpu_cores_recorder": round(recorder_cpu / wall, 3),
        # All shard and recorder CPU per robot per control tick [µs]; divided by the probe's
        # bare step it travels between machines (``overhead_vs_bare_physics``).
        "cpu_us_per_robot_tick": round(cpu_us_per_robot_tick, 2),
        # MuJoCo alone on the shard's own robots (their contacts, their memory), timed after
        # the run in a tight loop.
        "mujoco_us_per_robot_step": physics_us,
        # MuJoCo's CPU inside the run's ticks per robot step: dearer than the tight loop,
        # as each tick starts with caches the sleep before it left cold. The rest of
        # cpu_us_per_robot_tick is the software around the physics (Python, I/O, recorder).
        "physics_in_run_us_per_robot_step": round(physics_cpu / max(physics_steps, 1) * 1e6, 2),
        "non_physics_us_per_robot_tick": round(
            cpu_us_per_robot_tick - physics_cpu / robot_ticks * 1e6, 2
        ),
        "physics_steps_per_s": round(total * ticks_run * shard.world.substeps / wall, 1),
        "physics_timestep_ms": round(float(shard.world.model.opt.timestep) * 1000, 3),
        "control_hz": round(1.0 / shard.period_s, 3),
        "recording": recording,
        "commands_applied_per_robot": round(applied / max(robots, 1), 1),
        "episode_files": len(list(episodes.rglob("*.mcap"))),
        # Share of tick time per phase: physics = IK + MuJoCo steps + state extraction.
        "tick_share": {
            phase: round(seconds_in / max(sum(shard.phase_s.values()), 1e-9), 3)
            for phase, seconds_in in shard.phase_s.items()
        },
    }
