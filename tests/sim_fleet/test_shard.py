"""The fleet shard on a real Redis: control plane, commands, events and crash recovery."""

from __future__ import annotations

import hashlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import redis

from sim_fleet import bus, contract
from sim_fleet.episode_reader import read_episode
from sim_fleet.shard import RECORD_HZ, Shard, tick_phase


@pytest.fixture()
def shard(redis_client: redis.Redis, tmp_path: Path) -> Iterator[Shard]:
    instance = Shard(redis_client, shard=0, n_robots=2, episodes_dir=tmp_path / "episodes")
    instance.start()
    yield instance
    instance.close()


def _control(client: redis.Redis, rid: str, kind: str, **body: Any) -> None:
    bus.send_control(client, rid, kind, **body)


def _events(client: redis.Redis) -> list[tuple[str, dict[str, Any]]]:
    return [bus.decode_event(fields) for _, fields in client.xrange(bus.EVENTS_STREAM)]


def _command(client: redis.Redis, rid: str, **body: Any) -> None:
    client.publish(bus.cmd_channel(rid), bus.pack(body))


def _ticks(shard: Shard, n: int) -> None:
    for _ in range(n):
        shard.step_once()
        time.sleep(0.002)  # let pub/sub deliveries land between ticks


def _watch_states(client: redis.Redis, rid: str) -> Any:
    pubsub = client.pubsub(ignore_subscribe_messages=True)
    pubsub.subscribe(bus.state_channel(rid))
    time.sleep(0.05)
    return pubsub


def _states(pubsub: Any, wait_s: float = 0.3) -> list[dict[str, Any]]:
    """Every state the subscription receives within wait_s [s] (None also stands for the
    ignored subscribe confirmation: keep reading)."""
    states = []
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        message = pubsub.get_message(timeout=0.02)
        if message is not None:
            states.append(bus.decode_state(message["data"]))
    return states


def _start(client: redis.Redis, shard: Shard, rid: str, session: str = "S1") -> None:
    _control(client, rid, "assign", task="pick_place", session=session, tutor_id=7, seed=3)
    _control(client, rid, "start_episode", session=session)
    _ticks(shard, 2)


def test_registry_lists_every_robot_with_a_fresh_heartbeat(
    shard: Shard, redis_client: redis.Redis
) -> None:
    entries = bus.decode_registry(redis_client.hgetall(bus.ROBOTS_KEY))
    assert [e.robot_id for e in entries] == ["s00-r000", "s00-r001"]
    assert all(e.online() and e.state == "idle" for e in entries)


def test_episode_start_drive_finish_produces_a_durable_file(
    shard: Shard, redis_client: redis.Redis, tmp_path: Path
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid)
    assert shard.by_id[rid].state == "teleop"
    start = shard.world.frame(0).ee_pos[0].copy()
    goal = start + np.array([0.05, 0.0, 0.05])
    for seq in range(1, 30):
        _command(
            redis_client,
            rid,
            seq=seq,
            session="S1",
            kind="target",
            pos=[goal.tolist(), shard.world.frame(0).target_pos[1].tolist()],
        )
        _ticks(shard, shard.record_every)  # one recorded frame per command
    _control(redis_client, rid, "mark_subtask", name="grasp")
    _ticks(shard, 3)
    _control(redis_client, rid, "stop_episode", outcome="success")
    _ticks(shard, 1)
    shard._finisher.submit(lambda: None).result()  # wait for the file to be durable
    kinds = [kind for kind, _ in _events(redis_client)]
    assert kinds == ["episode_started", "episode_finished"]
    finished = _events(redis_client)[1][1]
    assert finished["outcome"] == "success" and finished["tutor_id"] == 7
    assert finished["subtask_markers"][0]["name"] == "grasp"
    path = tmp_path / finished["file_path"]
    assert hashlib.sha256(path.read_bytes()).hexdigest() == finished["sha256"]
    episode = read_episode(path)
    assert len(episode.t_s) == finished["frame_count"] >= 30
    assert np.allclose(np.diff(episode.t_s), 1.0 / RECORD_HZ), "frames at 50 Hz, none missing"
    moved = np.linalg.norm(episode.ee_pos[-1, 0] - episode.ee_pos[0, 0])
    assert moved > 0.03, "the commanded motion is in the recording"
    assert episode.commands, "received commands are recorded with their seq"


