"""Fusion: R = Σ w_k s_k / Σ w_k over the kinds an episode has, against hand-computed cases."""

from __future__ import annotations

import pytest

from backend.rewards.fusion import FusionError, KindScore, check_weights, fuse, kind_scores


def test_kind_scores_average_each_kind_over_its_labelers() -> None:
    scores = kind_scores(
        mcq=[8.0, 6.0], comparison=6.5, comparisons=12, quality=["good", "medium", "bad"]
    )
    assert scores == {
        "mcq": KindScore(7.0, 2),
        "comparison": KindScore(6.5, 12),
        "quality": KindScore(5.0, 3),
    }


def test_weighted_mean_over_the_kinds_present() -> None:
    scores = kind_scores(mcq=[8.0, 6.0], comparison=6.5, quality=["good", "medium", "bad"])
    # (2 · 7 + 1 · 6.5 + 1 · 5) / (2 + 1 + 1) = 25.5 / 4
    assert fuse(scores, {"mcq": 2, "comparison": 1, "quality": 1}).reward == 6.375
    # Unit weights: DF1's (1/n) Σ s_k = (7 + 6.5 + 5) / 3
    assert fuse(scores, {"mcq": 1, "comparison": 1, "quality": 1}).reward == pytest.approx(18.5 / 3)


def test_kinds_without_labels_do_not_count_and_zero_weight_turns_a_kind_off() -> None:
    only_quality = kind_scores(quality=["good", "good", "medium", "bad"])  # 25 / 4
    assert fuse(only_quality, {"mcq": 1, "comparison": 1, "quality": 1}).reward == 6.25
    scores = kind_scores(mcq=[7.0], comparison=6.5, quality=["bad"])
    fused = fuse(scores, {"mcq": 1, "comparison": 1, "quality": 0})
    assert fused.reward == 6.75  # (7 + 6.5) / 2
    assert set(fused.scores) == {"mcq", "comparison", "quality"}  # still reported
    assert fused.weights == {"mcq": 1.0, "comparison": 1.0, "quality": 0.0}


def test_no_reward_without_a_weighted_kind() -> None:
    assert fuse({}, {"mcq": 1}).reward is None
    assert fuse(kind_scores(quality=["good"]), {"mcq": 1, "quality": 0}).reward is None


def test_reward_stays_in_range_for_any_weights() -> None:
    scores = kind_scores(mcq=[10.0, 10.0, 10.0], comparison=10.0, quality=["good"])
    assert fuse(scores, {"mcq": 0.1, "comparison": 0.7, "quality": 0.2}).reward == 10.0
    zero = kind_scores(mcq=[0.0], comparison=0.0, quality=["bad"])
    assert fuse(zero, {"mcq": 3, "comparison": 5, "quality": 1e-6}).reward == 0.0


@pytest.mark.parametrize(
    ("weights", "message"),
    [
        ({"mcq": 1, "thumbs": 1}, "unknown: thumbs"),
        ({"mcq": -1}, "≥ 0"),
        ({"mcq": float("nan")}, "finite"),
        ({"mcq": 0, "quality": 0}, "at least one weight"),
    ],
)
def test_bad_weights_say_what_is_expected(weights: dict[str, float], message: str) -> None:
    with pytest.raises(FusionError, match=message):
        check_weights(weights)


def test_bad_scores_say_what_is_expected() -> None:
    with pytest.raises(FusionError, match=r"\[0, 10\]"):
        kind_scores(mcq=[11.0])
    with pytest.raises(FusionError, match="good, medium, bad; got great"):
        kind_scores(quality=["good", "great"])
    with pytest.raises(FusionError, match="unknown: thumbs"):
        fuse({"thumbs": KindScore(5.0, 1)}, {"mcq": 1})
