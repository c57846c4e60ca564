"""Each episode's grasps, fumbles and drops, counted once from its file and kept on disk.

The counts come from ``backend.labeling.ground_truth.track_moments`` over the recorded
gripper, object and target tracks. Reading a file costs about 10 ms per 20 s of episode,
so they are kept under ``{artifacts}/moments/{episode_id}-{sha256[:12]}.json`` (a file that
changes gets a new key) and in memory, and a request computes at most ``budget_s`` of new
ones: the rest are counted by the next requests, and until then are unknown (None).
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import orjson

from backend.episodes.models import Episode
from backend.episodes.service import episode_file
from backend.labeling.ground_truth import track_moments
from kit.errors import NotFound
from sim_fleet.episode_reader import read_episode

MOMENTS_SUBDIR = "moments"
# Time a request may spend reading episode files for counts not yet kept [s].
BUDGET_S = 2.0
_SAFE_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_MEMORY_KEPT = 100_000


@dataclass(frozen=True, slots=True)
class MomentCounts:
    """How many of each moment one episode has (``clean_grasps`` are among ``grasps``)."""

    grasps: int
    clean_grasps: int
    fumbles: int
    drops: int


def _stem(episode: Episode) -> str | None:
    """``{episode_id}-{sha256[:12]}``, file-name safe; None for an episode without a file."""
    if not episode.sha256:
        return None
    name = episode.id
    if not _SAFE_ID.match(name):
        name = "id" + hashlib.sha256(name.encode()).hexdigest()[:24]
    return f"{name}-{episode.sha256[:12]}"


def count_moments(path: Path) -> MomentCounts:
    """The moments of the episode file at ``path``.

    Raises:
        ValueError: the file is not a readable episode.
    """
    data = read_episode(path)
    moments = track_moments(data.t_s, data.gripper, data.object_pos, data.target_pos)
    kinds = [m.kind for m in moments]
    return MomentCounts(
        grasps=kinds.count("grasp") + kinds.count("clean_grasp"),
        clean_grasps=kinds.count("clean_grasp"),
        fumbles=kinds.count("fumble"),
        drops=kinds.count("drop"),
    )


class MomentStore:
    """Moment counts per episode file; one per API process.

    Args:
        storage_dir: the storage folder (episode files are relative to it).
        artifacts_dir: where ``moments/`` is kept.
    """

    def __init__(self, storage_dir: Path, artifacts_dir: Path) -> None:
        self.storage_dir = storage_dir
        self.directory = artifacts_dir / MOMENTS_SUBDIR
        self._memory: dict[str, MomentCounts | None] = {}
        self._guard = threading.Lock()
        self.counted = 0  # files this process read (tests and benchmarks read it)

    def counts(
        self, episodes: Sequence[Episode], budget_s: float = BUDGET_S
    ) -> dict[str, MomentCounts]:
        """The counts of those ``episodes`` that are known, or counted within ``budget_s``
        of file reading; episodes without a file (or a damaged one) are left out."""
        found: dict[str, MomentCounts] = {}
        deadline = time.monotonic() + budget_s
        for episode in episodes:
            stem = _stem(episode)
            if stem is None:
                continue
            with self._guard:
                known = stem in self._memory
                counts = self._memory.get(stem)
            if not known:
                if not self._on_disk(stem) and time.monotonic() >= deadline:
                    continue
                counts = self._load_or_count(stem, episode)
            if counts is not None:
                found[episode.id] = counts
        return found

    def _path(self, stem: str) -> Path:
        return self.directory / f"{stem}.json"

    def _on_disk(self, stem: str) -> bool:
        return self._path(stem).is_file()

    def _load_or_count(self, stem: str, episode: Episode) -> MomentCounts | None:
        try:
            kept = orjson.loads(self._path(stem).read_bytes())
            counts = None if kept.get("error") else MomentCounts(**kept["counts"])
        except (OSError, orjson.JSONDecodeError, KeyError, TypeError):
            try:
                source = episode_file(self.storage_dir, episode)
            except NotFound:
                return None  # not kept: the file may still appear (a recovery)
            counts = self._count(stem, source)
        with self._guard:
            if len(self._memory) >= _MEMORY_KEPT:
                self._memory.clear()
            self._memory[stem] = counts
        return counts

    def _count(self, stem: str, source: Path) -> MomentCounts | None:
        self.counted += 1
        counts: MomentCounts | None
        try:
            counts = count_moments(source)
            kept: dict[str, object] = {"counts": asdict(counts)}
        except Exception as exc:  # a damaged file is unknown, not an error of the request
            counts, kept = None, {"error": f"{type(exc).__name__}: {exc}"}
        self.directory.mkdir(parents=True, exist_ok=True)
        _write_atomically(self._path(stem), orjson.dumps(kept))
        return counts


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
