"""Loss weights of the objectives, against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workers.train.objectives import (
    ObjectiveError,
    advantages,
    awbc_weights,
    correction_weight_share,
    correction_weights,
    filter_weights,
    progress_bins,
    reward_to_go,
)

# Two episodes of 2 frames each, then one of 3.
STARTS = np.array([0, 2, 4, 7])


def test_reward_to_go_sums_the_rest_of_each_episode() -> None:
    reward = [1, 2, 3, 4, 1, 1, 1]
    assert reward_to_go(reward, STARTS).tolist() == [3, 2, 7, 4, 3, 2, 1]


def test_progress_bins_follow_the_position_in_the_episode() -> None:
    assert progress_bins(STARTS, bins=2).tolist() == [0, 1, 0, 1, 0, 0, 1]


def test_advantage_compares_with_frames_of_the_same_task_and_stage() -> None:
    reward = [1, 2, 3, 4, 1, 1, 1]
    # G = [3, 2, 7, 4, 3, 2, 1]; with 2 bins and one task the groups are
    # bin 0: frames 0, 2, 4, 5 (G 3, 7, 3, 2: mean 3.75); bin 1: frames 1, 3, 6 (2, 4, 1: 7/3).
    a = advantages(reward, STARTS, np.zeros(7), bins=2)
    expected = [3 - 3.75, 2 - 7 / 3, 7 - 3.75, 4 - 7 / 3, 3 - 3.75, 2 - 3.75, 1 - 7 / 3]
    assert a == pytest.approx(expected)
    # Separate tasks get separate baselines: episode 2 alone is its own baseline.
    a_tasks = advantages(reward, STARTS, [0, 0, 0, 0, 1, 1, 1], bins=2)
    assert a_tasks[4:] == pytest.approx([0.5, -0.5, 0.0])


def test_awbc_weights_are_exp_of_the_scaled_advantage_clipped() -> None:
    reward = [1, 2, 3, 4, 1, 1, 1]
    a = advantages(reward, STARTS, np.zeros(7), bins=2)
    w = awbc_weights(reward, STARTS, np.zeros(7), beta=2.0, max_weight=3.0, bins=2)
    expected = np.minimum(np.exp(2.0 * a / a.std()), 3.0)
    assert w == pytest.approx(expected)
    assert w.max() == 3.0 and w[2] == 3.0


def test_awbc_gives_untracked_episodes_weight_one() -> None:
    reward = [1, 2, 3, 4, math.nan, math.nan, math.nan]
    w = awbc_weights(reward, STARTS, np.zeros(7), beta=1.0, max_weight=10.0, bins=2)
    assert w[4:].tolist() == [1.0, 1.0, 1.0]
    # Episodes 0 and 1: G = [3, 2 | 7, 4]; the better one is weighted up at both stages.
    assert w[2] > 1 > w[0] and w[3] > 1 > w[1]
    with pytest.raises(ObjectiveError, match="reward track"):
        awbc_weights([math.nan] * 7, STARTS, np.zeros(7), beta=1.0, max_weight=10.0)


def test_equal_episodes_weigh_the_same() -> None:
    w = awbc_weights([1, 1, 1, 1], [0, 2, 4], np.zeros(4), beta=1.0, max_weight=10.0)
    assert w.tolist() == [1.0, 1.0, 1.0, 1.0]


def test_filter_keeps_episodes_at_or_above_the_threshold() -> None:
    returns = [2.0, 8.0, 5.0]
    assert filter_weights(returns, STARTS, min_return=5.0).tolist() == [0, 0, 1, 1, 1, 1, 1]
    # The median of [2, 5, 8] is 5.
    assert filter_weights(returns, STARTS, quantile=0.5).tolist() == [0, 0, 1, 1, 1, 1, 1]
    with pytest.raises(ObjectiveError, match="no episode has R >= 9"):
        filter_weights(returns, STARTS, min_return=9.0)


def test_correction_weights_follow_who_drove_each_frame() -> None:
    # A demonstration, a supervised episode corrected on its second frame, a policy episode.
    modes = ["teleop", "supervised", "policy"]
    intervention = [False, False, False, True, False, False, False]
    weights = correction_weights(
        modes, STARTS, intervention, intervention_weight=3.0, autonomous_weight=0.5
    )
    assert weights.tolist() == [1, 1, 0.5, 3, 0.5, 0.5, 0.5]
    hg_dagger = correction_weights(
        modes, STARTS, intervention, intervention_weight=1.0, autonomous_weight=0.0
    )
    assert hg_dagger.tolist() == [1, 1, 0, 1, 0, 0, 0]
    # The weights sum to 1 + 1 + 0.5 + 3 + 3 * 0.5 = 7; the correction holds 3 of them.
    assert correction_weight_share(weights, intervention) == pytest.approx(3 / 7)
    assert correction_weight_share(weights, None) == 0.0


def test_correction_weights_of_demonstrations_are_ones() -> None:
    ones = correction_weights(
        ["teleop"] * 3, STARTS, None, intervention_weight=3.0, autonomous_weight=0.0
    )
    assert ones.tolist() == [1.0] * 7


def test_correction_weights_refuse_misaligned_inputs() -> None:
    with pytest.raises(ValueError, match="2 episode modes for 3 episodes"):
        correction_weights(
            ["teleop"] * 2, STARTS, None, intervention_weight=1.0, autonomous_weight=0.0
        )
    with pytest.raises(ValueError, match="3 intervention flags for 7 frames"):
        correction_weights(
            ["teleop"] * 3, STARTS, [True] * 3, intervention_weight=1.0, autonomous_weight=0.0
        )
