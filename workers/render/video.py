"""Rendering an episode's cameras from its recorded states and encoding them to MP4.

`EpisodeCameras` owns one MjModel/MjData and poses it from a recorded frame (joint positions
by name, objects by their free joints), so the image shows exactly what was recorded, not a
re-simulation. `render_videos` draws each chosen camera at the video frame rate and writes
H.264 MP4 with PyAV (yuv420p, ``+faststart`` so a browser can play it while it downloads).

Rendering is headless (``MUJOCO_GL=egl``) with shadows, reflections and the skybox off, as
the shard's cameras (`sim_fleet.cameras`), which keeps a 320×240 frame to a few ms on a
software renderer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import mujoco
import numpy as np

from sim_fleet.episode_reader import EpisodeData
from sim_fleet.robot import model as sonny
from workers.render.frames import select_frames

_OFF_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
)
# Frames rendered between two progress reports.
FRAME_BATCH = 10

ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class VideoSpec:
    """What to render: cameras, frame rate [Hz] and size [px] (even sides, for yuv420p)."""

    cameras: tuple[str, ...]
    fps: int
    width: int
    height: int
    crf: int = 23


class EpisodeCameras:
    """The Sonny model posed from an episode's recorded frames.

    Raises:
        ValueError: the episode names joints or objects the model does not have.
    """

    def __init__(self, episode: EpisodeData, model: mujoco.MjModel | None = None) -> None:
        self.model = model if model is not None else sonny.build_model()
        self.data = mujoco.MjData(self.model)
        self.episode = episode
        m = self.model
        try:
            self._joint_qadr = np.array(
                [m.jnt_qposadr[m.joint(name).id] for name in episode.joint_names], dtype=np.int64
            )
            self._object_qadr = np.array(
                [m.jnt_qposadr[m.joint(name).id] for name in episode.object_names],
                dtype=np.int64,
            )
        except KeyError as exc:
            raise ValueError(
                f"the episode names a joint or object the model lacks: {exc}"
            ) from None
        self.camera_names = tuple(m.camera(c).name for c in range(m.ncam))

    def pose(self, frame: int) -> None:
        """Set joint positions and object poses to recorded frame ``frame`` and refresh the
        kinematics the renderer reads (body, geom and camera poses)."""
        e, d = self.episode, self.data
        d.qpos[self._joint_qadr] = e.qpos[frame]
        for k, adr in enumerate(self._object_qadr):
            d.qpos[adr : adr + 3] = e.object_pos[frame, k]
            d.qpos[adr + 3 : adr + 7] = e.object_quat[frame, k]
        # mj_kinematics places bodies and geoms; mj_comPos and mj_camlight place the cameras.
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        mujoco.mj_camlight(self.model, d)


def render_videos(
    episode: EpisodeData,
    spec: VideoSpec,
    out_dir: Path,
    progress: ProgressFn | None = None,
) -> dict[str, int]:
    """Write ``out_dir/{camera}.mp4`` for each camera of ``spec``; returns camera → frames.

    ``progress(done, total)`` is called every `FRAME_BATCH` frames and at the end, counting
    frames over all cameras.

    Raises:
        ValueError: the episode has no frames, or ``spec`` names a camera the model lacks.
    """
    indices = select_frames(episode.t_s, spec.fps)
    if indices.shape[0] == 0:
        raise ValueError(f"episode {episode.episode_id} has no recorded frames")
    cameras = EpisodeCameras(episode)
    unknown = sorted(set(spec.cameras) - set(cameras.camera_names))
    if unknown:
        raise ValueError(f"unknown camera(s) {unknown}; valid: {list(cameras.camera_names)}")
    total = len(indices) * len(spec.cameras)
    done = 0
    renderer = mujoco.Renderer(cameras.model, spec.height, spec.width)
    try:
        containers = {c: _open_mp4(out_dir / f"{c}.mp4", spec) for c in spec.cameras}
        try:
            # One pose per video frame serves every camera.
            for position, frame in enumerate(indices):
                cameras.pose(int(frame))
                for camera, (container, stream) in containers.items():
                    renderer.update_scene(cameras.data, camera=camera)
                    for flag in _OFF_FLAGS:
                        renderer.scene.flags[flag] = False
                    image = av.VideoFrame.from_ndarray(renderer.render(), format="rgb24")
                    image.pts = position
                    container.mux(stream.encode(image))
                    done += 1
                if progress is not None and (position + 1) % FRAME_BATCH == 0:
                    progress(done, total)
            for container, stream in containers.values():
                container.mux(stream.encode(None))
        finally:
            for container, _stream in containers.values():
                container.close()
    finally:
        renderer.close()
    if progress is not None:
        progress(done, total)
    return {camera: len(indices) for camera in spec.cameras}


def _open_mp4(
    path: Path, spec: VideoSpec
) -> tuple[av.container.OutputContainer, av.video.stream.VideoStream]:
    container = av.open(str(path), mode="w", format="mp4", options={"movflags": "+faststart"})
    stream = container.add_stream(
        "libx264", rate=spec.fps, options={"crf": str(spec.crf), "preset": "veryfast"}
    )
    stream.width, stream.height = spec.width, spec.height
    stream.pix_fmt = "yuv420p"
    stream.time_base = Fraction(1, spec.fps)
    # One encoder thread: a worker renders while others train on the same cores.
    stream.codec_context.thread_count = 1
    return container, stream
