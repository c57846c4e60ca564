"""The MCQ score is the weighted share of yes answers on a 0–10 scale."""

from __future__ import annotations

import pytest

from backend.labeling.scoring import answer_problems, mcq_score

QUESTIONS = [
    {"key": "grasp", "weight": 2.0},
    {"key": "lift", "weight": 1.0},
    {"key": "place", "weight": 1.0},
]


def test_all_yes_is_ten_all_no_is_zero() -> None:
    assert mcq_score(QUESTIONS, {"grasp": True, "lift": True, "place": True}) == 10.0
    assert mcq_score(QUESTIONS, {"grasp": False, "lift": False, "place": False}) == 0.0


def test_weights_decide_how_much_each_yes_counts() -> None:
    assert mcq_score(QUESTIONS, {"grasp": True, "lift": False, "place": False}) == 5.0
    assert mcq_score(QUESTIONS, {"grasp": False, "lift": True, "place": True}) == 5.0
    assert mcq_score(QUESTIONS, {"grasp": True, "lift": True, "place": False}) == 7.5


def test_the_score_never_leaves_zero_to_ten_through_rounding() -> None:
    thirds = [{"key": k, "weight": 0.1} for k in "abc"]
    assert mcq_score(thirds, dict.fromkeys("abc", True)) <= 10.0


def test_a_rubric_without_questions_or_with_a_zero_weight_is_refused() -> None:
    with pytest.raises(ValueError, match="at least one question"):
        mcq_score([], {})
    with pytest.raises(ValueError, match="expected > 0"):
        mcq_score([{"key": "a", "weight": 0.0}], {"a": True})


def test_answer_problems_lists_missing_and_unknown_keys() -> None:
    assert answer_problems(["a", "b"], {"a": True, "b": False}) == ([], [])
    assert answer_problems(["a", "b", "c"], {"a": True, "z": True}) == (["b", "c"], ["z"])
