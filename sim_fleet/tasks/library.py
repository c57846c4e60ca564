"""The task definitions: pick and place, pack items, and a bimanual handover."""

from __future__ import annotations

from functools import cache
from typing import ClassVar

import numpy as np

from sim_fleet.robot import workcell
from sim_fleet.tasks.base import Placement, Scene, Task, rest_height, sample_layout, yaw_quat
from sim_fleet.tasks.scene_batch import SceneBatch


def _columns(scenes: SceneBatch, names: tuple[str, ...]) -> np.ndarray:
    """(len(names),) rows of ``names`` in each frame's object_pos."""
    return _columns_of(scenes.object_names, names)


@cache
def _columns_of(object_names: tuple[str, ...], names: tuple[str, ...]) -> np.ndarray:
    columns = np.array([object_names.index(name) for name in names])
    columns.flags.writeable = False  # shared by every call
    return columns


class PickPlace(Task):
    """Pick one object from the table with the right gripper and drop it into the tote."""

    name = "pick_place"
    title = "Pick and place into the tote"
    instructions = (
        "Pick up the object on the table with the right gripper, carry it over the tote on "
        "your right and release it inside."
    )
    subtasks = ("grasp_object", "lift_object", "place_in_tote")
    nominal_duration_s = 8.0
    arms = ("right",)
    objects: ClassVar[tuple[str, ...]] = ("cube", "cylinder", "small_box", "puck")

    def layout(self, rng: np.random.Generator) -> dict[str, Placement]:
        name = self.objects[int(rng.integers(len(self.objects)))]
        return sample_layout(rng, (name,), (0.42, -0.15), (0.62, 0.05), min_distance_m=0.0)

    def _target(self, scene: Scene) -> str:
        in_play = self.objects_in_play(scene)
        return in_play[0] if in_play else self.objects[0]

    def subtask_conditions(self, scene: Scene) -> np.ndarray:
        name = self._target(scene)
        held = scene.held(name)
        return np.array(
            [
                held,
                held and scene.lifted(name, 0.05),
                scene.inside(name, workcell.TOTE) and not held,
            ]
        )

    def is_success(self, scene: Scene) -> bool:
        name = self._target(scene)
        return scene.inside(name, workcell.TOTE) and not scene.held(name)

    def batch_checks(self, scenes: SceneBatch) -> tuple[np.ndarray, np.ndarray]:
        columns = _columns(scenes, self.objects)
        # The first object in play, else the first object (argmax of none is 0).
        target = columns[np.argmax(scenes.in_play()[:, columns], axis=1)]
        rows = np.arange(len(scenes))
        held = scenes.held()[rows, target]
        placed = scenes.inside(workcell.TOTE)[rows, target] & ~held
        lifted = scenes.lifted(0.05)[rows, target]
        return np.stack([held, held & lifted, placed], axis=1), placed


class PackItems(Task):
    """Pack four items from the table into the packing box with the left gripper."""

    name = "pack_items"
    title = "Pack four items into the box"
    instructions = (
        "Put each of the four items on the table into the open box on your left, one at a "
        "time, with the left gripper. Leave every item inside the box."
    )
    objects: ClassVar[tuple[str, ...]] = ("cube", "cylinder", "small_box", "puck")
    subtasks = tuple(f"pack_{name}" for name in objects)
    nominal_duration_s = 32.0
    arms = ("left",)
    ordered = False

    def layout(self, rng: np.random.Generator) -> dict[str, Placement]:
        return sample_layout(rng, self.objects, (0.40, -0.12), (0.66, 0.12), min_distance_m=0.12)

    def subtask_conditions(self, scene: Scene) -> np.ndarray:
        return np.array(
            [scene.inside(n, workcell.PACKING_BOX) and not scene.held(n) for n in self.objects]
        )

    def is_success(self, scene: Scene) -> bool:
        return bool(np.all(self.subtask_conditions(scene)))

    def batch_checks(self, scenes: SceneBatch) -> tuple[np.ndarray, np.ndarray]:
        columns = _columns(scenes, self.objects)
        placed = scenes.inside(workcell.PACKING_BOX)[:, columns] & ~scenes.held()[:, columns]
        return placed, placed.all(axis=1)


class Handover(Task):
    """Pick the bar with the left gripper, hand it to the right gripper, place it in the tote."""

    name = "handover"
    title = "Hand over and place"
    instructions = (
        "Pick up the standing bar with the left gripper by its top, hold it up in front of "
        "you, take it with the right gripper from the side, release the left gripper, then "
        "put the bar into the tote on your right."
    )
    subtasks = ("pick_with_left", "hand_over", "place_in_tote")
    nominal_duration_s = 16.0
    arms = ("left", "right")
    objects: ClassVar[tuple[str, ...]] = ("bar",)

    def layout(self, rng: np.random.Generator) -> dict[str, Placement]:
        # Clear of the packing box wall at y = 0.19 m even when the bar is turned.
        xy = rng.uniform((0.46, 0.04), (0.58, 0.13))
        yaw = rng.uniform(-0.5, 0.5)
        return {"bar": ((float(xy[0]), float(xy[1]), rest_height("bar")), yaw_quat(yaw))}

    def subtask_conditions(self, scene: Scene) -> np.ndarray:
        left, right = scene.held_by("bar", "left"), scene.held_by("bar", "right")
        return np.array(
            [
                left and scene.lifted("bar", 0.05),
                right and not left,
                scene.inside("bar", workcell.TOTE) and not (left or right),
            ]
        )

    def is_success(self, scene: Scene) -> bool:
        return scene.inside("bar", workcell.TOTE) and not scene.held("bar")

    def batch_checks(self, scenes: SceneBatch) -> tuple[np.ndarray, np.ndarray]:
        bar = scenes.index["bar"]
        left, right = scenes.grasped()[:, bar, 0], scenes.grasped()[:, bar, 1]
        placed = scenes.inside(workcell.TOTE)[:, bar] & ~(left | right)
        lifted = scenes.lifted(0.05)[:, bar]
        return np.stack([left & lifted, right & ~left, placed], axis=1), placed
