"""The task registry and seeded layouts."""

from __future__ import annotations

import numpy as np
import pytest

from sim_fleet.robot import workcell
from sim_fleet.tasks import TASKS, UnknownTaskError, get_task, list_tasks


def test_registry_has_the_three_tasks_with_full_descriptions() -> None:
    assert {"pick_place", "pack_items", "handover"} <= set(TASKS)
    for task in list_tasks():
        info = task.describe()
        assert info["title"] and info["instructions"]
        assert len(info["subtasks"]) >= 2
        assert info["nominal_duration_s"] > 0
        assert set(info["arms"]) <= {"left", "right"}
    assert get_task("handover").arms == ("left", "right")
    assert len(get_task("pack_items").subtasks) == len(get_task("pack_items").objects)


def test_unknown_task_error_lists_the_valid_names() -> None:
    with pytest.raises(UnknownTaskError) as caught:
        get_task("juggle")
    message = str(caught.value)
    assert "juggle" in message
    for name in TASKS:
        assert name in message


@pytest.mark.parametrize("name", sorted(TASKS))
def test_layout_is_reproducible_per_seed_and_varies_across_seeds(name: str) -> None:
    task = get_task(name)
    first = task.layout(np.random.default_rng(5))
    assert first == task.layout(np.random.default_rng(5))
    layouts = [task.layout(np.random.default_rng(seed)) for seed in range(8)]
    positions = {tuple(np.round(pos, 4)) for layout in layouts for pos, _ in layout.values()}
    assert len(positions) > 4


@pytest.mark.parametrize("name", sorted(TASKS))
def test_layouts_keep_objects_on_the_table_apart_and_out_of_the_containers(name: str) -> None:
    task = get_task(name)
    for seed in range(20):
        layout = task.layout(np.random.default_rng(seed))
        centers = np.array([pos for pos, _ in layout.values()])
        for box in workcell.CONTAINERS:
            # Clear of the walls by an object's half diagonal.
            assert not box.contains(centers, margin_m=-0.06).any()
        for name_, (pos, _) in layout.items():
            assert pos[2] == pytest.approx(
                workcell.TABLE_TOP_Z + workcell.OBJECTS_BY_NAME[name_].half_height_m
            )
        if len(centers) > 1:
            gaps = np.linalg.norm(centers[:, None, :2] - centers[None, :, :2], axis=-1)
            assert np.min(gaps + np.eye(len(centers))) >= 0.11
