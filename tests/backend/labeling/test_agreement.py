"""Agreement with gold and between labelers, Krippendorff's α and pace, on hand-computed
cases."""

from __future__ import annotations

import pytest

from backend.labeling import agreement


def test_mcq_agreement_is_the_share_of_shared_questions_answered_alike() -> None:
    mine = {"answers": {"a": True, "b": False, "c": True, "only_mine": True}}
    gold = {"answers": {"a": True, "b": True, "c": True}}
    assert agreement.item_agreement("mcq", mine, gold) == pytest.approx(2 / 3)
    assert agreement.item_agreement("mcq", {"answers": {"x": True}}, gold) is None


def test_quality_and_comparison_agree_only_when_equal() -> None:
    assert agreement.item_agreement("quality", {"quality": "good"}, {"quality": "good"}) == 1
    assert agreement.item_agreement("quality", {"quality": "good"}, {"quality": "bad"}) == 0
    assert agreement.item_agreement("comparison", {"choice": "e1"}, {"choice": "e1"}) == 1
    assert agreement.item_agreement("comparison", {"choice": "e1"}, {"choice": "tie"}) == 0


def test_thumbs_match_one_to_one_with_the_same_direction_within_a_second() -> None:
    def thumbs(*events: tuple[float, bool]) -> dict[str, object]:
        return {"events": [{"t_s": t, "up": up, "note": ""} for t, up in events]}

    # 2.0 s up matches 2.5 s up; 5.0 s down is 4 s from 9.0 s down: F1 = 2·1 / (2 + 2).
    mine, gold = thumbs((2.0, True), (5.0, False)), thumbs((2.5, True), (9.0, False))
    assert agreement.item_agreement("thumbs", mine, gold) == 0.5
    assert agreement.item_agreement("thumbs", thumbs((2.0, False)), thumbs((2.0, True))) == 0
    # One gold event cannot match two of mine.
    two = thumbs((2.0, True), (2.2, True))
    assert agreement.item_agreement("thumbs", two, thumbs((2.1, True))) == pytest.approx(2 / 3)
    assert agreement.item_agreement("thumbs", thumbs(), thumbs()) == 1


def test_markers_match_by_subtask_within_half_a_second() -> None:
    mine = {"markers": [{"index": 0, "t_s": 1.0}, {"index": 1, "t_s": 3.0}]}
    gold = {"markers": [{"index": 0, "t_s": 1.4}, {"index": 1, "t_s": 4.0}]}
    assert agreement.item_agreement("markers", mine, gold) == 0.5
    # The right times under the wrong subtasks match nothing.
    swapped = {"markers": [{"index": 1, "t_s": 1.0}, {"index": 0, "t_s": 3.0}]}
    assert agreement.item_agreement("markers", swapped, mine) == 0


def test_gold_and_peer_agreement_are_means_over_items() -> None:
    pairs = [({"quality": "good"}, {"quality": "good"}), ({"quality": "bad"}, {"quality": "good"})]
    assert agreement.mean_agreement("quality", pairs) == 0.5
    assert agreement.mean_agreement("quality", []) is None
    labels = [
        ("e1", 1, {"quality": "good"}),
        ("e1", 2, {"quality": "good"}),
        ("e1", 3, {"quality": "bad"}),
        ("e2", 1, {"quality": "bad"}),  # nobody else labeled e2
    ]
    assert agreement.peer_agreements("quality", labels) == {1: 0.5, 2: 0.5, 3: 0.0}


def test_nominal_alpha_matches_the_hand_computed_value() -> None:
    # Coincidences: o_aa = 2, o_bb = 2, o_ab = o_ba = 1; n_a = n_b = 3, n = 6.
    # α = 1 − (n − 1) · Σ o_ck / Σ n_c n_k (c ≠ k) = 1 − 5 · 2 / 18 = 4/9.
    units = {"u1": {1: "a", 2: "a"}, "u2": {1: "b", 2: "b"}, "u3": {1: "a", 2: "b"}}
    assert agreement.alpha(units) == pytest.approx(4 / 9)
    # A unit one labeler rated alone adds nothing.
    assert agreement.alpha({**units, "u4": {1: "a"}}) == pytest.approx(4 / 9)
    assert agreement.alpha({"u1": {1: "a", 2: "a"}, "u2": {1: "b", 2: "b"}}) == 1.0


def test_interval_alpha_matches_the_hand_computed_value() -> None:
    # Values 1, 1, 2, 3: D_o = (1 + 1) / 4, D_e = 22 / 12, α = 1 − D_o / D_e = 8/11.
    units = {("e1", 0): {1: 1.0, 2: 1.0}, ("e1", 1): {1: 2.0, 2: 3.0}}
    assert agreement.alpha(units, "interval") == pytest.approx(8 / 11)


def test_alpha_is_none_while_it_is_undefined() -> None:
    assert agreement.alpha({}) is None
    assert agreement.alpha({"u1": {1: "a"}, "u2": {2: "b"}}) is None  # never two labelers
    assert agreement.alpha({"u1": {1: "a", 2: "a"}}) is None  # a single value seen


def test_reliability_units_per_kind() -> None:
    mcq = agreement.reliability_units(
        "mcq",
        [("e1", 1, {"answers": {"a": True, "b": False}}), ("e1", 2, {"answers": {"a": True}})],
    )
    assert mcq == {("e1", "a"): {1: True, 2: True}, ("e1", "b"): {1: False}}
    thumbs = agreement.reliability_units(
        "thumbs",
        [
            ("e1", 1, {"events": [{"t_s": 2.3, "up": True}, {"t_s": 2.9, "up": False}]}),
            ("e1", 2, {"events": []}),
            ("e1", 3, {"events": [{"t_s": 7.5, "up": False}]}),
        ],
    )
    assert thumbs == {
        ("e1", 2): {1: "mixed", 2: "none", 3: "none"},
        ("e1", 7): {1: "none", 2: "none", 3: "down"},
    }
    markers = agreement.reliability_units(
        "markers", [("e1", 1, {"markers": [{"index": 0, "t_s": 1.5}]})]
    )
    assert markers == {("e1", 0): {1: 1.5}}
    with pytest.raises(ValueError, match="unknown label kind"):
        agreement.reliability_units("stars", [("e1", 1, {})])


def test_labels_per_hour_counts_active_time_only() -> None:
    # Three labels a minute apart, a long break, one more a minute later: 4 gaps of 60 s
    # count, the break does not: 60 labels per hour.
    times = [0.0, 60.0, 120.0, 5000.0, 5060.0]
    assert agreement.labels_per_hour(times) == pytest.approx(60.0)
    assert agreement.labels_per_hour([10.0]) is None
    assert agreement.labels_per_hour([0.0, 4000.0]) is None


def test_median_seconds_ignores_labels_without_a_reported_time() -> None:
    assert agreement.median_seconds([10.0, None, 30.0, 20.0]) == 20.0
    assert agreement.median_seconds([None]) is None