def test_commands_from_another_session_never_reach_the_robot(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid, session="owner")
    before = shard.world.frame(0).target_pos.copy()
    _command(
        redis_client, rid, seq=1, session="intruder", kind="target", pos=(before + 0.1).tolist()
    )
    _ticks(shard, 3)
    assert np.allclose(shard.world.frame(0).target_pos, before)
    assert shard.by_id[rid].rejected == 1


def test_non_finite_and_misshapen_commands_are_refused_with_a_reason(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid)
    before = shard.world.frame(0).target_pos.copy()
    _command(
        redis_client,
        rid,
        seq=1,
        session="S1",
        kind="target",
        pos=[[float("nan"), 0, 1], [0.4, -0.2, 1.0]],
    )
    _ticks(shard, 2)
    assert "non-finite" in (shard.by_id[rid].last_error or "")
    _command(redis_client, rid, seq=2, session="S1", kind="target", pos=[1, 2, 3])
    _ticks(shard, 2)
    assert "shape" in (shard.by_id[rid].last_error or "")
    assert np.allclose(shard.world.frame(0).target_pos, before)
    assert shard.by_id[rid].rejected == 2


def test_a_zero_quaternion_hand_command_is_refused_and_hand_mode_keeps_working(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid)
    home = shard.world.frame(0).target_pos.copy()
    still, identity = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[1.0, 0, 0, 0], [1.0, 0, 0, 0]]
    zero = [[0.0, 0, 0, 0], [1.0, 0, 0, 0]]
    _command(redis_client, rid, seq=1, session="S1", kind="hand", hand_pos=still, hand_quat=zero)
    _ticks(shard, 2)
    assert "hand_quat: a quaternion has zero length" in (shard.by_id[rid].last_error or "")
    assert shard.by_id[rid].rejected == 1 and shard.by_id[rid].hand == [None, None]
    # The mapping begins at the next valid command and follows the hand from there.
    for seq, dx in ((2, 0.0), (3, 0.05)):
        moved = [[dx, 0.0, 0.0], [0.0, 0.0, 0.0]]
        _command(
            redis_client, rid, seq=seq, session="S1", kind="hand", hand_pos=moved,
            hand_quat=identity,
        )  # fmt: skip
        _ticks(shard, 2)
    assert shard.by_id[rid].last_seq == 3 and shard.by_id[rid].rejected == 1
    target = shard.world.frame(0).target_pos
    assert np.allclose(target[0] - home[0], [0.05, 0.0, 0.0], atol=1e-6)
    assert np.allclose(target[1], home[1], atol=1e-6)


@pytest.mark.parametrize(
    ("seq", "t_client", "reason"),
    [
        (float("nan"), 0.0, "seq: expected an integer"),
        ("7", 0.0, "seq: expected an integer"),
        (True, 0.0, "seq: expected an integer"),
        (2**63, 0.0, r"seq: expected an integer in \[0, 2\^63\)"),
        (5, float("inf"), "t_client: expected a finite number"),
        (5, "soon", "t_client: expected a finite number"),
    ],
)
def test_a_command_with_a_bad_seq_or_client_time_is_refused_and_the_shard_ticks_on(
    shard: Shard, redis_client: redis.Redis, seq: Any, t_client: Any, reason: str
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid)
    target = shard.world.frame(0).target_pos.tolist()
    _command(redis_client, rid, seq=seq, t_client=t_client, session="S1", kind="target", pos=target)
    _ticks(shard, 2)
    assert re.search(reason, shard.by_id[rid].last_error or ""), shard.by_id[rid].last_error
    assert shard.by_id[rid].last_seq == -1
    _command(redis_client, rid, seq=6, session="S1", kind="target", pos=target)
    _ticks(shard, 2)
    assert shard.by_id[rid].last_seq == 6, "the robot takes the next good command"


