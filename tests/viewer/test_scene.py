"""What the viewer draws matches the simulator: forward kinematics, ghost and meshes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from sim_fleet.frames import RobotFrame
from sim_fleet.world import World
from viewer import meshes
from viewer.scene import RobotPoser, StateError, WorkcellGeometry, home_state


@pytest.fixture(scope="module")
def poser() -> RobotPoser:
    return RobotPoser(WorkcellGeometry())


def _state(frame: RobotFrame) -> dict[str, Any]:
    """The fields of the shard's state message the viewer reads."""
    return {
        "qpos": frame.qpos.tolist(),
        "object_pos": frame.object_pos.ravel().tolist(),
        "object_quat": frame.object_quat.ravel().tolist(),
        "target_pos": frame.target_pos.ravel().tolist(),
        "target_quat": frame.target_quat.ravel().tolist(),
        "clamped": frame.clamped.tolist(),
    }


@pytest.fixture(scope="module")
def moved_frame() -> RobotFrame:
    world = World(1)
    world.reset(0, "pick_place", seed=3)
    world.set_pose_target(0, "left", np.array([0.55, 0.25, 0.95]))
    for _ in range(40):
        world.step()
    return world.frame(0)


def test_posing_a_published_state_puts_the_grippers_where_the_shard_measured(
    poser: RobotPoser, moved_frame: RobotFrame
) -> None:
    poses = poser.pose(_state(moved_frame))
    assert np.allclose(poser.grasp_site_pos(), moved_frame.ee_pos, atol=1e-9)
    cube = list(poser.geometry.dynamic["box"].geom_ids).index(poser.geometry.model.geom("cube").id)
    assert np.allclose(poses.positions["box"][cube], moved_frame.object_pos[0], atol=1e-6)
    for quats in poses.quats.values():
        assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-6)


def test_the_ghost_sits_on_the_gripper_at_rest_and_moves_rigidly_with_the_target(
    poser: RobotPoser, moved_frame: RobotFrame
) -> None:
    state = _state(moved_frame)
    state["target_pos"] = moved_frame.ee_pos.ravel().tolist()
    state["target_quat"] = moved_frame.ee_quat.ravel().tolist()
    at_rest = poser.pose(state)
    box = poser.geometry.dynamic["box"]
    model = poser.geometry.model
    palm = model.geom("left_palm").id
    actual = at_rest.positions["box"][list(box.geom_ids).index(palm)]
    assert np.allclose(at_rest.ghost_positions[0], actual, atol=1e-6)

    offset = np.array([0.03, -0.02, 0.05])
    shifted = dict(state, target_pos=(moved_frame.ee_pos + offset).ravel().tolist())
    moved = poser.pose(shifted)
    shift = moved.ghost_positions - at_rest.ghost_positions
    assert np.allclose(shift, np.tile(offset, (6, 1)), atol=1e-6)
    assert np.allclose(moved.ghost_quats, at_rest.ghost_quats, atol=1e-6)


def test_the_home_pose_and_bad_states(poser: RobotPoser) -> None:
    home = poser.pose(home_state(poser))
    assert np.allclose(home.ghost_positions[:, 2], home.ghost_positions[:, 2].mean(), atol=0.08)
    assert home.target_pos[0][1] > 0 > home.target_pos[1][1]  # left arm on +y
    with pytest.raises(StateError, match="joint positions"):
        poser.pose({**home_state(poser), "qpos": [0.0] * 3})
    with pytest.raises(StateError):
        poser.pose({"qpos": []})


@pytest.mark.parametrize(
    ("mesh", "volume"),
    [
        (meshes.unit_box(), 8.0),
        (meshes.unit_cylinder(), 2 * np.pi),
        (meshes.unit_sphere(), 4 / 3 * np.pi),
    ],
    ids=["box", "cylinder", "sphere"],
)
def test_unit_meshes_are_closed_and_face_outwards(mesh: meshes.Mesh, volume: float) -> None:
    tri = mesh.vertices[mesh.faces].astype(float)
    # Divergence theorem: a closed outward-facing surface encloses a positive volume.
    enclosed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    assert enclosed == pytest.approx(volume, rel=0.05)
    assert np.abs(mesh.vertices).max() == pytest.approx(1.0)
