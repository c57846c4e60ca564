"""What the viewer draws of one robot, computed from its published state.

`WorkcellGeometry` reads every geom of the Sonny model once and sorts it into batches of one
primitive each (boxes, cylinders, spheres; a capsule is a cylinder and two spheres), static
(welded to the world: table, containers, torso) or dynamic (arms, grippers, objects).
`RobotPoser` owns an MjModel/MjData and turns a ``state`` message into the world poses of
every dynamic instance with MuJoCo forward kinematics from ``qpos`` and the object poses,
plus the ghost: the gripper moved rigidly from its measured pose to the commanded target,
drawn a little larger than the gripper so that it shows even when the two coincide.

Pure computation: no I/O, no viewer library. Positions are (N, 3) in [m] in the world frame,
orientations (N, 4) unit quaternions (w, x, y, z).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from sim_fleet.frames import ARMS
from sim_fleet.robot import model as sonny
from sim_fleet.robot.ik import quat_conjugate, quat_multiply
from sim_fleet.robot.workcell import OBJECT_NAMES

SHAPES = ("box", "cylinder", "sphere")
# The ghost shows the hand's palm and finger pads: the parts that touch objects.
GHOST_GEOMS = ("palm", "pad_a", "pad_b")
# Added to every half-extent of the ghost's boxes in [m]: a shell around the gripper, so a
# target the gripper has reached stays visible instead of hiding inside the gripper.
GHOST_MARGIN_M = 0.008


@dataclass(frozen=True)
class Batch:
    """Instances of one unit mesh.

    Attributes:
        shape: "box", "cylinder" or "sphere" (see `viewer.meshes`).
        geom_ids: (N,) MuJoCo geom each instance belongs to.
        offsets_m: (N,) signed offset along the geom's z axis in [m] (capsule end caps).
        scales: (N, 3) per-axis scale of the unit mesh in [m].
        colors: (N, 3) uint8 RGB.
    """

    shape: str
    geom_ids: np.ndarray
    offsets_m: np.ndarray
    scales: np.ndarray
    colors: np.ndarray

    def __len__(self) -> int:
        return len(self.geom_ids)

    def poses(
        self, geom_pos: np.ndarray, geom_mat: np.ndarray, geom_quat: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World poses of the instances.

        Args:
            geom_pos: (ngeom, 3) geom positions in [m].
            geom_mat: (ngeom, 3, 3) geom rotation matrices.
            geom_quat: (ngeom, 4) the same rotations as quaternions.

        Returns:
            (N, 3) float32 positions and (N, 4) float32 quaternions.
        """
        ids = self.geom_ids
        pos = geom_pos[ids] + geom_mat[ids, :, 2] * self.offsets_m[:, None]
        return pos.astype(np.float32), geom_quat[ids].astype(np.float32)


@dataclass(frozen=True)
class Poses:
    """One robot's dynamic instances at one instant, keyed like `WorkcellGeometry.dynamic`."""

    positions: dict[str, np.ndarray]
    quats: dict[str, np.ndarray]
    ghost_positions: np.ndarray
    ghost_quats: np.ndarray
    target_pos: np.ndarray
    target_quat: np.ndarray
    clamped: tuple[bool, bool]
    grasp_pos: np.ndarray  # (2, 3) measured grasp sites in [m], left arm first


def _rgb(rgba: np.ndarray) -> np.ndarray:
    return np.clip(np.round(rgba[:3] * 255), 0, 255).astype(np.uint8)


