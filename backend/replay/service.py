"""Replays built once per episode file and kept on disk, and who may open them.

``ReplayStore`` builds an episode's payload from its MCAP file the first time someone opens
it and keeps it under ``{artifacts}/replay/`` (where every API replica finds it):

- ``{episode_id}-{sha256[:12]}.bin``: the gzip of the payload (``backend.replay.wire``),
  served as it is to clients that accept gzip; ``….blind.bin`` the same without tutor and
  outcome;
- ``….cameras`` and ``….cameras.json``: the recorded camera images back to back and their
  index (per camera: frame times, byte offsets and sizes), when the episode has cameras.

The key holds the file's SHA-256, so a file that changes (a recovered episode re-written,
a restored backup) gets a new key and is rebuilt; older builds of that episode are removed.
The digest is computed once per (size, mtime, inode) of the file. Each file is written
under a temporary name, fsynced and renamed into place, and the payload last, so a payload
that exists has its camera files. Concurrent opens of the same cold episode in one process
wait for one build.
"""

from __future__ import annotations

import bisect
import gzip
import hashlib
import os
import re
import secrets
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson

from backend.auth.models import Role
from backend.episodes.models import Episode, EpisodeStatus
from backend.replay.cameras import has_camera_channels, read_camera_frames
from backend.replay.payload import CameraTrack, replay_payload
from backend.replay.wire import encode_payload
from kit.errors import Conflict, InvalidInput, NotFound
from sim_fleet.episode_reader import read_episode

REPLAY_SUBDIR = "replay"
# Labelers, supervisors and admins replay every episode; anyone else only their own (the
# rule of the episodes endpoints).
SEES_EVERY_EPISODE = frozenset({Role.admin.value, Role.labeler.value, Role.supervisor.value})
GZIP_LEVEL = 6
_SAFE_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_CAMERA_INDEXES_KEPT = 64


def check_replayable(episode: Episode, roles: Sequence[str], user_id: int) -> None:
    """Whether the caller may replay ``episode`` now.

    Raises:
        NotFound: the caller may not see it (the same answer as for a missing episode).
        Conflict: it is still recording.
    """
    if not SEES_EVERY_EPISODE.intersection(roles) and episode.tutor_id != user_id:
        raise NotFound(f"no episode with id {episode.id!r}")
    if episode.status == EpisodeStatus.recording:
        raise Conflict(
            f"episode {episode.id} is still recording; its replay opens once it has ended",
            detail={"status": episode.status, "expected": "finished, recovered or failed"},
        )


@dataclass(frozen=True)
class BuiltReplay:
    """A replay on disk.

    Attributes:
        key: ``{episode_id}-{sha256[:12]}``, the stem of its files.
        digest: the SHA-256 (hex) of the episode file it was built from.
        directory: where its files are.
    """

    key: str
    digest: str
    directory: Path

    def payload_path(self, blind: bool) -> Path:
        return self.directory / (f"{self.key}.blind.bin" if blind else f"{self.key}.bin")

    @property
    def cameras_path(self) -> Path:
        return self.directory / f"{self.key}.cameras"

    @property
    def cameras_index_path(self) -> Path:
        return self.directory / f"{self.key}.cameras.json"

    def etag(self, blind: bool) -> str:
        return f'"{self.digest[:16]}{"-blind" if blind else ""}"'


@dataclass(frozen=True)
class CameraImage:
    """One recorded camera frame: the image, its format and its index among the camera's
    frames."""

    data: bytes
    format: str
    index: int


def _cache_stem(episode_id: str) -> str:
    """A file-name-safe stem for an episode id (ids come from the fleet, not from clients,
    but a file name must never depend on that)."""
    if _SAFE_ID.match(episode_id):
        return episode_id
    return "id" + hashlib.sha256(episode_id.encode()).hexdigest()[:24]


