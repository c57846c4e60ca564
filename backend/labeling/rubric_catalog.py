"""The first rubric version of each built-in task: weighted yes/no questions per subtask
(indices into the task's ``subtasks``, see ``sim_fleet/tasks/library.py``) and about the
whole episode (``subtask`` None). Yes is always the good answer, so the score is the
weighted share of yes. Seeded once; admins write later versions over the API.
"""

from __future__ import annotations

import re
from typing import Any


def _q(key: str, text: str, weight: float, subtask: int | None) -> dict[str, Any]:
    return {"key": key, "text": text, "weight": weight, "subtask": subtask}


def _overall(*extra: dict[str, Any]) -> list[dict[str, Any]]:
    return [
        *extra,
        _q("no_drops", "Was nothing dropped outside its target?", 1.0, None),
        _q(
            "no_collisions",
            "Did the arms avoid hitting the table, the containers and each other?",
            1.0,
            None,
        ),
        _q(
            "efficient_path",
            "Was the motion direct, without needless detours, hesitation or long pauses?",
            0.5,
            None,
        ),
    ]


# subtasks: grasp_object, lift_object, place_in_tote
PICK_PLACE = [
    _q("grasp_first_try", "Was the object grasped on the first attempt?", 1.0, 0),
    _q("grasp_secure", "Was the object held firmly, without slipping in the gripper?", 1.0, 0),
    _q(
        "approach_clean",
        "Did the gripper reach the object without pushing or knocking it?",
        0.5,
        0,
    ),
    _q("lifted_clear", "Was the object lifted clear of the table before moving away?", 1.0, 1),
    _q("carried_steadily", "Was the object carried steadily to the tote?", 0.5, 1),
    _q("in_tote", "Did the object end up inside the tote?", 2.0, 2),
    _q(
        "released_low",
        "Was the object released low over the tote rather than dropped from height?",
        0.5,
        2,
    ),
    *_overall(),
]

# subtasks: pack_cube, pack_cylinder, pack_small_box, pack_puck (in any order)
PACK_ITEMS = [
    question
    for index, (item, label) in enumerate(
        (("cube", "cube"), ("cylinder", "cylinder"), ("small_box", "small box"), ("puck", "puck"))
    )
    for question in (
        _q(f"{item}_in_box", f"Did the {label} end up inside the box?", 1.0, index),
        _q(
            f"{item}_clean_pick",
            f"Was the {label} picked up on the first attempt and set down, not dropped?",
            0.5,
            index,
        ),
    )
] + _overall(
    _q("all_packed", "Were all four items inside the box at the end?", 2.0, None),
    _q(
        "one_at_a_time",
        "Was each item carried on its own, without pushing the others around?",
        0.5,
        None,
    ),
)

# subtasks: pick_with_left, hand_over, place_in_tote
HANDOVER = [
    _q("left_grasp_top", "Did the left gripper take the bar near its top?", 0.5, 0),
    _q(
        "left_grasp_first_try",
        "Was the bar grasped on the first attempt, without knocking it over?",
        1.0,
        0,
    ),
    _q("bar_lifted", "Was the bar lifted clear of the table and held up in front?", 1.0, 0),
    _q(
        "right_takes_side",
        "Did the right gripper take the bar from the side while the left still held it?",
        1.0,
        1,
    ),
    _q("passed_cleanly", "Was the bar passed over without a drop or a fumble?", 1.0, 1),
    _q(
        "left_let_go_after",
        "Did the left gripper let go only once the right one held the bar?",
        0.5,
        1,
    ),
    _q("in_tote", "Did the bar end up inside the tote?", 2.0, 2),
    _q(
        "released_low",
        "Was the bar released low over the tote rather than dropped from height?",
        0.5,
        2,
    ),
    *_overall(),
]

SEED_RUBRICS: dict[str, list[dict[str, Any]]] = {
    "pick_place": PICK_PLACE,
    "pack_items": PACK_ITEMS,
    "handover": HANDOVER,
}


def generic_questions(subtasks: list[str]) -> list[dict[str, Any]]:
    """For a task without hand-written questions: was each subtask completed, plus the
    overall ones."""
    done = []
    for index, name in enumerate(subtasks):
        slug = re.sub(r"[^a-z0-9_]+", "_", name.lower()).strip("_")[:40]
        key = f"{slug}_done" if slug[:1].isalpha() else f"subtask_{index}_done"
        done.append(_q(key, f"Was '{name.replace('_', ' ')}' completed?", 1.0, index))
    return [*done, *_overall()]


def seed_questions(task: str, subtasks: list[str]) -> list[dict[str, Any]]:
    return SEED_RUBRICS.get(task) or generic_questions(subtasks)
