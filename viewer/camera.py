"""The cameras of a 3D view of the workcell, shared by the live viewer and the replay player.

Positions in [m] in the world frame. Pure data: the API reads it for the replay player
without loading the viewer's libraries.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CameraPreset:
    """A camera placement in the world frame, in [m]."""

    label: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]


# The workspace centre: above the middle of the table, between the two containers.
WORKSPACE_CENTER = (0.55, 0.0, 0.8)
CAMERA_PRESETS = (
    # Behind and above the head, high enough that the head and arms hide nothing on the
    # table (tests/viewer/test_view.py casts the rays).
    CameraPreset("Operator", (-0.1, 0.0, 2.25), (0.6, 0.0, 0.72)),
    CameraPreset("Front", (1.85, 0.0, 1.45), (0.35, 0.0, 0.95)),
    CameraPreset("Top", (0.56, 0.0, 2.45), (0.55, 0.0, 0.72)),
    CameraPreset("Left", (0.45, 1.45, 1.3), WORKSPACE_CENTER),
    CameraPreset("Right", (0.45, -1.45, 1.3), WORKSPACE_CENTER),
)
# Orbiting stays between these distances from the look-at point, so the table stays in view.
MIN_ORBIT_M, MAX_ORBIT_M = 0.25, 4.0