def _write_atomically(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as out:
            out.write(data)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _gzip(data: bytes) -> bytes:
    # mtime=0: the same payload always compresses to the same bytes.
    return gzip.compress(data, compresslevel=GZIP_LEVEL, mtime=0)


class ReplayStore:
    """Builds, keeps and serves replays; one per API process (built in the lifespan).

    Args:
        artifacts_dir: the storage's artifacts folder; replays go to its ``replay/``.
    """

    def __init__(self, artifacts_dir: Path) -> None:
        self.directory = artifacts_dir / REPLAY_SUBDIR
        self._digests: dict[tuple[str, int, int, int], str] = {}
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        self._camera_indexes: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self.builds = 0  # payloads this process built (the benchmark reads it)

    def file_digest(self, path: Path) -> str:
        """The SHA-256 (hex) of the file at ``path``, hashed again only when its size,
        modification time or inode changed."""
        stat = path.stat()
        key = (str(path), stat.st_size, stat.st_mtime_ns, stat.st_ino)
        digest = self._digests.get(key)
        if digest is None:
            hasher = hashlib.sha256()
            with open(path, "rb") as f:
                while block := f.read(1 << 20):
                    hasher.update(block)
            digest = self._digests[key] = hasher.hexdigest()
        return digest

    def ensure(
        self,
        episode_id: str,
        path: Path,
        subtasks: Callable[[], Sequence[str]] = tuple,
    ) -> BuiltReplay:
        """The replay of the episode file at ``path``, built now if it is not on disk.

        Args:
            episode_id: the episode's id.
            path: its MCAP file.
            subtasks: returns the task's subtask names (they index the detected markers);
                called only when the replay is built.

        Raises:
            Conflict: the file cannot be read as an episode, or holds no frames.
        """
        digest = self.file_digest(path)
        built = BuiltReplay(f"{_cache_stem(episode_id)}-{digest[:12]}", digest, self.directory)
        if built.payload_path(blind=True).is_file():
            return built
        with self._guard:
            lock = self._locks.setdefault(built.key, threading.Lock())
        with lock:
            if not built.payload_path(blind=True).is_file():
                self._build(built, episode_id, path, subtasks())
        with self._guard:
            # Later opens find the files and never take the lock.
            self._locks.pop(built.key, None)
        return built

    def _build(
        self, built: BuiltReplay, episode_id: str, path: Path, subtasks: Sequence[str]
    ) -> None:
        try:
            data = path.read_bytes()
            episode = read_episode(path)
            cameras = read_camera_frames(data) if has_camera_channels(data) else []
        except (ValueError, KeyError) as error:
            raise Conflict(
                f"the file of episode {episode_id} cannot be read: {error}",
                detail={"expected": "an episode file written by the fleet's recorder"},
            ) from error
        if episode.frame_count == 0:
            raise Conflict(
                f"the file of episode {episode_id} holds no frames to replay",
                detail={"expected": "an episode file with at least one frame"},
            )
        self.directory.mkdir(parents=True, exist_ok=True)
        tracks = [CameraTrack(c.name, c.format, c.t_s) for c in cameras]
        if cameras:
            index: dict[str, Any] = {"frame_t_s": episode.t_s.tolist(), "cameras": {}}
            offset = 0
            for camera in cameras:
                offsets = []
                for image in camera.images:
                    offsets.append(offset)
                    offset += len(image)
                index["cameras"][camera.name] = {
                    "format": camera.format,
                    "t_s": camera.t_s,
                    "offsets": offsets,
                    "sizes": [len(image) for image in camera.images],
                }
            _write_atomically(built.cameras_path, b"".join(b"".join(c.images) for c in cameras))
            _write_atomically(built.cameras_index_path, orjson.dumps(index))
        # The blind payload is checked for existence, so it is written last.
        for blind in (False, True):
            header, arrays = replay_payload(episode, subtasks=subtasks, cameras=tracks, blind=blind)
            _write_atomically(built.payload_path(blind), _gzip(encode_payload(header, arrays)))
        self.builds += 1
        self._remove_older_builds(episode_id, built.key)

    def _remove_older_builds(self, episode_id: str, key: str) -> None:
        stem = _cache_stem(episode_id)
        for old in self.directory.glob(f"{stem}-*"):
            if not old.name.startswith(key + "."):
                old.unlink(missing_ok=True)

    def payload(self, built: BuiltReplay, *, blind: bool, gzipped: bool) -> bytes:
        """The payload bytes: as stored (gzip) or decompressed."""
        data = built.payload_path(blind).read_bytes()
        return data if gzipped else gzip.decompress(data)

    def _camera_index(self, built: BuiltReplay) -> dict[str, Any]:
        with self._guard:
            index = self._camera_indexes.get(built.key)
            if index is not None:
                self._camera_indexes.move_to_end(built.key)
                return index
        path = built.cameras_index_path
        index = orjson.loads(path.read_bytes()) if path.is_file() else {"cameras": {}}
        with self._guard:
            self._camera_indexes[built.key] = index
            while len(self._camera_indexes) > _CAMERA_INDEXES_KEPT:
                self._camera_indexes.popitem(last=False)
        return index

    def camera_image(self, built: BuiltReplay, name: str, frame: int) -> CameraImage:
        """The frame of camera ``name`` nearest in time to replay frame ``frame``.

        Raises:
            NotFound: the episode has no camera of that name.
            InvalidInput: ``frame`` is not one of the episode's frames.
        """
        index = self._camera_index(built)
        cameras: dict[str, Any] = index["cameras"]
        camera = cameras.get(name)
        if camera is None or not camera["sizes"]:
            raise NotFound(
                f"the episode has no camera {name!r}",
                detail={"expected": sorted(cameras)},
            )
        frame_t_s: list[float] = index["frame_t_s"]
        if not 0 <= frame < len(frame_t_s):
            raise InvalidInput(
                f"frame {frame} is not a frame of the episode",
                detail={"expected": f"0 <= frame < {len(frame_t_s)}"},
            )
        j = nearest(camera["t_s"], frame_t_s[frame])
        with open(built.cameras_path, "rb") as f:
            f.seek(camera["offsets"][j])
            data = f.read(camera["sizes"][j])
        return CameraImage(data, str(camera["format"]), j)


def nearest(times: Sequence[float], t: float) -> int:
    """Index of the value of ascending ``times`` (non-empty) nearest to ``t``."""
    k = bisect.bisect_left(times, t)
    if k == 0:
        return 0
    if k == len(times):
        return len(times) - 1
    return k if times[k] - t < t - times[k - 1] else k - 1
