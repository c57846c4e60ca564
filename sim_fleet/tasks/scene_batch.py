"""Geometric predicates over the frames of n robots at once, for batched task checks.

`SceneBatch` answers what `sim_fleet.tasks.base.Scene` answers for one frame, for every
object and every robot in a few numpy calls, with the same floating-point operations in
the same order, so a batched check equals the per-robot one bit for bit. Pure: reads only
arrays.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from sim_fleet.frames import ARMS, FrameBatch
from sim_fleet.robot import workcell
from sim_fleet.robot.model import FINGER_TRAVEL_M

__all__ = ["GAP_PER_OPENING_M", "GraspLimits", "SceneBatch", "grasp_limits"]

# An object this far forward of the robot is on the workcell, not parked behind it.
IN_PLAY_MIN_X = 0.1
# A jaw gap in [m] per unit of gripper opening (both fingers travel).
GAP_PER_OPENING_M = 2.0 * FINGER_TRAVEL_M


class GraspLimits:
    """Per-object constants of the grasp test, one entry per row of ``object_pos``.

    Attributes:
        reach_sq_m2: (n_objects,) squared distance in [m²] from the grasp point beyond
            which the object is not in the jaw.
        lowest_gap_m: (n_objects,) jaw gap in [m] a grasp must exceed.
        highest_gap_m: (n_objects,) jaw gap in [m] a grasp must stay below.
        rest_z_m: (n_objects,) centre height in [m] of the object standing on the table.
    """

    __slots__ = ("_lifted_z_m", "highest_gap_m", "lowest_gap_m", "reach_sq_m2", "rest_z_m")

    def __init__(self, object_names: tuple[str, ...]) -> None:
        objects = [workcell.OBJECTS_BY_NAME[name] for name in object_names]
        reach_m = [max(obj.half_size) + 0.015 for obj in objects]
        self.reach_sq_m2 = np.array([r * r for r in reach_m])
        # Pads sink a few mm into round objects (soft 10 ms contacts), so the lower bound
        # is loose; half the width still tells a grasp from an empty closed jaw (gap ~0).
        self.lowest_gap_m = np.array(
            [max(0.5 * obj.grasp_width_m, obj.grasp_width_m - 0.025) for obj in objects]
        )
        self.highest_gap_m = np.array(
            [2.0 * max(obj.half_size[0], obj.half_size[1]) + 0.008 for obj in objects]
        )
        # `sim_fleet.tasks.base.rest_height`, the same sum.
        self.rest_z_m = np.array([workcell.TABLE_TOP_Z + obj.half_height_m for obj in objects])
        self._lifted_z_m: dict[float, np.ndarray] = {}

    def lifted_z_m(self, height_m: float) -> np.ndarray:
        """(n_objects,) centre height in [m] above which an object is lifted by height_m
        (`Scene.lifted`: the resting height plus height_m, the same sum)."""
        limit = self._lifted_z_m.get(height_m)
        if limit is None:
            limit = np.array([z + height_m for z in self.rest_z_m.tolist()])
            self._lifted_z_m[height_m] = limit
        return limit


@cache
def grasp_limits(object_names: tuple[str, ...]) -> GraspLimits:
    """The `GraspLimits` of a world's objects (built once per tuple of names)."""
    return GraspLimits(object_names)


class SceneBatch:
    """Predicates over n frames: row j of every result is robot j of ``frames``.

    Results with an object axis are (n, n_objects), in the order of ``object_names``;
    the per-name accessors are their columns. Each whole-batch result is computed once.

    Args:
        frames: the robots' frames.
        object_names: names of the rows of each frame's object_pos.
        index: object name → row, when the caller keeps one.
    """

    def __init__(
        self,
        frames: FrameBatch,
        object_names: tuple[str, ...],
        index: dict[str, int] | None = None,
    ) -> None:
        self.frames = frames
        self.object_names = object_names
        self.index = {name: i for i, name in enumerate(object_names)} if index is None else index
        self._limits = grasp_limits(object_names)
        self._grasped: np.ndarray | None = None
        self._held: np.ndarray | None = None
        self._inside: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.frames.t_s)

    def pos(self, name: str) -> np.ndarray:
        """(n, 3) positions of object ``name`` in [m]."""
        return self.frames.object_pos[:, self.index[name]]

    def in_play(self) -> np.ndarray:
        """(n, n_objects) bool: the object is out on the workcell rather than parked."""
        return self.frames.object_pos[..., 0] > IN_PLAY_MIN_X  # type: ignore[no-any-return]

    def grasped(self) -> np.ndarray:
        """(n, n_objects, 2) bool: arm a's jaw is closed on the object (`Scene.held_by`).

        The object must sit near the grasp point and the jaw gap must match one of the
        object's horizontal widths.
        """
        if self._grasped is None:
            limits = self._limits
            # (n, n_objects, 2, 3) object centre minus grasp point.
            offset = self.frames.object_pos[:, :, None, :] - self.frames.ee_pos[:, None, :, :]
            # x² + y² + z² summed left to right, as `Scene` sums it.
            sq = offset * offset
            dist_sq = sq[..., 0] + sq[..., 1] + sq[..., 2]
            near = ~(dist_sq > limits.reach_sq_m2[None, :, None])
            gap_m = (GAP_PER_OPENING_M * self.frames.gripper)[:, None, :]
            fits = (limits.lowest_gap_m[None, :, None] < gap_m) & (
                gap_m < limits.highest_gap_m[None, :, None]
            )
            self._grasped = near & fits
        return self._grasped

    def held_by(self, name: str, arm: str) -> np.ndarray:
        """(n,) bool: the arm's jaw is closed on object ``name``."""
        return self.grasped()[:, self.index[name], ARMS.index(arm)]

    def held(self) -> np.ndarray:
        """(n, n_objects) bool: either gripper holds the object."""
        if self._held is None:
            grasped = self.grasped()
            self._held = grasped[..., 0] | grasped[..., 1]
        return self._held

    def lifted(self, height_m: float = 0.03) -> np.ndarray:
        """(n, n_objects) bool: the object is more than height_m above its resting height."""
        limit_z = self._limits.lifted_z_m(height_m)
        return self.frames.object_pos[..., 2] > limit_z  # type: ignore[no-any-return]

    def inside(self, container: workcell.Container) -> np.ndarray:
        """(n, n_objects) bool: the object's centre is inside the container, below its rim."""
        inside = self._inside.get(container.name)
        if inside is None:
            inside = self._inside[container.name] = container.contains(self.frames.object_pos)
        return inside