def test_state_is_published_with_the_last_applied_seq(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r001"
    pubsub = _watch_states(redis_client, rid)
    _start(redis_client, shard, rid)
    target = shard.world.frame(1).target_pos.copy()
    _command(
        redis_client, rid, seq=41, session="S1", kind="target", pos=target.tolist(), t_client=1234.5
    )
    _ticks(shard, 3)
    states = _states(pubsub, 1.0)
    pubsub.close()
    assert states and states[-1]["seq"] == 41 and states[-1]["t_client"] == 1234.5
    assert states[-1]["state"] == "teleop" and len(states[-1]["ee_pos"]) == 6


def test_a_driven_robot_publishes_each_new_command_and_at_least_30_hz_without(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r000"
    pubsub = _watch_states(redis_client, rid)
    _start(redis_client, shard, rid)
    _states(pubsub)
    # No commands: states still come at >= 30 Hz of sim time (ticks are 100 Hz).
    for _ in range(round(1.0 / shard.period_s)):  # one second
        shard.step_once()
    quiet = _states(pubsub)
    assert 30 <= len(quiet) <= 34
    # A command on every tick: every tick's state carries the command it applied.
    target = shard.world.frame(0).target_pos.copy()
    for seq in range(1, 11):
        _command(redis_client, rid, seq=seq, session="S1", kind="target", pos=target.tolist())
        time.sleep(0.01)  # delivered before the tick
        shard.step_once()
    driven = _states(pubsub)
    pubsub.close()
    assert [s["seq"] for s in driven] == list(range(1, 11))
    assert all(s["t_server"] > 0 and len(s["qvel"]) == len(s["qpos"]) for s in driven)


def test_control_requests_apply_on_the_next_tick_and_unhinted_ones_on_the_sweep(
    shard: Shard, redis_client: redis.Redis
) -> None:
    _control(redis_client, "s00-r000", "assign", task="pick_place", session="S1", seed=1)
    time.sleep(0.05)
    shard.step_once()
    assert shard.by_id["s00-r000"].session == "S1", "a hinted request applies at once"
    # Written without the hint (another client, or a hint lost in a reconnect).
    redis_client.xadd(
        bus.control_stream("s00-r001"),
        bus.encode_control("assign", task="pick_place", session="S2", seed=2),  # type: ignore[arg-type]
    )
    for _ in range(shard.control_sweep_every + 1):
        shard.step_once()
    assert shard.by_id["s00-r001"].session == "S2"


def test_finished_episodes_carry_the_motion_stats_of_their_file(
    shard: Shard, redis_client: redis.Redis, tmp_path: Path
) -> None:
    from sim_fleet.episode_stats import summarize_motion

    rid = "s00-r000"
    _start(redis_client, shard, rid)
    start = shard.world.frame(0).target_pos.copy()
    for seq in range(1, 40):
        goal = start + np.array([[0.002 * seq, 0.0, 0.0], [0.0, 0.0, 0.0]])
        _command(redis_client, rid, seq=seq, session="S1", kind="target", pos=goal.tolist())
        _ticks(shard, shard.record_every)
    _control(redis_client, rid, "stop_episode", outcome="success")
    _ticks(shard, 1)
    shard._finisher.submit(lambda: None).result()
    finished = _events(redis_client)[-1][1]
    episode = read_episode(tmp_path / finished["file_path"])
    from_file = summarize_motion(episode.t_s, episode.ee_pos, episode.gripper).as_dict()
    assert finished["motion"]["path_length_m"] > 0.05
    assert finished["motion"]["duration_s"] > 0.5
    assert 0 < episode.t_s[0] <= 0.02 + 1e-9 and np.all(np.diff(episode.t_s) > 0), (
        "frames start at the reset and only move forward"
    )
    for name, value in from_file.items():
        # The file stores float32: the shard's stats (float64) agree to that precision; an
        # interval at the idle threshold may count differently.
        tolerance = 0.05 if name == "idle_fraction" else 1e-4
        assert finished["motion"][name] == pytest.approx(value, rel=1e-3, abs=tolerance), name


def test_the_recorder_process_writes_every_frame_even_when_ticks_run_back_to_back(
    shard: Shard, redis_client: redis.Redis, tmp_path: Path
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid)
    for _ in range(150 * shard.record_every):
        shard.step_once()  # back to back, faster than the recorder is sent work
    shard.run(max_ticks=shard.tick + 10 * shard.record_every)
    # Frame ticks after the one whose control phase started the episode, up to the stop.
    started, last = shard.by_id[rid].episode_started_tick, shard.tick - 1
    expected = sum(1 for t in range(started + 1, last + 1) if t % shard.record_every == 0)
    _control(redis_client, rid, "stop_episode", outcome="success")
    _ticks(shard, 1)
    shard._finisher.submit(lambda: None).result()
    finished = _events(redis_client)[-1][1]
    episode = read_episode(tmp_path / finished["file_path"])
    assert len(episode.t_s) == finished["frame_count"] == expected > 150
    assert np.allclose(np.diff(episode.t_s), 1.0 / RECORD_HZ), "no frame is missing"
    assert finished["motion"]["duration_s"] == pytest.approx(episode.t_s[-1] - episode.t_s[0])


def test_a_shard_whose_recorder_dies_stops_and_its_episode_is_recovered_on_restart(
    redis_client: redis.Redis, tmp_path: Path
) -> None:
    from sim_fleet.recording.process import RecorderDied

    episodes = tmp_path / "episodes"
    first = Shard(redis_client, shard=0, n_robots=1, episodes_dir=episodes)
    first.start()
    try:
        _start(redis_client, first, "s00-r000")
        episode_id = first.by_id["s00-r000"].episode_id
        # 6 s: a chunk spans at most 5 s of episode, so the first one reaches the disk.
        first.run(max_ticks=first.tick + round(6.0 / first.period_s))
        recorder_pid = first.recorder_pid
        assert recorder_pid is not None
        os.kill(recorder_pid, signal.SIGKILL)
        with pytest.raises(RecorderDied):
            first.run(max_ticks=first.tick + 500)
    finally:
        first.close()
    assert not [kind for kind, _ in _events(redis_client) if kind == "episode_finished"]
    restarted = Shard(redis_client, shard=0, n_robots=1, episodes_dir=episodes)
    restarted.start()
    restarted.close()
    recovered = [body for kind, body in _events(redis_client) if kind == "episode_recovered"]
    assert [body["episode_id"] for body in recovered] == [episode_id]
    assert recovered[0]["frame_count"] > 100, "what reached the disk is kept"


def test_commands_flow_again_after_redis_drops_the_subscription(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid)
    redis_client.client_kill_filter(_type="pubsub")
    target = shard.world.frame(0).target_pos.copy()
    deadline = time.monotonic() + 5.0
    seq = 0
    while shard.by_id[rid].last_seq < 1:
        assert time.monotonic() < deadline, "commands never reached the robot again"
        seq += 1
        _command(redis_client, rid, seq=seq, session="S1", kind="target", pos=target.tolist())
        _ticks(shard, 5)
    assert shard._commands.reconnects == 1


@pytest.mark.slow
def test_shard_killed_mid_episode_is_recovered_on_restart(
    redis_url: str, redis_client: redis.Redis, tmp_path: Path
) -> None:
    env = {
        **os.environ,
        "DFACTORY_REDIS_URL": redis_url,
        "DFACTORY_STORAGE_DIR": str(tmp_path),
        "MUJOCO_GL": "egl",
    }
    argv = [sys.executable, "-m", "cli", "fleet", "--robots", "1", "--shard", "0"]
    proc = subprocess.Popen(argv, env=env)
    try:
        deadline = time.monotonic() + 60
        while not redis_client.hexists(bus.ROBOTS_KEY, "s00-r000"):
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.1)
        _control(redis_client, "s00-r000", "assign", task="pick_place", session="S", seed=1)
        _control(redis_client, "s00-r000", "start_episode", session="S", episode_id="crashed1")
        time.sleep(7.0)  # longer than the recorder's longest chunk (5 s of episode time)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        partials = list(tmp_path.rglob("*.mcap.partial"))
        assert [p.name for p in partials] == ["crashed1.mcap.partial"]
        proc = subprocess.Popen(argv, env=env)
        deadline = time.monotonic() + 60
        while "episode_recovered" not in [k for k, _ in _events(redis_client)]:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    recovered = next(body for kind, body in _events(redis_client) if kind == "episode_recovered")
    assert recovered["episode_id"] == "crashed1"
    assert recovered["metadata"]["robot"] == "s00-r000"
    episode = read_episode(tmp_path / recovered["file_path"])
    assert 0 < len(episode.t_s) == recovered["frame_count"] <= 7.5 * 50
    assert not list(tmp_path.rglob("*.mcap.partial"))


def _registry_state(client: redis.Redis, rid: str) -> str:
    return bus.decode_registry({rid: client.hget(bus.ROBOTS_KEY, rid)})[0].state


def test_a_refused_control_request_is_a_fault_event_and_leaves_the_robot_as_it_was(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r000"
    _control(redis_client, rid, "assign", task="pick_place", session="S1", seed=3)
    _ticks(shard, 2)
    _control(redis_client, rid, "reset", task="juggle")
    _control(redis_client, rid, "reset", seed=-1)
    _ticks(shard, 2)
    faults = [body for kind, body in _events(redis_client) if kind == "fault"]
    assert [f["request"] for f in faults] == ["reset", "reset"]
    assert "juggle" in faults[0]["reason"] and "seed" in faults[1]["reason"]
    assert all(f["state"] == "idle" and f["at"] > 0 for f in faults)
    slot = shard.by_id[rid]
    assert (slot.state, slot.task, slot.seed, slot.session) == ("idle", "pick_place", 3, "S1")
    _control(redis_client, rid, "start_episode", session="S1")
    _ticks(shard, 2)
    assert slot.state == "teleop", "the robot still works"


def test_a_robot_whose_reset_failed_is_in_fault_until_the_next_reset(
    shard: Shard, redis_client: redis.Redis, monkeypatch: pytest.MonkeyPatch
) -> None:
    rid = "s00-r000"
    _start(redis_client, shard, rid)
    # The physics reset fails once, as a broken model or layout would make it.
    reset = shard.world.reset

    def failing_reset(*args: Any, **kwargs: Any) -> Any:
        monkeypatch.setattr(shard.world, "reset", reset)
        raise RuntimeError("layout failed")

    monkeypatch.setattr(shard.world, "reset", failing_reset)
    _control(redis_client, rid, "stop_episode", outcome="success")
    _ticks(shard, 2)
    fault = next(body for kind, body in _events(redis_client) if kind == "fault")
    assert fault["reason"] == "control request failed: layout failed"
    assert fault["request"] == "stop_episode" and fault["state"] == "fault"
    assert shard.by_id[rid].state == "fault" and _registry_state(redis_client, rid) == "fault"
    target = shard.world.frame(0).target_pos.copy()
    _command(redis_client, rid, seq=1, session="S1", kind="target", pos=(target + 0.05).tolist())
    _control(redis_client, rid, "start_episode", session="S1")
    _ticks(shard, 3)
    assert shard.by_id[rid].state == "fault" and shard.by_id[rid].recorder is None
    assert np.allclose(shard.world.frame(0).target_pos, target), "no command is applied"
    _control(redis_client, rid, "reset", reason="fault")
    _ticks(shard, 2)
    assert shard.by_id[rid].state == "idle" and _registry_state(redis_client, rid) == "idle"
    assert shard.by_id[rid].session == "S1", "the tutor keeps the robot"


def test_the_pending_event_is_fsynced_before_its_rename_and_its_folder_after(
    shard: Shard, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[str] = []
    fsync = os.fsync

    def recording_fsync(fd: int) -> None:
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    folder = tmp_path / "episodes" / "2026" / "01" / "01"
    folder.mkdir(parents=True)
    (folder / "ep1.mcap").write_bytes(b"mcap")
    event = contract.EpisodeFinished(episode_id="ep1", robot_id="s00-r000")
    shard.episodes.announce_finished(folder / "ep1.mcap", event)
    assert [p for p in synced if "ep1" in p or p == str(folder)] == [
        str(folder / "ep1.mcap.event.json.tmp"),
        str(folder),
    ]
    assert not list(folder.glob("*.event.json*")), "removed once Redis had the event"


@pytest.mark.slow
def test_an_episode_ended_while_redis_is_down_is_registered_once_it_is_back(
    tmp_path: Path,
) -> None:
    from kit.redis import free_port, start_redis_server

    port = free_port()
    server = start_redis_server(port, tmp_path / "redis")
    client = redis.Redis.from_url(f"redis://127.0.0.1:{port}/0")
    shard = Shard(client, shard=0, n_robots=1, episodes_dir=tmp_path / "episodes")
    shard.episodes.emit_retry_s = 0.5
    try:
        shard.start()
        _start(client, shard, "s00-r000")
        episode_id = shard.by_id["s00-r000"].episode_id
        server.terminate()
        server.wait()
        # One second: the robots keep running without Redis.
        shard.run(max_ticks=shard.tick + round(1.0 / shard.period_s))
        assert shard.world.time_s(0) > 0.9
        shard.close()  # stopping ends the episode; its event cannot reach Redis
        pending = list((tmp_path / "episodes").rglob("*.event.json"))
        assert len(pending) == 1, "the ended episode waits on disk for Redis"
        server = start_redis_server(port, tmp_path / "redis")
        restarted = Shard(client, shard=0, n_robots=1, episodes_dir=tmp_path / "episodes")
        restarted.start()
        restarted.close()
        finished = [body for kind, body in _events(client) if kind == "episode_finished"]
        assert [body["episode_id"] for body in finished] == [episode_id]
        assert finished[0]["reason"] == "shard stopped" and finished[0]["frame_count"] > 40
        assert not list((tmp_path / "episodes").rglob("*.event.json"))
    finally:
        server.terminate()
        server.wait()


def test_shards_tick_on_one_grid_each_at_its_own_phase(
    redis_client: redis.Redis, tmp_path: Path
) -> None:
    assert [tick_phase(n) for n in range(5)] == [0.0, 0.5, 0.25, 0.75, 0.125]
    for number in (0, 1, 3):
        other = Shard(redis_client, shard=number, n_robots=1, episodes_dir=tmp_path / "e")
        try:
            first = other.clock.first_tick_time()
            on_monotonic = first - time.perf_counter() + time.monotonic()
            # The next grid point: at most one period plus the largest phase here (3/4) away.
            assert 0 < first - time.perf_counter() <= other.period_s * 1.76
            phase = (on_monotonic / other.period_s) % 1.0
            assert min(abs(phase - tick_phase(number)), 1 - abs(phase - tick_phase(number))) < 0.02
        finally:
            other.close()


def test_an_idle_robot_rests_with_its_state_published_and_moves_once_assigned(
    shard: Shard, redis_client: redis.Redis
) -> None:
    rid = "s00-r001"
    pubsub = _watch_states(redis_client, rid)
    ticks_per_s = round(1.0 / shard.period_s)
    for _ in range(ticks_per_s):  # the robot settles after its reset, then rests
        shard.step_once()
    _states(pubsub, 0.1)
    changed, t0 = 0, shard.world.time_s(1)
    for _ in range(ticks_per_s):
        qpos = shard.world.data(1).qpos.copy()
        shard.step_once()
        changed += not np.array_equal(shard.world.data(1).qpos, qpos)
    assert changed <= 1  # one settling step a second at most
    assert shard.world.time_s(1) == pytest.approx(t0 + 1.0)
    idle = _states(pubsub)
    assert 4 <= len(idle) <= 6 and all(s["state"] == "idle" for s in idle)
    assert idle[-1]["t_s"] > idle[0]["t_s"] and all(np.isfinite(idle[-1]["qpos"]))
    # Assigned and driven: it steps on every tick from the first one.
    _start(redis_client, shard, rid)
    target = shard.world.frame(1).ee_pos + np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.0]])
    _command(redis_client, rid, seq=1, session="S1", kind="target", pos=target.tolist())
    time.sleep(0.01)
    moved = 0
    for _ in range(10):
        qpos = shard.world.data(1).qpos.copy()
        shard.step_once()
        moved += not np.array_equal(shard.world.data(1).qpos, qpos)
    driven = _states(pubsub)
    pubsub.close()
    assert moved == 10 and driven[-1]["state"] == "teleop" and driven[-1]["seq"] == 1
    assert driven[-1]["ee_pos"][2] > idle[-1]["ee_pos"][2] + 0.005
