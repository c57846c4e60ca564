"""Opt-in camera rendering for a shard, under a fleet-wide render budget.

Cameras are off by default. A robot's cameras are enabled with a rate and a resolution; each
tick the rig renders the frames that are due, robots taken round robin, and stops once the
tick's render budget (wall milliseconds) is spent, so enabling cameras can delay frames but
never make the shard miss its clock. Frames are recorded as JPEG (colour) and, when asked,
16-bit PNG depth in millimetres, on the episode's ``/camera/{name}`` channels.

Rendering is headless (``MUJOCO_GL=egl``); shadows, reflections and the skybox are off,
which takes a 128×128 frame from ~70 ms to ~4 ms on a software (llvmpipe) renderer.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

if TYPE_CHECKING:
    from sim_fleet.world import World

MAX_RATE_HZ = 30.0
MIN_SIDE_PX, MAX_SIDE_PX = 16, 640
_OFF_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
)


class CameraRequestError(ValueError):
    """A camera request was refused; the message names the field and the valid range."""


@dataclass
class CameraRequest:
    """Cameras of one robot: which, how often and how large."""

    cameras: tuple[str, ...]
    rate_hz: float
    width: int
    height: int
    depth: bool
    next_due_s: float = 0.0


def parse_request(body: dict[str, Any], camera_names: tuple[str, ...]) -> CameraRequest:
    """Validate a ``camera`` control request body.

    Raises:
        CameraRequestError: unknown camera, rate outside (0, 30] Hz, side outside 16–640 px.
    """
    cameras = tuple(body.get("cameras") or camera_names)
    unknown = sorted(set(cameras) - set(camera_names))
    if unknown:
        raise CameraRequestError(f"unknown camera(s) {unknown}; valid: {list(camera_names)}")
    rate = float(body.get("rate_hz", 10.0))
    if not 0.0 < rate <= MAX_RATE_HZ:
        raise CameraRequestError(f"rate_hz must be in (0, {MAX_RATE_HZ}], got {rate}")
    width, height = int(body.get("width", 128)), int(body.get("height", 128))
    for name, side in (("width", width), ("height", height)):
        if not MIN_SIDE_PX <= side <= MAX_SIDE_PX:
            raise CameraRequestError(
                f"{name} must be in [{MIN_SIDE_PX}, {MAX_SIDE_PX}] px, got {side}"
            )
    return CameraRequest(cameras, rate, width, height, bool(body.get("depth", False)))


def encode_jpeg(rgb: np.ndarray, quality: int = 80) -> bytes:
    """(H, W, 3) uint8 → JPEG bytes."""
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(rgb).save(out, format="JPEG", quality=quality)
    return out.getvalue()


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    """(H, W) float depth in [m] → 16-bit PNG in [mm] (saturating at 65.535 m)."""
    from PIL import Image

    millimetres = np.clip(np.nan_to_num(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    out = io.BytesIO()
    Image.fromarray(millimetres).save(out, format="PNG")
    return out.getvalue()


class CameraRig:
    """Renderers shared by every robot of a shard, one per resolution, built on first use."""

    def __init__(self, model: mujoco.MjModel, budget_ms: float) -> None:
        self.model = model
        self.budget_ms = budget_ms
        self.requests: dict[int, CameraRequest] = {}
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._cursor = 0
        self._scratch: mujoco.MjData | None = None  # a robot's state copied out to render
        self.frames_rendered = 0
        self.frames_deferred = 0

    def enable(self, robot: int, request: CameraRequest) -> None:
        self.requests[robot] = request

    def disable(self, robot: int) -> None:
        self.requests.pop(robot, None)

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def _renderer(self, width: int, height: int) -> mujoco.Renderer:
        key = (width, height)
        if key not in self._renderers:
            self._renderers[key] = mujoco.Renderer(self.model, height, width)
        return self._renderers[key]

    def render_due(self, world: World, recorders: dict[int, Any]) -> int:
        """Render and record the frames due this tick, within the budget; returns how many.

        Args:
            world: the shard's robots (robot index → its state, `World.data`).
            recorders: robot index → EpisodeRecorder for robots in an episode.
        """
        due = [
            i
            for i, r in self.requests.items()
            if i in recorders and world.time_s(i) >= r.next_due_s
        ]
        if not due:
            return 0
        started = time.perf_counter()
        rendered = 0
        order = sorted(due, key=lambda i: (i - self._cursor) % (max(due) + 1))
        for position, robot in enumerate(order):
            if (time.perf_counter() - started) * 1000.0 >= self.budget_ms:
                self.frames_deferred += len(order) - position
                self._cursor = robot  # the deferred robot goes first next tick
                break
            request = self.requests[robot]
            data = self._scratch = world.data(robot, self._scratch)
            renderer = self._renderer(request.width, request.height)
            for camera in request.cameras:
                renderer.update_scene(data, camera=camera)
                for flag in _OFF_FLAGS:
                    renderer.scene.flags[flag] = False
                recorders[robot].write_image(
                    data.time, camera, encode_jpeg(renderer.render()), "jpeg"
                )
                if request.depth:
                    renderer.enable_depth_rendering()
                    depth = renderer.render()
                    renderer.disable_depth_rendering()
                    recorders[robot].write_image(
                        data.time, f"{camera}/depth", encode_depth_png(depth), "png"
                    )
                rendered += 1
            request.next_due_s = data.time + 1.0 / request.rate_hz
        self.frames_rendered += rendered
        return rendered
