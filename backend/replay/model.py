"""The Sonny workcell for the browser: the kinematic tree and geoms of the fleet's MjModel.

The browser's player (``webui/js/replay/kinematics.js``) computes forward kinematics from a
recorded ``qpos`` over this tree exactly as MuJoCo's ``mj_kinematics`` does: each body is
placed at ``pos``/``quat`` in its parent's frame, then its joints are applied in order (a
slide moves the body along its axis by ``qpos - qpos0``; a hinge rotates it about its axis
through the joint's anchor by ``qpos - qpos0``); a free object's body takes its recorded
pose. A geom's world pose is its body's composed with the geom's ``pos``/``quat``. Pure:
no I/O.
"""

from __future__ import annotations

import hashlib
from functools import cache

import mujoco
import numpy as np

from backend.replay.schemas import (
    CameraPresetPublic,
    GhostArm,
    ModelBody,
    ModelGeom,
    ModelJoint,
    Quat,
    ReplayModel,
    Vec3,
)
from sim_fleet.frames import ARMS
from sim_fleet.robot import model as sonny
from sim_fleet.robot.workcell import OBJECT_NAMES
from viewer.camera import CAMERA_PRESETS, MAX_ORBIT_M, MIN_ORBIT_M
from viewer.scene import GHOST_GEOMS, GHOST_MARGIN_M

_GEOM_TYPES = {
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
}
_JOINT_TYPES = {mujoco.mjtJoint.mjJNT_HINGE: "hinge", mujoco.mjtJoint.mjJNT_SLIDE: "slide"}


def _v3(values: np.ndarray) -> Vec3:
    return (float(values[0]), float(values[1]), float(values[2]))


def _q(values: np.ndarray) -> Quat:
    return (float(values[0]), float(values[1]), float(values[2]), float(values[3]))


def workcell_model(m: mujoco.MjModel) -> ReplayModel:
    """The browser's model of ``m`` (Sonny in its workcell; planes are left to the page's
    floor grid).

    Raises:
        ValueError: if ``m`` has a joint that is neither a robot joint in
            ``sonny.joint_names()`` nor an object's free joint, or a ball joint.
    """
    names = sonny.joint_names()
    objects = {m.body(name).id: k for k, name in enumerate(OBJECT_NAMES)}
    bodies = []
    for b in range(m.nbody):
        joints = []
        for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
            kind = mujoco.mjtJoint(m.jnt_type[j])
            if kind == mujoco.mjtJoint.mjJNT_FREE and b in objects:
                continue
            name = m.joint(j).name
            if kind not in _JOINT_TYPES or name not in names:
                raise ValueError(f"joint {name!r} ({kind.name}) is not a robot hinge or slide")
            joints.append(
                ModelJoint(
                    name=name,
                    type=_JOINT_TYPES[kind],  # type: ignore[arg-type]
                    axis=_v3(m.jnt_axis[j]),
                    pos=_v3(m.jnt_pos[j]),
                    qpos0=float(m.qpos0[m.jnt_qposadr[j]]),
                    qpos_index=names.index(name),
                )
            )
        bodies.append(
            ModelBody(
                name=m.body(b).name,
                parent=int(m.body_parentid[b]),
                pos=_v3(m.body_pos[b]),
                quat=_q(m.body_quat[b]),
                joints=joints,
                object=objects.get(b),
            )
        )
    geoms = [
        ModelGeom(
            name=m.geom(g).name or f"geom{g}",
            body=int(m.geom_bodyid[g]),
            type=_GEOM_TYPES[mujoco.mjtGeom(m.geom_type[g])],  # type: ignore[arg-type]
            size=_v3(m.geom_size[g]),
            pos=_v3(m.geom_pos[g]),
            quat=_q(m.geom_quat[g]),
            rgba=_q(m.geom_rgba[g]),
        )
        for g in range(m.ngeom)
        if mujoco.mjtGeom(m.geom_type[g]) in _GEOM_TYPES
    ]
    index = {geom.name: k for k, geom in enumerate(geoms)}
    ghost = []
    for arm in ARMS:
        site = m.site(f"{arm}_grasp").id
        ghost.append(
            GhostArm(
                site_body=int(m.site_bodyid[site]),
                site_pos=_v3(m.site_pos[site]),
                site_quat=_q(m.site_quat[site]),
                geoms=[index[f"{arm}_{part}"] for part in GHOST_GEOMS],
            )
        )
    return ReplayModel(
        joint_names=list(names),
        object_names=list(OBJECT_NAMES),
        bodies=bodies,
        geoms=geoms,
        objects=[m.body(name).id for name in OBJECT_NAMES],
        ghost=ghost,
        ghost_margin_m=GHOST_MARGIN_M,
        cameras=[
            CameraPresetPublic(label=p.label, position=p.position, look_at=p.look_at)
            for p in CAMERA_PRESETS
        ],
        orbit_m=(MIN_ORBIT_M, MAX_ORBIT_M),
    )


@cache
def fleet_model_json() -> bytes:
    """The JSON of ``workcell_model`` for the fleet's model, built once per process."""
    return workcell_model(sonny.build_model()).model_dump_json().encode()


@cache
def fleet_model_etag() -> str:
    """The ETag of ``fleet_model_json``: a digest of its bytes."""
    return f'"{hashlib.sha256(fleet_model_json()).hexdigest()[:16]}"'
