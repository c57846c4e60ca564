"""Executing policies: load -> act on live frames, and the receding-horizon executor."""

from __future__ import annotations

import numpy as np
import pytest

from sim_fleet.world import World
from tests.workers.train.support import TOY_TASK
from workers.train.runtime import ActionChunk, ChunkExecutor, LoadedPolicy, Policy
from workers.train.trainer import TrainResult

CONTROL_HZ = 50.0


@pytest.fixture(scope="module")
def world() -> World:
    w = World(3, control_hz=CONTROL_HZ)
    for i in range(3):
        w.reset(i, TOY_TASK, seed=i)
    return w


@pytest.mark.parametrize("head", ["chunk", "flow"])
def test_a_loaded_policy_acts_on_live_frames(
    head: str, request: pytest.FixtureRequest, world: World
) -> None:
    run: TrainResult = request.getfixturevalue(f"{head}_run")
    policy: Policy = LoadedPolicy.load(run.checkpoint_dir, device="auto")
    policy.reset(3)
    chunk = policy.act(world.frame_batch([0, 1, 2]), [TOY_TASK] * 3)
    h = 8
    assert chunk.pos.shape == (3, h, 2, 3) and chunk.quat.shape == (3, h, 2, 4)
    assert chunk.gripper.shape == (3, h, 2) and chunk.uncertainty.shape == (3,)
    assert chunk.dt_s == pytest.approx(0.1)
    assert np.allclose(np.linalg.norm(chunk.quat, axis=-1), 1.0)
    assert np.all((chunk.gripper >= 0) & (chunk.gripper <= 1))
    if head == "flow":
        assert np.all(chunk.uncertainty > 0)
        # Sampling restarts from the seed on reset: the same frames give the same chunk.
        policy.reset(3)
        again = policy.act(world.frame_batch([0, 1, 2]), [TOY_TASK] * 3)
        np.testing.assert_array_equal(again.pos, chunk.pos)
    else:
        assert np.all(chunk.uncertainty == 0)
    # The executor drives the world with the chunk's commands.
    executor = LoadedPolicy.load(run.checkpoint_dir).make_executor(3)
    for i in range(3):
        executor.push(i, chunk, i, world.time_s(i))
        command = executor.command(i, world.time_s(i))
        assert command is not None
        world.apply_command(i, command)
    world.step()


def _constant_chunk(value: float, horizon: int = 4, dt_s: float = 0.1) -> ActionChunk:
    pos = np.zeros((1, horizon, 2, 3))
    pos[..., 0] = value + np.arange(horizon)[None, :, None]  # x moves 1 m per step
    quat = np.tile([1.0, 0, 0, 0], (1, horizon, 2, 1))
    gripper = np.full((1, horizon, 2), 0.5)
    return ActionChunk(pos, quat, gripper, np.zeros(1), dt_s)


def test_the_executor_replans_every_n_action_steps_and_interpolates() -> None:
    executor = ChunkExecutor(1, n_action_steps=2)
    dt = 1 / CONTROL_HZ
    assert executor.needs_chunk(0, 0.0) and executor.command(0, 0.0) is None
    replans = []
    for tick in range(60):
        t = tick * dt
        if executor.needs_chunk(0, t):
            replans.append(tick)
            executor.push(0, _constant_chunk(10.0 * len(replans)), 0, t)
        command = executor.command(0, t)
        assert command is not None and command.pos is not None
        if tick == 2:  # 0.04 s into a chunk of 0.1 s steps: 40 % of the way to step 1
            assert command.pos[0, 0] == pytest.approx(10.4)
    # 2 steps of 0.1 s at 50 Hz: a new chunk every 10 ticks.
    assert replans == [0, 10, 20, 30, 40, 50]


def test_temporal_ensembling_blends_overlapping_chunks_oldest_first() -> None:
    k = 0.5
    executor = ChunkExecutor(1, n_action_steps=2, ensemble_coeff=k)
    executor.push(0, _constant_chunk(0.0), 0, 0.0)
    executor.push(0, _constant_chunk(100.0), 0, 0.2)
    command = executor.command(0, 0.2)
    assert command is not None and command.pos is not None
    # At 0.2 s the old chunk is at its step 2 (x = 2), the new one at step 0 (x = 100).
    w_old, w_new = 1.0, np.exp(-k)
    expected = (w_old * 2.0 + w_new * 100.0) / (w_old + w_new)
    assert command.pos[0, 0] == pytest.approx(expected)
    # Once the old chunk has run out (past its last step at 0.3 s) only the new one counts.
    late = executor.command(0, 0.35)
    assert late is not None and late.pos is not None
    assert late.pos[0, 0] == pytest.approx(101.5)
    plain = ChunkExecutor(1, n_action_steps=2)
    plain.push(0, _constant_chunk(0.0), 0, 0.0)
    plain.push(0, _constant_chunk(100.0), 0, 0.2)
    only_new = plain.command(0, 0.2)
    assert only_new is not None and only_new.pos is not None
    assert only_new.pos[0, 0] == pytest.approx(100.0)


def _gripper_chunk(value: float, horizon: int = 4) -> ActionChunk:
    chunk = _constant_chunk(0.0, horizon)
    chunk.gripper[:] = value
    return chunk


def test_the_gripper_command_is_binary_with_hysteresis() -> None:
    executor = ChunkExecutor(1, n_action_steps=1, gripper_threshold=0.5, gripper_hysteresis=0.1)
    sent = []
    for i, value in enumerate([0.9, 0.45, 0.35, 0.55, 0.65, 0.45]):
        executor.push(0, _gripper_chunk(value), 0, 0.1 * i)
        command = executor.command(0, 0.1 * i)
        assert command is not None and command.gripper is not None
        sent.append(float(command.gripper[0]))
    # Open until below 0.4, closed until above 0.6: an averaged 0.45 neither closes an open
    # hand nor opens a closed one.
    assert sent == [1.0, 1.0, 0.0, 0.0, 1.0, 1.0]
    executor.reset(0)
    executor.push(0, _gripper_chunk(0.45), 0, 0.0)
    command = executor.command(0, 0.0)
    assert command is not None and command.gripper is not None
    assert command.gripper[0] == 1.0  # a new episode starts open
    raw = ChunkExecutor(1, n_action_steps=1)
    raw.push(0, _gripper_chunk(0.3), 0, 0.0)
    command = raw.command(0, 0.0)
    assert command is not None and command.gripper is not None
    assert command.gripper[0] == pytest.approx(0.3)
