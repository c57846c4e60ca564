"""The view's choices checked against the model: what the default camera can see, and the
ghost's line between each gripper and its target."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim_fleet.tasks.registry import get_task, list_tasks
from sim_fleet.world import World
from viewer.camera import CAMERA_PRESETS
from viewer.scene import RobotPoser, WorkcellGeometry, home_state
from viewer.view import GHOST_LINE_MIN_M, ghost_lines

OPERATOR = CAMERA_PRESETS[0]
VIEWER_FOV_DEG = 75.0  # viser's default vertical field of view


def _top_points(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> list[np.ndarray]:
    """(3,) points spread over the top of an object in [m]: what a camera above must see."""
    centre, rot, size = (
        data.geom_xpos[geom],
        data.geom_xmat[geom].reshape(3, 3),
        model.geom_size[geom],
    )
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX:
        half_x, half_y, half_z = size
    else:  # cylinder: stay inside the circle
        half_x = half_y = 0.7 * size[0]
        half_z = size[1]
    return [
        centre + rot @ np.array([x * half_x, y * half_y, 0.95 * half_z])
        for x in (-0.8, 0.0, 0.8)
        for y in (-0.8, 0.0, 0.8)
    ]


def test_the_operator_camera_sees_every_object_any_task_lays_out() -> None:
    world = World(1)
    model = world.model
    camera = np.array(OPERATOR.position)
    axis = np.array(OPERATOR.look_at) - camera
    axis /= np.linalg.norm(axis)
    hidden = []
    for task in list_tasks():
        for seed in range(30):
            world.reset(0, task.name, seed)
            data = world.data(0)
            for name in get_task(task.name).layout(np.random.default_rng(seed)):
                geom = model.geom(name).id
                for point in _top_points(model, data, geom):
                    ray = (point - camera) / np.linalg.norm(point - camera)
                    hit = np.array([-1], dtype=np.int32)
                    mujoco.mj_ray(model, data, camera, ray, None, 1, -1, hit)
                    if hit[0] != geom:
                        hidden.append((task.name, seed, name, model.geom(hit[0]).name))
                        break
                angle = np.degrees(np.arccos(np.dot(axis, ray)))
                assert angle < VIEWER_FOV_DEG / 2, f"{name} ({task.name}, {seed}) is off screen"
    assert hidden == [], f"{len(hidden)} objects hidden, e.g. (task, seed, object, by) {hidden[:3]}"


@pytest.fixture(scope="module")
def poser() -> RobotPoser:
    return RobotPoser(WorkcellGeometry())


def test_the_ghost_line_joins_a_gripper_to_its_target_only_when_they_part(
    poser: RobotPoser,
) -> None:
    state = home_state(poser)
    at_rest = ghost_lines(poser.pose(state))
    assert not np.any(at_rest[:, 0] != at_rest[:, 1]), "no line while the targets are reached"

    moved = [list(state["target_pos"][0]), list(state["target_pos"][1])]
    moved[1][2] += 0.05
    lines = ghost_lines(poser.pose({**state, "target_pos": moved}))
    assert np.allclose(lines[1, 0], poser.grasp_site_pos()[1], atol=1e-6)
    assert np.allclose(lines[1, 1], moved[1], atol=1e-6)
    assert np.array_equal(lines[0, 0], lines[0, 1]), "the left arm stayed on its target"

    moved[1][2] = state["target_pos"][1][2] + GHOST_LINE_MIN_M / 2
    near = ghost_lines(poser.pose({**state, "target_pos": moved}))
    assert np.array_equal(near[1, 0], near[1, 1]), "the shell shows a target this close"


def test_the_ghost_is_a_shell_around_the_palm_and_pads(poser: RobotPoser) -> None:
    geometry = poser.geometry
    sizes = geometry.model.geom_size[geometry.ghost.geom_ids]
    assert np.all(geometry.ghost.scales > sizes + 0.005)
