"""A dataset's camera videos in LeRobot's v3.0 layout: `write_dataset_videos`.

Each camera's video is rendered from the recorded states (`workers.render.video`) at the
dataset's rate, one video frame per dataset frame: frame j of an episode shows the recorded
frame the dataset row took (``source_frame``), so a VN dataset's video shows the frames the
dataset keeps and a trimmed episode only its kept span. Episodes are appended to one MP4 per
camera, ``videos/observation.images.{camera}/chunk-CCC/file-FFF.mp4``, a new file once one
passes `VIDEO_FILE_SIZE_MB`; each episode's ``from_timestamp`` / ``to_timestamp`` [s] say
where it lies in its file, as LeRobot's own writer records them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import av

from sim_fleet.episode_reader import read_episode
from workers.datasets.training_view import TrainingFrames
from workers.render.video import CameraRenderer, Mp4Writer, VideoSpec

VIDEO_FILE_SIZE_MB = 200
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
CHUNKS_SIZE = 1000
IMAGE_PREFIX = "observation.images."


@dataclass(frozen=True)
class DatasetVideos:
    """Which videos an export holds: the cameras, the frame size [px] (even sides) and
    each episode's recorded file (by episode id)."""

    cameras: tuple[str, ...]
    width: int
    height: int
    episode_files: Mapping[str, Path]


@dataclass(frozen=True)
class WrittenVideos:
    """What `write_dataset_videos` wrote: the ``observation.images.*`` features of info.json
    and, per exported episode, its ``videos/{key}/…`` columns of meta/episodes."""

    features: dict[str, dict[str, Any]]
    episode_columns: list[dict[str, Any]]
    files: list[str]


def video_key(camera: str) -> str:
    """The LeRobot feature of a camera, e.g. ``observation.images.head_cam``."""
    return IMAGE_PREFIX + camera


def _location(number: int) -> dict[str, int]:
    return {"chunk_index": number // CHUNKS_SIZE, "file_index": number % CHUNKS_SIZE}


def _open(out_dir: Path, spec: VideoSpec, number: int) -> dict[str, Mp4Writer]:
    writers = {}
    for camera in spec.cameras:
        path = out_dir / VIDEO_PATH.format(video_key=video_key(camera), **_location(number))
        path.parent.mkdir(parents=True, exist_ok=True)
        writers[camera] = Mp4Writer(path, spec)
    return writers


def _feature(path: Path, spec: VideoSpec) -> dict[str, Any]:
    """A video feature as LeRobot's ``get_video_info`` describes the file."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        info = {
            "video.height": stream.height,
            "video.width": stream.width,
            "video.codec": stream.codec_context.codec.canonical_name,
            "video.pix_fmt": stream.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": spec.fps,
            "video.channels": 3,
            "has_audio": False,
        }
    return {
        "dtype": "video",
        "shape": [spec.height, spec.width, 3],
        "names": ["height", "width", "channels"],
        "info": info,
    }


def write_dataset_videos(
    out_dir: Path,
    frames: TrainingFrames,
    episodes: Sequence[int],
    videos: DatasetVideos,
    fps: int,
    progress: Callable[[int, int], None] | None = None,
) -> WrittenVideos:
    """Render and write the videos of dataset episodes ``episodes`` (dataset episode
    indices, in export order) under ``out_dir/videos``.

    ``progress(done, total)`` after every episode, counting dataset frames.

    Raises:
        ValueError: an episode has no file in ``videos.episode_files``, its file holds fewer
            frames than the dataset took from it, or it names joints the model lacks;
            ``videos`` names an unknown camera.
        OSError: a file cannot be read or written.
    """
    spec = VideoSpec(videos.cameras, fps, videos.width, videos.height)
    total = sum(frames.episode_rows(e).stop - frames.episode_rows(e).start for e in episodes)
    limit = VIDEO_FILE_SIZE_MB * 2**20
    renderer = CameraRenderer(spec)
    number, done = 0, 0
    columns: list[dict[str, Any]] = []
    files: list[str] = []
    writers: dict[str, Mp4Writer] = {}
    try:
        writers = _open(out_dir, spec, number)
        files += [w.path.relative_to(out_dir).as_posix() for w in writers.values()]
        for position, e in enumerate(episodes):
            episode_id = frames.episode_ids[e]
            path = videos.episode_files.get(episode_id)
            if path is None:
                raise ValueError(f"episode {episode_id} has no recorded file to render")
            episode = read_episode(path)
            taken = frames.source_frame[frames.episode_rows(e)]
            if taken.size and int(taken.max()) >= episode.t_s.shape[0]:
                raise ValueError(
                    f"episode {episode_id}'s file has {episode.t_s.shape[0]} frames, the "
                    f"dataset took frame {int(taken.max())}"
                )
            first = writers[spec.cameras[0]].frames
            renderer.draw(episode, taken, writers)
            last = writers[spec.cameras[0]].frames
            row: dict[str, Any] = {}
            for camera in spec.cameras:
                key = f"videos/{video_key(camera)}"
                row.update(
                    {
                        f"{key}/chunk_index": _location(number)["chunk_index"],
                        f"{key}/file_index": _location(number)["file_index"],
                        f"{key}/from_timestamp": first / fps,
                        f"{key}/to_timestamp": last / fps,
                    }
                )
            columns.append(row)
            done += int(taken.size)
            if progress is not None:
                progress(done, total)
            more = position + 1 < len(episodes)
            if more and max(w.size_bytes() for w in writers.values()) >= limit:
                for writer in writers.values():
                    writer.close()
                number += 1
                writers = _open(out_dir, spec, number)
                files += [w.path.relative_to(out_dir).as_posix() for w in writers.values()]
    finally:
        for writer in writers.values():
            writer.close()
        renderer.close()
    first_files = {c: out_dir / files[k] for k, c in enumerate(spec.cameras)}
    features = {video_key(c): _feature(first_files[c], spec) for c in spec.cameras}
    return WrittenVideos(features, columns, files)