class WorkcellGeometry:
    """Static and dynamic batches of the Sonny model, built once per viewer process.

    Attributes:
        model: the compiled model (shared with `RobotPoser`).
        static: shape → batch of the geoms welded to the world (their poses never change).
        dynamic: shape → batch of the geoms that move (arm links, grippers, objects).
        ghost: the box batch of both grippers' palms and pads, left arm first, each box
            ``GHOST_MARGIN_M`` larger than the geom on every side.
        ghost_arm: (N,) arm index of each ghost instance.
    """

    def __init__(self, model: mujoco.MjModel | None = None) -> None:
        self.model = model if model is not None else sonny.build_model()
        m = self.model
        static: dict[str, list[tuple[int, float, np.ndarray, np.ndarray]]] = {s: [] for s in SHAPES}
        dynamic: dict[str, list[tuple[int, float, np.ndarray, np.ndarray]]] = {
            s: [] for s in SHAPES
        }
        for g in range(m.ngeom):
            kind = mujoco.mjtGeom(m.geom_type[g])
            size, color = m.geom_size[g], _rgb(m.geom_rgba[g])
            target = static if m.body_weldid[m.geom_bodyid[g]] == 0 else dynamic
            if kind == mujoco.mjtGeom.mjGEOM_BOX:
                target["box"].append((g, 0.0, size.copy(), color))
            elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
                target["cylinder"].append((g, 0.0, np.array([size[0], size[0], size[1]]), color))
            elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                radius, half = size[0], size[1]
                target["cylinder"].append((g, 0.0, np.array([radius, radius, half]), color))
                for end in (half, -half):
                    target["sphere"].append((g, end, np.full(3, radius), color))
            elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                target["sphere"].append((g, 0.0, np.full(3, size[0]), color))
            # Planes (the floor) are drawn as the viewer's grid.
        self.static = {s: _batch(s, rows) for s, rows in static.items() if rows}
        self.dynamic = {s: _batch(s, rows) for s, rows in dynamic.items() if rows}
        ghost_ids = [m.geom(f"{arm}_{name}").id for arm in ARMS for name in GHOST_GEOMS]
        self.ghost = _batch(
            "box",
            [
                (g, 0.0, m.geom_size[g] + GHOST_MARGIN_M, np.array([90, 200, 255], np.uint8))
                for g in ghost_ids
            ],
        )
        self.ghost_arm = np.repeat(np.arange(len(ARMS)), len(GHOST_GEOMS))


def _batch(shape: str, rows: list[tuple[int, float, np.ndarray, np.ndarray]]) -> Batch:
    return Batch(
        shape=shape,
        geom_ids=np.array([r[0] for r in rows], dtype=np.int64),
        offsets_m=np.array([r[1] for r in rows], dtype=np.float64),
        scales=np.array([r[2] for r in rows], dtype=np.float32),
        colors=np.array([r[3] for r in rows], dtype=np.uint8),
    )


class StateError(ValueError):
    """A state message without the fields (or shapes) the viewer needs."""


