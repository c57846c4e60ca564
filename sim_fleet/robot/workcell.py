"""The workcell in front of Sonny: table, tote, packing box and the graspable objects.

Everything here is data plus the MJCF it turns into. Sizes are half-extents in [m], masses in
[kg], positions in the world frame (x forward from the robot, y to its left, z up). Tasks read
these constants to place objects and to decide whether an object is inside a container.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TABLE_TOP_Z = 0.72
TABLE_CENTER_XY = (0.62, 0.0)
TABLE_HALF_XY = (0.34, 0.70)

# Collision bits: static scene (1), graspable objects (2), gripper hand and fingers (4).
# A pair collides when (contype_a & conaffinity_b) or (contype_b & conaffinity_a) is set,
# so the arm links (0/0) never collide and fingers never collide with each other.
SCENE_CONTYPE, SCENE_CONAFFINITY = 1, 0
OBJECT_CONTYPE, OBJECT_CONAFFINITY = 2, 7
GRIPPER_CONTYPE, GRIPPER_CONAFFINITY = 4, 3


@dataclass(frozen=True, slots=True)
class Container:
    """An open container standing on the table.

    Attributes:
        name: geom name prefix.
        center_xy: (2,) centre of the floor in [m].
        inner_half_xy: (2,) inner half-extents in [m].
        wall_height_m: wall height above the table in [m].
        wall_half_thickness_m: half thickness of walls and floor in [m].
    """

    name: str
    center_xy: tuple[float, float]
    inner_half_xy: tuple[float, float]
    wall_height_m: float
    wall_half_thickness_m: float = 0.005

    @property
    def floor_top_z(self) -> float:
        """Height of the container's inner floor in [m]."""
        return TABLE_TOP_Z + 2 * self.wall_half_thickness_m

    @property
    def rim_z(self) -> float:
        """Height of the top of the walls in [m]."""
        return TABLE_TOP_Z + self.wall_height_m

    def contains(self, pos: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Whether points lie inside the container, below its rim.

        Args:
            pos: (..., 3) positions in [m].
            margin_m: shrink the inner footprint by this much in [m].

        Returns:
            (...,) bool.
        """
        dx = np.abs(pos[..., 0] - self.center_xy[0])
        dy = np.abs(pos[..., 1] - self.center_xy[1])
        return (
            (dx <= self.inner_half_xy[0] - margin_m)
            & (dy <= self.inner_half_xy[1] - margin_m)
            & (pos[..., 2] < self.rim_z)
            & (pos[..., 2] > TABLE_TOP_Z - 0.01)
        )


@dataclass(frozen=True, slots=True)
class GraspableObject:
    """A free-floating object the grippers can pick.

    Attributes:
        name: body name.
        shape: "box" or "cylinder".
        half_size: box half-extents (x, y, z) in [m]; cylinder (radius, half height, unused).
        mass_kg: mass in [kg].
        rgba: colour.
    """

    name: str
    shape: str
    half_size: tuple[float, float, float]
    mass_kg: float
    rgba: str

    @property
    def half_height_m(self) -> float:
        """Half of the object's height when standing upright in [m]."""
        return self.half_size[2] if self.shape == "box" else self.half_size[1]

    @property
    def grasp_width_m(self) -> float:
        """Width between the fingers for a grasp across the narrowest horizontal side in [m]."""
        if self.shape == "box":
            return 2 * min(self.half_size[0], self.half_size[1])
        return 2 * self.half_size[0]


TOTE = Container("tote", center_xy=(0.52, -0.34), inner_half_xy=(0.11, 0.11), wall_height_m=0.10)
PACKING_BOX = Container(
    "packing_box", center_xy=(0.52, 0.32), inner_half_xy=(0.12, 0.12), wall_height_m=0.08
)
CONTAINERS = (TOTE, PACKING_BOX)

OBJECTS = (
    GraspableObject("cube", "box", (0.025, 0.025, 0.025), 0.15, "0.85 0.2 0.2 1"),
    GraspableObject("cylinder", "cylinder", (0.025, 0.04, 0.0), 0.2, "0.2 0.6 0.85 1"),
    GraspableObject("small_box", "box", (0.04, 0.02, 0.025), 0.1, "0.9 0.75 0.2 1"),
    GraspableObject("puck", "cylinder", (0.03, 0.02, 0.0), 0.12, "0.3 0.75 0.3 1"),
    GraspableObject("bar", "box", (0.02, 0.02, 0.07), 0.15, "0.6 0.35 0.8 1"),
    GraspableObject("heavy_box", "box", (0.035, 0.035, 0.035), 5.0, "0.35 0.35 0.4 1"),
)
OBJECT_NAMES = tuple(obj.name for obj in OBJECTS)
OBJECTS_BY_NAME = {obj.name: obj for obj in OBJECTS}


def parking_position(index: int) -> tuple[float, float, float]:
    """Where unused object `index` waits, resting on the floor behind the robot, in [m].

    A resting object falls asleep in the physics and then costs nothing to simulate.
    """
    return (-0.8, -0.75 + 0.3 * index, OBJECTS[index].half_height_m)


def _box(name: str, pos: tuple[float, float, float], half: tuple[float, float, float]) -> str:
    p = " ".join(f"{v:.4f}" for v in pos)
    s = " ".join(f"{v:.4f}" for v in half)
    return f'<geom name="{name}" type="box" pos="{p}" size="{s}" class="scene"/>'


def container_mjcf(box: Container) -> str:
    """MJCF geoms of an open container: a floor and four walls, all static."""
    cx, cy = box.center_xy
    ix, iy = box.inner_half_xy
    t = box.wall_half_thickness_m
    wall_half_z = box.wall_height_m / 2
    wall_z = TABLE_TOP_Z + wall_half_z
    return "\n".join(
        [
            _box(f"{box.name}_floor", (cx, cy, TABLE_TOP_Z + t), (ix + 2 * t, iy + 2 * t, t)),
            _box(f"{box.name}_wall_px", (cx + ix + t, cy, wall_z), (t, iy + 2 * t, wall_half_z)),
            _box(f"{box.name}_wall_nx", (cx - ix - t, cy, wall_z), (t, iy + 2 * t, wall_half_z)),
            _box(f"{box.name}_wall_py", (cx, cy + iy + t, wall_z), (ix, t, wall_half_z)),
            _box(f"{box.name}_wall_ny", (cx, cy - iy - t, wall_z), (ix, t, wall_half_z)),
        ]
    )


def object_mjcf(obj: GraspableObject, index: int) -> str:
    """MJCF body of one graspable object with a free joint, parked at its waiting spot."""
    pos = " ".join(f"{v:.4f}" for v in parking_position(index))
    if obj.shape == "box":
        size = " ".join(f"{v:.4f}" for v in obj.half_size)
    else:
        size = f"{obj.half_size[0]:.4f} {obj.half_size[1]:.4f}"
    return (
        f'<body name="{obj.name}" pos="{pos}">'
        f'<freejoint name="{obj.name}"/>'
        f'<geom name="{obj.name}" type="{obj.shape}" size="{size}" mass="{obj.mass_kg}" '
        f'rgba="{obj.rgba}" class="object"/>'
        "</body>"
    )


def workcell_mjcf() -> str:
    """MJCF worldbody content of the table, the containers and every graspable object."""
    tx, ty = TABLE_CENTER_XY
    hx, hy = TABLE_HALF_XY
    table = _box("table", (tx, ty, TABLE_TOP_Z - 0.02), (hx, hy, 0.02))
    legs = "\n".join(
        f'<geom type="box" pos="{tx + sx * (hx - 0.04):.3f} {ty + sy * (hy - 0.04):.3f} '
        f'{(TABLE_TOP_Z - 0.04) / 2:.3f}" size="0.025 0.025 {(TABLE_TOP_Z - 0.04) / 2:.3f}" '
        'class="decor"/>'
        for sx in (-1, 1)
        for sy in (-1, 1)
    )
    containers = "\n".join(container_mjcf(box) for box in CONTAINERS)
    objects = "\n".join(object_mjcf(obj, i) for i, obj in enumerate(OBJECTS))
    return "\n".join([table, legs, containers, objects])
