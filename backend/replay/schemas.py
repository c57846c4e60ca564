"""Replay bodies: the workcell model the browser poses, and the payload's description.

The replay payload itself is binary (``backend.replay.wire``); ``REPLAY_PAYLOAD_DOC`` is
what the OpenAPI document says about it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kit.schemas import ReadSchema

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class ModelJoint(ReadSchema):
    name: str
    type: Literal["hinge", "slide"]
    axis: Vec3 = Field(description="unit axis in the body frame")
    pos: Vec3 = Field(description="anchor in the body frame [m]")
    qpos0: float = Field(description="the joint's reference value [rad or m]")
    qpos_index: int = Field(description="column of the joint in the recorded qpos (joint_names)")


class ModelBody(ReadSchema):
    name: str
    parent: int = Field(description="index of the parent body (the world, 0, is its own)")
    pos: Vec3 = Field(description="position in the parent frame [m]")
    quat: Quat = Field(description="orientation in the parent frame (w, x, y, z)")
    joints: list[ModelJoint] = Field(description="applied in order, MuJoCo's convention")
    object: int | None = Field(
        description="row in the recorded object poses when the body is a free object"
    )


class ModelGeom(ReadSchema):
    name: str
    body: int
    type: Literal["box", "cylinder", "sphere", "capsule"]
    size: Vec3 = Field(description="MuJoCo's size: half-extents; radius, half-length; radius")
    pos: Vec3 = Field(description="position in the body frame [m]")
    quat: Quat = Field(description="orientation in the body frame (w, x, y, z)")
    rgba: tuple[float, float, float, float]


class GhostArm(ReadSchema):
    """The parts of one gripper drawn at the commanded target (palm and finger pads)."""

    site_body: int = Field(description="body of the grasp site")
    site_pos: Vec3 = Field(description="grasp site in its body frame [m]")
    site_quat: Quat = Field(description="grasp site orientation in its body frame")
    geoms: list[int] = Field(description="geoms moved rigidly from the grasp site to the target")


class CameraPresetPublic(ReadSchema):
    label: str
    position: Vec3
    look_at: Vec3


class ReplayModel(ReadSchema):
    """The Sonny workcell as the browser draws it: bodies in tree order (parents first),
    geoms, the objects' bodies, the ghost, camera presets."""

    joint_names: list[str] = Field(description="columns of a recorded qpos")
    object_names: list[str] = Field(description="rows of recorded object poses")
    bodies: list[ModelBody]
    geoms: list[ModelGeom]
    objects: list[int] = Field(description="body index of each object, in object_names order")
    ghost: list[GhostArm] = Field(description="left arm first")
    ghost_margin_m: float = Field(description="added to each ghost half-extent [m]")
    cameras: list[CameraPresetPublic] = Field(description="the first is the default view")
    orbit_m: tuple[float, float] = Field(description="closest and farthest orbit distance [m]")


REPLAY_PAYLOAD_DOC = (
    "The episode's replay, binary and little-endian: b'DFRP', a u32 header length, the "
    "UTF-8 JSON header (episode facts, events, markers, cameras, and `arrays`: each "
    "float32 array's name, shape and byte offset), padding to 8 bytes, then the arrays "
    "(row-major, 8-byte aligned): t_s, qpos, object_pos, object_quat, target_pos, "
    "target_quat, gripper, target_clamped. Sent gzip-encoded when the client accepts it."
)
