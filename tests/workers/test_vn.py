"""Velocity normalization: the speed map, the frame selection and the variance it removes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workers.vn import (
    EpisodeMotion,
    TaskSpeedStats,
    VNInputError,
    VNParams,
    median_perceived_speed,
    perceived_speed_variance,
    select_frames,
    speed_map,
    speed_map_inverse,
    stage1_speedup,
    task_statistics,
    uniform_frames,
)
from workers.vn_bench import benchmark_pure_vn
from workers.vn_synthetic import OperatorStyle, demonstration, mixed_style_demonstrations

RATE_SRC_HZ = 50.0
M_LOW, M_HIGH = 0.05, 0.15


def stats_for(median_m_s: float, upper_m_s: float) -> TaskSpeedStats:
    return TaskSpeedStats(
        median_characteristic_speed_m_s=median_m_s,
        upper_speed_m_s=upper_m_s,
        n_episodes=10,
        n_moving_frames=1000,
    )


def piecewise_episode(
    pieces: list[tuple[float, float]], grip_close_at_s: float | None = None
) -> EpisodeMotion:
    """Arm 0 moves along x at each (duration_s, speed_m_s) piece in turn; arm 1 holds still.

    With `grip_close_at_s`, gripper 0 closes over 0.2 s starting then.
    """
    durations = np.array([d for d, _ in pieces])
    speeds = np.array([v for _, v in pieces])
    t = np.arange(0.0, durations.sum(), 1.0 / RATE_SRC_HZ)
    piece = np.searchsorted(np.cumsum(durations), t, side="right").clip(0, len(pieces) - 1)
    x = np.concatenate([[0.0], np.cumsum(speeds[piece][:-1] / RATE_SRC_HZ)])
    ee_pos = np.zeros((t.size, 2, 3))
    ee_pos[:, 0, 0] = x
    ee_pos[:, 1] = [0.3, -0.2, 0.2]
    gripper = np.zeros((t.size, 2))
    if grip_close_at_s is not None:
        gripper[:, 0] = np.clip((t - grip_close_at_s) / 0.2, 0.0, 1.0)
    return EpisodeMotion(t_s=t, ee_pos=ee_pos, gripper=gripper)


def select(ep: EpisodeMotion, stats: TaskSpeedStats, params: VNParams | None = None):
    return select_frames(ep.t_s, ep.ee_pos, ep.gripper, stats, params or VNParams())


# The speed map H


@pytest.mark.parametrize("min_slope", [1e-3, 0.25, 0.7, 1.0])
def test_speed_map_is_strictly_increasing_with_bounded_slope(min_slope: float) -> None:
    x = np.linspace(0.0, 20 * M_HIGH, 20001)
    h = speed_map(x, M_LOW, M_HIGH, min_slope)
    slope = np.diff(h) / np.diff(x)
    assert (slope > 0).all()
    assert slope.min() >= min_slope - 1e-9
    assert slope.max() <= 1 + 1e-9


def test_speed_map_is_identity_below_m_and_compresses_above() -> None:
    slow = np.linspace(0.0, M_LOW, 101)
    np.testing.assert_array_equal(speed_map(slow, M_LOW, M_HIGH), slow)
    fast = np.linspace(1.01 * M_LOW, 10 * M_HIGH, 100)
    assert (speed_map(fast, M_LOW, M_HIGH) < fast).all()
    # Without a minimum slope, fast speeds saturate at M.
    assert speed_map(1e3, M_LOW, M_HIGH, min_slope=1e-9) == pytest.approx(M_HIGH, rel=1e-3)


@pytest.mark.parametrize("min_slope", [1e-4, 0.25, 1.0])
def test_speed_map_inverse_round_trips(min_slope: float) -> None:
    x = np.linspace(0.0, 30 * M_HIGH, 5001)
    back = speed_map_inverse(speed_map(x, M_LOW, M_HIGH, min_slope), M_LOW, M_HIGH, min_slope)
    np.testing.assert_allclose(back, x, rtol=1e-9, atol=1e-12)
    y = np.linspace(0.0, 3 * M_HIGH, 501)
    forward = speed_map(speed_map_inverse(y, M_LOW, M_HIGH, 0.25), M_LOW, M_HIGH, 0.25)
    np.testing.assert_allclose(forward, y, rtol=1e-9, atol=1e-12)


def test_speed_map_is_identity_when_upper_breakpoint_is_not_above_m() -> None:
    x = np.linspace(0.0, 1.0, 11)
    for upper in (M_LOW, 0.5 * M_LOW):
        np.testing.assert_array_equal(speed_map(x, M_LOW, upper), x)
        np.testing.assert_array_equal(speed_map_inverse(x, M_LOW, upper), x)
    ep = piecewise_episode([(4.0, 0.05), (4.0, 0.2)])
    selection = select(ep, stats_for(0.05, 0.04))
    assert selection.indices.size > 0


# Frame selection


def test_output_timestamps_are_uniform_at_the_target_rate() -> None:
    ep = mixed_style_demonstrations(1, seed=7)[0]
    for rate_hz in (10.0, 20.0):
        sel = select(ep, task_statistics([ep]), VNParams(rate_hz=rate_hz))
        assert sel.out_t_s[0] == 0.0
        np.testing.assert_allclose(np.diff(sel.out_t_s), 1.0 / rate_hz)
        assert sel.indices.shape == sel.out_t_s.shape
        assert (np.diff(sel.indices) >= 0).all()


def test_stage1_speedup_is_clamped() -> None:
    stats = stats_for(M_LOW, M_HIGH)
    assert stage1_speedup(M_LOW, stats) == 1.0
    assert stage1_speedup(M_LOW / 10, stats) == 1.5
    assert stage1_speedup(M_LOW * 10, stats) == 0.75
    assert stage1_speedup(M_LOW / 1.2, stats) == pytest.approx(1.2)
    crawling = piecewise_episode([(10.0, M_LOW / 5)])
    assert select(crawling, stats).speedup == 1.5


def test_constant_speed_at_task_median_is_nearly_unchanged() -> None:
    ep = piecewise_episode([(12.0, M_LOW)])
    vn = select(ep, stats_for(M_LOW, M_HIGH))
    plain = uniform_frames(ep.t_s, 10.0)
    assert vn.speedup == pytest.approx(1.0)
    assert abs(vn.indices.size - plain.indices.size) <= 1
    n = min(vn.indices.size, plain.indices.size)
    assert np.abs(vn.indices[:n] - plain.indices[:n]).max() <= 1


def test_gripper_window_is_sampled_at_the_normal_rate() -> None:
    slow = 0.02
    ep = piecewise_episode([(10.0, slow)], grip_close_at_s=5.0)
    # Median 1.5x this operator's pace: stage 1 speeds it up 1.5x, H leaves it alone.
    sel = select(ep, stats_for(1.5 * slow, 4 * slow))
    assert sel.speedup == 1.5
    src_t = ep.t_s[sel.indices]
    steps_s = np.diff(src_t)
    inside = (src_t[:-1] > 5.0 - 0.4) & (src_t[1:] < 5.2 + 0.4)
    outside = (src_t[1:] < 5.0 - 0.6) | (src_t[:-1] > 5.2 + 0.6)
    np.testing.assert_allclose(steps_s[inside], 0.1, atol=1e-9)
    np.testing.assert_allclose(steps_s[outside].mean(), 0.15, rtol=0.05)


def test_idle_frames_are_skipped_but_the_last_two_seconds_are_kept() -> None:
    v = M_LOW
    ep = piecewise_episode([(3.0, v), (4.0, 0.0), (3.0, v), (3.0, 0.0)])
    sel = select(ep, stats_for(v, M_HIGH))
    src_t = ep.t_s[sel.indices]
    assert not ((src_t > 3.2) & (src_t < 6.8)).any(), "mid-episode pause kept"
    assert not ((src_t > 10.2) & (src_t < 10.8)).any(), "idle before the last 2 s kept"
    tail = src_t[src_t >= 11.0]
    assert tail.size >= 19
    np.testing.assert_allclose(np.diff(tail), 0.1, atol=1e-9)
    assert sel.out_t_s[-1] == pytest.approx(3.0 + 3.0 + 2.0, abs=0.3)


# What a policy perceives


def one_path_at(factors: tuple[float, ...]) -> list[EpisodeMotion]:
    """The same scene and path demonstrated at each overall pace, without pauses."""
    return [demonstration(OperatorStyle(speed_factor=f), np.random.default_rng(3)) for f in factors]


def test_one_path_at_one_and_two_times_speed_is_perceived_alike() -> None:
    demos = one_path_at((1.0, 2.0))
    params = VNParams()
    stats = task_statistics(demos, params)

    def medians(selector) -> list[float]:
        return [
            median_perceived_speed(ep.ee_pos, selector(ep), params.rate_hz, 0.01) for ep in demos
        ]

    raw = medians(lambda ep: uniform_frames(ep.t_s, params.rate_hz).indices)
    vn = medians(lambda ep: select(ep, stats, params).indices)
    assert raw[1] / raw[0] > 1.7
    # What is left comes from the gripper windows, which keep the recorded pace.
    assert vn[1] / vn[0] == pytest.approx(1.0, abs=0.25)


@pytest.mark.parametrize("moving_speed_m_s", [0.005, 0.01, 0.02])
def test_distance_weighting_sees_twice_the_pace_whatever_the_moving_threshold(
    moving_speed_m_s: float,
) -> None:
    params = VNParams(moving_speed_m_s=moving_speed_m_s, characteristic_weighting="distance")
    demos = one_path_at((1.0, 2.0))
    stats = task_statistics(demos, params)
    speedups = [select(ep, stats, params).speedup for ep in demos]
    assert speedups[0] / speedups[1] == pytest.approx(2.0, rel=0.03)


def test_vn_cuts_cross_episode_speed_variance_by_at_least_the_reported_62_percent() -> None:
    demos = mixed_style_demonstrations(30, seed=0)
    result = perceived_speed_variance(demos)
    assert result.n_episodes == 30
    assert result.variance_reduction >= 0.62
    assert result.log_variance_reduction >= 0.62
    assert json.loads(json.dumps(result.to_dict()))["variance_reduction"] >= 0.62


# Statistics, parameters and errors


def test_task_statistics_round_trip_through_json() -> None:
    stats = task_statistics(mixed_style_demonstrations(5, seed=1))
    assert stats.n_episodes == 5
    assert stats.upper_speed_m_s > stats.median_characteristic_speed_m_s
    assert TaskSpeedStats.from_dict(json.loads(json.dumps(stats.to_dict()))) == stats
    params = VNParams(rate_hz=20.0)
    assert VNParams.from_dict(json.loads(json.dumps(params.to_dict()))) == params


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rate_hz": 0}, "rate_hz must be > 0, got 0"),
        ({"rate_hz": -10.0}, "rate_hz must be > 0, got -10.0"),
        ({"rate_hz": float("nan")}, "rate_hz must be a finite number, got nan"),
        ({"min_slope": 0.0}, r"min_slope must be in \(0, 1\], got 0.0"),
        ({"speedup_min": 1.2}, "speedup_min=1.2"),
        ({"characteristic_percentile": 100}, r"in \(0, 100\), got 100"),
        ({"idle_tail_s": -1.0}, "idle_tail_s must be >= 0, got -1.0"),
        ({"characteristic_weighting": "frames"}, r"one of \('time', 'distance'\), got 'frames'"),
    ],
)
def test_bad_params_are_refused_with_the_bad_value(kwargs: dict, message: str) -> None:
    with pytest.raises(VNInputError, match=message):
        VNParams(**kwargs)


def test_bad_inputs_are_refused_with_a_message() -> None:
    with pytest.raises(VNInputError, match=r"median_characteristic_speed_m_s must be > 0"):
        stats_for(-0.1, 0.2)
    with pytest.raises(VNInputError, match=r"missing \['n_moving_frames'\]"):
        TaskSpeedStats.from_dict(
            {"median_characteristic_speed_m_s": 0.1, "upper_speed_m_s": 0.2, "n_episodes": 3}
        )
    t = np.arange(10) / RATE_SRC_HZ
    with pytest.raises(VNInputError, match=r"ee_pos must have shape \(10, 2, 3\), got \(10, 3\)"):
        select_frames(t, np.zeros((10, 3)), np.zeros((10, 2)), stats_for(M_LOW, M_HIGH))
    with pytest.raises(VNInputError, match="strictly increasing"):
        EpisodeMotion(t_s=t[::-1], ee_pos=np.zeros((10, 2, 3)), gripper=np.zeros((10, 2)))
    still = piecewise_episode([(3.0, 0.0)])
    with pytest.raises(VNInputError, match="at least one episode that moves"):
        task_statistics([still])


def test_benchmark_reports_throughput() -> None:
    result = benchmark_pure_vn(n_episodes=3, seed=0)
    assert set(result) == {"episodes", "episode_seconds", "cpu_seconds", "pure_x_realtime"}
    assert result["episodes"] == 3
    assert result["pure_x_realtime"] > 0
