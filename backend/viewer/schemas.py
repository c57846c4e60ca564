"""Viewer bodies."""

from __future__ import annotations

from pydantic import Field

from kit.schemas import ReadSchema
from viewer.tickets import Mode


class ViewerAccess(ReadSchema):
    robot_id: str
    shard: int
    mode: Mode = Field(description="drive: the assigned tutor; watch: a read-only view")
    client_path: str = Field(description="page that serves the 3D view (embed it in an iframe)")
    viewer_online: bool = Field(description="a viewer process serving the robot's shard is up")
