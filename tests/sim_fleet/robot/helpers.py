"""Small drivers that command a World the way a tutor would, for the simulation tests."""

from __future__ import annotations

import numpy as np

from sim_fleet.frames import RobotFrame
from sim_fleet.robot import workcell
from sim_fleet.tasks.expert import grasp_height_offset, open_for, top_down_quat
from sim_fleet.world import World

DOWN = top_down_quat(0.0)
HOME_POS = np.array([[0.40, 0.22, 1.00], [0.40, -0.22, 1.00]])


def drive(
    world: World,
    arm: int,
    pos: np.ndarray,
    gripper: float,
    ticks: int,
    quat: np.ndarray = DOWN,
    robot: int = 0,
) -> RobotFrame:
    """Command one arm to a fixed pose for `ticks` ticks; the other arm stays home."""
    targets = HOME_POS.copy()
    targets[arm] = pos
    quats = np.stack([DOWN, DOWN])
    quats[arm] = quat
    grippers = np.ones(2)
    grippers[arm] = gripper
    for _ in range(ticks):
        world.apply_command(robot, {"pos": targets, "quat": quats, "gripper": grippers})
        world.step()
    return world.frame(robot)


def glide(
    world: World,
    arm: int,
    start: np.ndarray,
    end: np.ndarray,
    gripper: float,
    ticks: int,
    robot: int = 0,
) -> RobotFrame:
    """Move one arm's target along a straight line over `ticks` ticks."""
    frame = world.frame(robot)
    for s in np.linspace(0.0, 1.0, ticks):
        frame = drive(world, arm, start + s * (end - start), gripper, 1, robot=robot)
    return frame


def grasp_and_lift(
    world: World, arm: int, name: str, xy: tuple[float, float], lift_m: float
) -> RobotFrame:
    """Place object `name` upright at xy, grasp it from above and lift it by lift_m [m]."""
    obj = workcell.OBJECTS_BY_NAME[name]
    center = np.array([xy[0], xy[1], workcell.TABLE_TOP_Z + obj.half_height_m])
    world.place_object(0, name, center)
    grasp = center + np.array([0.0, 0.0, grasp_height_offset(name)])
    above = grasp + np.array([0.0, 0.0, 0.12])
    opening = open_for(name)
    drive(world, arm, above, opening, 60)
    glide(world, arm, above, grasp, opening, 40)
    drive(world, arm, grasp, opening, 10)
    drive(world, arm, grasp, 0.0, 25)
    lifted = grasp + np.array([0.0, 0.0, lift_m])
    return glide(world, arm, grasp, lifted, 0.0, 50)
