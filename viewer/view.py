"""One browser's 3D view of one robot: viser scene nodes scoped to that client.

The workcell's static parts are shared scene nodes (`add_workcell`); each client gets its own
dynamic batches (arms, grippers, objects), the translucent ghost of the commanded gripper
targets (a shell around each gripper, with a line from the gripper to its target when the two
part), camera presets and, for the driving tutor, one transform gizmo per gripper. A gizmo
sits on its arm's target; dragging it reports the pose to ``on_target`` (which relays it to the
tutor's page, the one place commands are sent from) and the gizmo stops following the target
until the drag ends.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Coroutine
from typing import Any

import numpy as np
import viser
from viser._messages import SceneNodeUpdateMessage

from sim_fleet.frames import ARMS
from viewer import meshes
from viewer.camera import CAMERA_PRESETS, MAX_ORBIT_M, MIN_ORBIT_M, CameraPreset
from viewer.scene import Poses, RobotPoser, WorkcellGeometry
from viewer.tickets import Ticket

# Light blue, far from the dark grippers; orange where the target was clamped.
GHOST_COLOR = (90, 200, 255)
GHOST_CLAMPED_COLOR = (255, 140, 40)
GHOST_OPACITY = 0.45
# A gripper this far from its target in [m] gets a line to it (closer, the shell shows it).
GHOST_LINE_MIN_M = 0.01
GHOST_LINE_PX = 3.0
# Re-send the line only when an end moved this much in [m].
GHOST_LINE_RESEND_M = 0.002
# Re-place an idle gizmo only when the target moved this much: fewer messages per frame.
GIZMO_FOLLOW_M = 0.001
GIZMO_FOLLOW_DOT = 0.99999

TargetCallback = Callable[[Ticket, int, str, np.ndarray, np.ndarray], Awaitable[None]]


_SHAPE_MESH = {
    "box": meshes.unit_box(),
    "cylinder": meshes.unit_cylinder(),
    "sphere": meshes.unit_sphere(),
}


def add_workcell(server: viser.ViserServer, poser: RobotPoser) -> None:
    """Shared scene nodes every view shows: floor grid, lights, table, containers, torso."""
    scene = server.scene
    scene.set_up_direction("+z")
    scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.25, section_size=1.0)
    for shape, (pos, quat) in poser.static_poses().items():
        batch = poser.geometry.static[shape]
        mesh = _SHAPE_MESH[shape]
        scene.add_batched_meshes_simple(
            f"/workcell/{shape}",
            mesh.vertices,
            mesh.faces,
            batched_wxyzs=quat,
            batched_positions=pos,
            batched_scales=batch.scales,
            batched_colors=batch.colors,
            lod="off",
            flat_shading=shape == "box",
        )
    first = CAMERA_PRESETS[0]
    server.initial_camera.position = first.position
    server.initial_camera.look_at = first.look_at
    server.initial_camera.up = (0.0, 0.0, 1.0)


class RobotView:
    """The client-scoped part of one client's scene.

    Args:
        client: the viser client.
        ticket: who is looking and how (drive or watch).
        geometry: the batches to draw.
        initial: poses to start from (the robot's last state, or its home pose).
        on_target: awaited with (ticket, arm, phase, pos (3,), quat (4,)) on gizmo drags.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        ticket: Ticket,
        geometry: WorkcellGeometry,
        initial: Poses,
        on_target: TargetCallback,
    ) -> None:
        self.client = client
        self.ticket = ticket
        self.on_target = on_target
        scene = client.scene
        self.batches: dict[str, viser.BatchedMeshHandle] = {}
        for shape, batch in geometry.dynamic.items():
            mesh = _SHAPE_MESH[shape]
            self.batches[shape] = scene.add_batched_meshes_simple(
                f"/robot/{shape}",
                mesh.vertices,
                mesh.faces,
                batched_wxyzs=initial.quats[shape],
                batched_positions=initial.positions[shape],
                batched_scales=geometry.dynamic[shape].scales,
                batched_colors=batch.colors,
                lod="off",
                flat_shading=shape == "box",
            )
        box = _SHAPE_MESH["box"]
        self.ghost_arm = geometry.ghost_arm
        self.ghost_clamped = (False, False)
        self.ghost = scene.add_batched_meshes_simple(
            "/ghost",
            box.vertices,
            box.faces,
            batched_wxyzs=initial.ghost_quats,
            batched_positions=initial.ghost_positions,
            batched_scales=geometry.ghost.scales,
            batched_colors=np.tile(np.array(GHOST_COLOR, np.uint8), (len(self.ghost_arm), 1)),
            opacity=GHOST_OPACITY,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        self.line_points = ghost_lines(initial)
        self.ghost_line = scene.add_line_segments(
            "/ghost-line",
            self.line_points,
            _line_colors(initial.clamped),
            thickness=GHOST_LINE_PX,
            thickness_units="screen",
            visible=_any_segment(self.line_points),
        )
        self.dragging = [False, False]
        self.gizmos: list[viser.TransformControlsHandle] = []
        if ticket.mode == "drive":
            for arm, name in enumerate(ARMS):
                gizmo = scene.add_transform_controls(
                    f"/target/{name}",
                    scale=0.16,
                    line_width=3.0,
                    depth_test=False,
                    position=initial.target_pos[arm],
                    wxyz=initial.target_quat[arm],
                )
                gizmo.on_update(self._gizmo_callback(arm))
                self.gizmos.append(gizmo)
        self._add_gui()
        self.set_camera(CAMERA_PRESETS[0])

    def _add_gui(self) -> None:
        gui = self.client.gui
        role = "driving" if self.ticket.mode == "drive" else "read-only view"
        gui.add_markdown(f"**{self.ticket.robot_id}** · {role}")
        with gui.add_folder("Camera"):
            for preset in CAMERA_PRESETS:
                gui.add_button(preset.label).on_click(self._camera_callback(preset))

    def _camera_callback(self, preset: CameraPreset) -> Callable[[Any], None]:
        def apply(_event: Any) -> None:
            self.set_camera(preset)

        return apply

    def set_camera(self, preset: CameraPreset) -> None:
        camera = self.client.camera
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.position = preset.position
        camera.look_at = preset.look_at
        camera.min_orbit_distance = MIN_ORBIT_M
        camera.max_orbit_distance = MAX_ORBIT_M

    def _gizmo_callback(
        self, arm: int
    ) -> Callable[[viser.TransformControlsEvent], Coroutine[Any, Any, None]]:
        async def relay(event: viser.TransformControlsEvent) -> None:
            phase = str(event.phase)
            self.dragging[arm] = phase != "end"
            target = event.target
            await self.on_target(
                self.ticket, arm, phase, np.asarray(target.position), np.asarray(target.wxyz)
            )

        return relay

    def update(self, poses: Poses) -> None:
        """Move everything to ``poses``: one message per changed array, applied together."""
        scene = self.client.scene
        with self.client.atomic():
            for shape, handle in self.batches.items():
                _update_node(scene, handle.name, poses.positions[shape], poses.quats[shape])
            _update_node(scene, self.ghost.name, poses.ghost_positions, poses.ghost_quats)
            if poses.clamped != self.ghost_clamped:
                self.ghost_clamped = poses.clamped
                colors = np.array(
                    [
                        GHOST_CLAMPED_COLOR if poses.clamped[a] else GHOST_COLOR
                        for a in self.ghost_arm
                    ],
                    dtype=np.uint8,
                )
                self.ghost.batched_colors = colors
                self.ghost_line.colors = _line_colors(poses.clamped)
            self._update_line(scene, ghost_lines(poses))
            for arm, gizmo in enumerate(self.gizmos):
                if not self.dragging[arm]:
                    self._follow(gizmo, poses.target_pos[arm], poses.target_quat[arm])

    def _update_line(self, scene: viser.SceneApi, points: np.ndarray) -> None:
        visible = _any_segment(points)
        if visible != self.ghost_line.visible:
            self.ghost_line.visible = visible
        if visible and np.max(np.abs(points - self.line_points)) > GHOST_LINE_RESEND_M:
            scene._queue_scene_message(
                SceneNodeUpdateMessage(self.ghost_line.name, {"points": points})
            )
            self.line_points = points

    @staticmethod
    def _follow(gizmo: viser.TransformControlsHandle, pos: np.ndarray, quat: np.ndarray) -> None:
        if np.linalg.norm(np.asarray(gizmo.position) - pos) > GIZMO_FOLLOW_M:
            gizmo.position = pos
        if abs(float(np.dot(np.asarray(gizmo.wxyz), quat))) < GIZMO_FOLLOW_DOT:
            gizmo.wxyz = quat


def ghost_lines(poses: Poses) -> np.ndarray:
    """(2, 2, 3) float32 segments from each measured grasp site to its target in [m]; an arm
    closer to its target than ``GHOST_LINE_MIN_M`` gets a zero-length segment (not drawn)."""
    starts = np.asarray(poses.grasp_pos, dtype=np.float32)
    ends = np.asarray(poses.target_pos, dtype=np.float32).copy()
    near = np.linalg.norm(ends - starts, axis=1) < GHOST_LINE_MIN_M
    ends[near] = starts[near]
    return np.stack([starts, ends], axis=1)


def _any_segment(points: np.ndarray) -> bool:
    return bool(np.any(points[:, 0] != points[:, 1]))


def _line_colors(clamped: tuple[bool, bool]) -> np.ndarray:
    """(2, 2, 3) uint8: each arm's line in its ghost's colour."""
    rows = [GHOST_CLAMPED_COLOR if c else GHOST_COLOR for c in clamped]
    return np.repeat(np.array(rows, dtype=np.uint8)[:, None, :], 2, axis=1)


def _update_node(
    scene: viser.SceneApi, name: str, positions: np.ndarray, quats: np.ndarray
) -> None:
    """Move a batch's instances with one message.

    Assigning handle properties sends one message per property, each through viser's casting
    and change detection; at 50 Hz for every view that was most of the viewer's time. The
    scene's owner-stamping queue (viser 1.x) addresses this client's node directly. The
    arrays are fresh per frame and never written again, so the views can share them.
    """
    scene._queue_scene_message(
        SceneNodeUpdateMessage(name, {"batched_positions": positions, "batched_wxyzs": quats})
    )
