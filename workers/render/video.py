"""Rendering an episode's cameras from its recorded states and encoding them to MP4.

`EpisodeCameras` owns one MjModel/MjData and poses it from a recorded frame (joint positions
by name, objects by their free joints), so the image shows exactly what was recorded, not a
re-simulation. `CameraRenderer` draws chosen recorded frames of each camera into
`Mp4Writer`s, H.264 MP4 with PyAV (yuv420p, ``+faststart`` so a browser can play it while it
downloads); `render_videos` is that loop for one episode at a steady video rate, and the
LeRobot export (`workers.export.videos`) runs it over a dataset's frames.

Rendering is headless (``MUJOCO_GL=egl``) with shadows, reflections and the skybox off, as
the shard's cameras (`sim_fleet.cameras`), which keeps a 320×240 frame to a few ms on a
software renderer.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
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


class Mp4Writer:
    """One camera's H.264 MP4 file, appended frame by frame at ``spec.fps``: frame k is shown
    at k / fps [s] from the file's start, whichever episode it belongs to."""

    def __init__(self, path: Path, spec: VideoSpec) -> None:
        self.path = path
        self.frames = 0
        self._container = av.open(
            str(path), mode="w", format="mp4", options={"movflags": "+faststart"}
        )
        stream = self._container.add_stream(
            "libx264", rate=spec.fps, options={"crf": str(spec.crf), "preset": "veryfast"}
        )
        stream.width, stream.height = spec.width, spec.height
        stream.pix_fmt = "yuv420p"
        stream.time_base = Fraction(1, spec.fps)
        # One encoder thread: a worker renders while others train on the same cores.
        stream.codec_context.thread_count = 1
        self._stream = stream

    def write(self, rgb: np.ndarray) -> None:
        """Append one (height, width, 3) uint8 RGB image."""
        image = av.VideoFrame.from_ndarray(rgb, format="rgb24")
        image.pts = self.frames
        self._container.mux(self._stream.encode(image))
        self.frames += 1

    def size_bytes(self) -> int:
        """Bytes written to the file so far (the encoder holds a few frames back)."""
        return self.path.stat().st_size if self.path.exists() else 0

    def close(self) -> None:
        """Flush the encoder and finish the file."""
        try:
            self._container.mux(self._stream.encode(None))
        finally:
            self._container.close()


class CameraRenderer:
    """An offscreen renderer of the Sonny model's cameras at ``spec``'s size, shared by the
    episodes it draws (one GL context for a whole export).

    Raises:
        ValueError: ``spec`` names a camera the model lacks.
    """

    def __init__(self, spec: VideoSpec) -> None:
        self.spec = spec
        self.model = sonny.build_model()
        names = tuple(self.model.camera(c).name for c in range(self.model.ncam))
        unknown = sorted(set(spec.cameras) - set(names))
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; valid: {list(names)}")
        self._renderer = mujoco.Renderer(self.model, spec.height, spec.width)

    def draw(
        self,
        episode: EpisodeData,
        frames: np.ndarray,
        writers: Mapping[str, Mp4Writer],
        progress: Callable[[int], None] | None = None,
    ) -> None:
        """Append recorded frames ``frames`` ((N,) indices into the episode) of each camera to
        its writer; ``progress(done)`` every `FRAME_BATCH` frames, counting all cameras.

        Raises:
            ValueError: the episode names joints or objects the model does not have.
        """
        cameras = EpisodeCameras(episode, self.model)
        done = 0
        # One pose per video frame serves every camera.
        for position, frame in enumerate(frames):
            cameras.pose(int(frame))
            for camera, writer in writers.items():
                self._renderer.update_scene(cameras.data, camera=camera)
                for flag in _OFF_FLAGS:
                    self._renderer.scene.flags[flag] = False
                writer.write(self._renderer.render())
                done += 1
            if progress is not None and (position + 1) % FRAME_BATCH == 0:
                progress(done)

    def close(self) -> None:
        self._renderer.close()


def render_videos(
    episode: EpisodeData,
    spec: VideoSpec,
    out_dir: Path,
    progress: ProgressFn | None = None,
    window: slice = slice(None),
) -> dict[str, int]:
    """Write ``out_dir/{camera}.mp4`` for each camera of ``spec``; returns camera → frames.

    window: the recorded frames to show (a trim window; default all); video time 0 is the
        window's first frame.

    ``progress(done, total)`` is called every `FRAME_BATCH` frames and at the end, counting
    frames over all cameras.

    Raises:
        ValueError: the window has no frames, or ``spec`` names a camera the model lacks.
    """
    start = window.indices(episode.t_s.shape[0])[0]
    indices = select_frames(episode.t_s[window], spec.fps) + start
    if indices.shape[0] == 0:
        raise ValueError(f"episode {episode.episode_id} has no recorded frames to show")
    total = len(indices) * len(spec.cameras)
    renderer = CameraRenderer(spec)
    try:
        writers = {c: Mp4Writer(out_dir / f"{c}.mp4", spec) for c in spec.cameras}
        try:
            renderer.draw(
                episode,
                indices,
                writers,
                None if progress is None else (lambda done: progress(done, total)),
            )
        finally:
            for writer in writers.values():
                writer.close()
    finally:
        renderer.close()
    if progress is not None:
        progress(total, total)
    return {camera: len(indices) for camera in spec.cameras}