class RobotPoser:
    """Forward kinematics of published states; one per thread (it owns an MjData)."""

    def __init__(self, geometry: WorkcellGeometry) -> None:
        self.geometry = geometry
        m = geometry.model
        self.data = mujoco.MjData(m)
        self.n_robot_q = len(sonny.joint_names())
        obj_adr = [m.jnt_qposadr[m.joint(name).id] for name in OBJECT_NAMES]
        self.object_qadr = np.array(obj_adr, dtype=np.int64)
        self.site_ids = np.array([m.site(f"{arm}_grasp").id for arm in ARMS], dtype=np.int64)
        mujoco.mj_kinematics(m, self.data)

    def _geom_frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Geom positions, rotation matrices and quaternions of the last kinematics pass."""
        m, d = self.geometry.model, self.data
        # MjData has no geom quaternions: compose each body's with the geom's offset.
        quat = quat_multiply(d.xquat[m.geom_bodyid], m.geom_quat)
        return d.geom_xpos, d.geom_xmat.reshape(-1, 3, 3), quat

    def static_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World poses of the static batches (state-independent)."""
        frames = self._geom_frames()
        return {s: b.poses(*frames) for s, b in self.geometry.static.items()}

    def pose(self, state: Mapping[str, Any]) -> Poses:
        """Poses of every dynamic instance and of the ghost for one ``state`` message.

        Raises:
            StateError: a field is missing or has the wrong length.
        """
        try:
            qpos = np.asarray(state["qpos"], dtype=float)
            object_pos = np.asarray(state["object_pos"], dtype=float).reshape(-1, 3)
            object_quat = np.asarray(state["object_quat"], dtype=float).reshape(-1, 4)
            target_pos = np.asarray(state["target_pos"], dtype=float).reshape(2, 3)
            target_quat = np.asarray(state["target_quat"], dtype=float).reshape(2, 4)
            clamped = [bool(c) for c in state.get("clamped") or (False, False)]
        except (KeyError, TypeError, ValueError) as exc:
            raise StateError(f"state message: {exc}") from exc
        if qpos.shape != (self.n_robot_q,) or len(object_pos) != len(self.object_qadr):
            raise StateError(
                f"state message: expected {self.n_robot_q} joint positions and "
                f"{len(self.object_qadr)} objects, got {qpos.shape[0]} and {len(object_pos)}"
            )
        m, d = self.geometry.model, self.data
        d.qpos[: self.n_robot_q] = qpos
        for k, adr in enumerate(self.object_qadr):
            d.qpos[adr : adr + 3] = object_pos[k]
            d.qpos[adr + 3 : adr + 7] = object_quat[k]
        # Frames of bodies, geoms and sites are all a drawing needs: no dynamics.
        mujoco.mj_kinematics(m, d)
        frames = self._geom_frames()
        positions, quats = {}, {}
        for shape, batch in self.geometry.dynamic.items():
            positions[shape], quats[shape] = batch.poses(*frames)
        ghost_pos, ghost_quat = self._ghost(*frames, target_pos, target_quat)
        return Poses(
            positions=positions,
            quats=quats,
            ghost_positions=ghost_pos,
            ghost_quats=ghost_quat,
            target_pos=target_pos,
            target_quat=target_quat,
            clamped=(clamped[0], clamped[1]) if len(clamped) == 2 else (False, False),
            grasp_pos=self.grasp_site_pos(),
        )

    def _ghost(
        self,
        pos: np.ndarray,
        mat: np.ndarray,
        quat: np.ndarray,
        target_pos: np.ndarray,
        target_quat: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each gripper moved rigidly so that its grasp site sits on the commanded target."""
        m, d = self.geometry.model, self.data
        ghost, arm = self.geometry.ghost, self.geometry.ghost_arm
        target_quat = target_quat / np.linalg.norm(target_quat, axis=-1, keepdims=True)
        site_pos = d.site_xpos[self.site_ids]
        site_quat = quat_multiply(d.xquat[m.site_bodyid[self.site_ids]], m.site_quat[self.site_ids])
        # T_ghost = T_target · T_site⁻¹ · T_geom, per arm.
        move = quat_multiply(target_quat, quat_conjugate(site_quat))
        move_mat = np.stack([_quat_to_mat(q) for q in move])
        ids = ghost.geom_ids
        offset = pos[ids] - site_pos[arm]
        out_pos = np.einsum("nij,nj->ni", move_mat[arm], offset) + target_pos[arm]
        out_quat = quat_multiply(move[arm], quat[ids])
        return out_pos.astype(np.float32), out_quat.astype(np.float32)

    def grasp_site_pos(self) -> np.ndarray:
        """(2, 3) grasp-site positions of the last posed state in [m]."""
        return np.array(self.data.site_xpos[self.site_ids])


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.ascontiguousarray(quat, dtype=float))
    return out.reshape(3, 3)


def home_state(poser: RobotPoser) -> dict[str, Any]:
    """A ``state`` message of the robot at its home pose, objects parked, targets on the grasp
    sites: what a view shows before the robot's first state arrives."""
    from sim_fleet.robot.workcell import parking_position

    names = sonny.joint_names()
    qpos = np.zeros(len(names))
    home = sonny.home_arm_qpos()
    for a, arm in enumerate(ARMS):
        for j, joint in enumerate(sonny.ARM_JOINTS):
            qpos[names.index(f"{arm}_{joint}")] = home[a, j]
        for finger in sonny.FINGER_JOINTS:
            qpos[names.index(f"{arm}_{finger}")] = sonny.FINGER_TRAVEL_M
    state: dict[str, Any] = {
        "qpos": qpos.tolist(),
        "object_pos": [list(parking_position(i)) for i in range(len(OBJECT_NAMES))],
        "object_quat": [[1.0, 0.0, 0.0, 0.0]] * len(OBJECT_NAMES),
        "target_pos": [[0.0, 0.0, 0.0]] * 2,
        "target_quat": [[1.0, 0.0, 0.0, 0.0]] * 2,
    }
    poser.pose(state)
    m, d = poser.geometry.model, poser.data
    sites = poser.site_ids
    state["target_pos"] = d.site_xpos[sites].tolist()
    state["target_quat"] = quat_multiply(d.xquat[m.site_bodyid[sites]], m.site_quat[sites]).tolist()
    return state
