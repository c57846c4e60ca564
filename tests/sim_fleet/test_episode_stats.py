"""Summary stats on hand-built trajectories whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from sim_fleet.episode_stats import summarize_motion

RATE_HZ = 50.0


def straight_line(
    duration_s: float, speed_m_s: float, both_arms: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Left arm (and optionally the right) moves along +x at a constant speed."""
    t = np.arange(round(duration_s * RATE_HZ) + 1) / RATE_HZ
    ee = np.zeros((t.size, 2, 3))
    ee[:, 0, 0] = speed_m_s * t
    ee[:, 1, 1] = -0.3
    if both_arms:
        ee[:, 1, 0] = speed_m_s * t
    return t, ee


def test_straight_line_at_known_speed() -> None:
    t, ee = straight_line(2.0, 0.2)

    stats = summarize_motion(t, ee)

    assert stats.duration_s == pytest.approx(2.0)
    assert stats.path_length_m == pytest.approx(0.4)
    assert stats.mean_ee_speed_m_s == pytest.approx(0.2)
    assert stats.p95_ee_speed_m_s == pytest.approx(0.2)
    assert stats.idle_fraction == 0.0


def test_path_length_sums_both_arms_and_speed_is_the_combined_6d_speed() -> None:
    t, ee = straight_line(1.0, 0.3, both_arms=True)

    stats = summarize_motion(t, ee)

    assert stats.path_length_m == pytest.approx(0.6)
    assert stats.mean_ee_speed_m_s == pytest.approx(0.3 * np.sqrt(2))


def test_idle_segment_counts_toward_idle_fraction() -> None:
    # 1 s moving at 0.1 m/s, then 3 s holding still.
    t = np.arange(201) / RATE_HZ
    ee = np.zeros((t.size, 2, 3))
    ee[:, 0, 0] = 0.1 * np.minimum(t, 1.0)

    stats = summarize_motion(t, ee, gripper=np.ones((t.size, 2)))

    assert stats.duration_s == pytest.approx(4.0)
    assert stats.idle_fraction == pytest.approx(0.75)
    assert stats.path_length_m == pytest.approx(0.1)
    assert stats.mean_ee_speed_m_s == pytest.approx(0.1 / 4.0)
    assert stats.p95_ee_speed_m_s == pytest.approx(0.1)


def test_a_closing_gripper_is_not_idle() -> None:
    t = np.arange(101) / RATE_HZ  # 2 s, arms still
    ee = np.zeros((t.size, 2, 3))
    gripper = np.ones((t.size, 2))
    gripper[:, 1] = np.clip(1.5 - t, 0.0, 1.0)  # closes from 0.5 s to 1.5 s at 1 /s

    stats = summarize_motion(t, ee, gripper=gripper)

    assert stats.idle_fraction == pytest.approx(0.5)
    assert summarize_motion(t, ee).idle_fraction == pytest.approx(1.0)


def test_jitter_below_the_threshold_is_idle() -> None:
    t = np.arange(51) / RATE_HZ
    ee = np.random.default_rng(0).normal(scale=1e-5, size=(t.size, 2, 3))  # ~1 mm/s noise

    assert summarize_motion(t, ee).idle_fraction == pytest.approx(1.0)


def test_too_short_episodes_summarize_to_zeros() -> None:
    stats = summarize_motion(np.array([0.0]), np.zeros((1, 2, 3)))
    assert stats.as_dict() == {
        "duration_s": 0.0,
        "path_length_m": 0.0,
        "mean_ee_speed_m_s": 0.0,
        "p95_ee_speed_m_s": 0.0,
        "idle_fraction": 0.0,
    }


def test_mismatched_shapes_are_refused_with_the_expected_shape() -> None:
    with pytest.raises(ValueError, match=r"\(T, 2, 3\)"):
        summarize_motion(np.arange(5.0), np.zeros((5, 3)))
