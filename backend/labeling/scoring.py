"""MCQ rubric scoring: the weighted share of yes answers, on a 0–10 scale. Pure, no I/O."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

MAX_SCORE = 10.0


def mcq_score(questions: Sequence[Mapping[str, Any]], answers: Mapping[str, bool]) -> float:
    """``10 × Σ weight(yes) / Σ weight`` over the rubric's questions, in [0, 10].

    ``questions`` are the rubric's ``{"key", "weight", …}``; ``answers`` map each key to
    yes (True) or no (False). A key missing from ``answers`` counts as no.

    Raises:
        ValueError: no questions, or a weight that is not positive.
    """
    if not questions:
        raise ValueError("a rubric needs at least one question")
    total = yes = 0.0
    for question in questions:
        weight = float(question["weight"])
        if not weight > 0:
            raise ValueError(f"question {question['key']!r} has weight {weight}; expected > 0")
        total += weight
        if answers.get(str(question["key"])) is True:
            yes += weight
    # min() keeps float rounding from reporting 10.000000000000002.
    return min(MAX_SCORE, MAX_SCORE * yes / total)


def answer_problems(
    keys: Sequence[str], answers: Mapping[str, object]
) -> tuple[list[str], list[str]]:
    """The rubric keys left unanswered and the answered keys the rubric does not have.

    Both lists are sorted; both empty means ``answers`` answers exactly ``keys``.
    """
    wanted = set(keys)
    missing = sorted(wanted - answers.keys())
    unknown = sorted(set(answers) - wanted)
    return missing, unknown
