"""Building a VN dataset from recorded files: the arrays it holds and what it skips."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from workers.datasets.synthetic import record_synthetic_episodes
from workers.datasets.training_arrays import relative_rotvec, resum_deltas
from workers.datasets.vn_dataset import EpisodeSource, build_vn_dataset
from workers.vn import VNParams


def test_resummed_deltas_cover_every_skipped_frame() -> None:
    rng = np.random.default_rng(0)
    per_frame = rng.normal(size=(20, 3))
    picked = np.array([0, 0, 3, 7, 7, 12, 20])
    summed = resum_deltas(per_frame, picked)
    for j, (k, following) in enumerate(itertools.pairwise(picked)):
        np.testing.assert_allclose(summed[j], per_frame[k:following].sum(axis=0))
    np.testing.assert_array_equal(summed[-1], 0.0)


def test_relative_rotvec_composes_rotations_about_one_axis() -> None:
    angles = np.array([0.0, 0.3, -1.2])
    quats = np.stack([np.cos(angles / 2), 0 * angles, 0 * angles, np.sin(angles / 2)], axis=1)
    rotvec = relative_rotvec(quats[:-1], quats[1:])
    np.testing.assert_allclose(rotvec, [[0, 0, 0.3], [0, 0, -1.5]], atol=1e-12)
    # q and -q are the same orientation: no spurious full turn.
    np.testing.assert_allclose(relative_rotvec(quats[1], -quats[1]), 0.0, atol=1e-12)


def test_build_honours_trim_windows_and_lists_skipped_files(tmp_path: Path) -> None:
    files = record_synthetic_episodes(tmp_path / "episodes", 5, seed=3)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file")
    sources = [EpisodeSource(f.episode_id, f.path) for f in files]
    sources[1] = EpisodeSource(files[1].episode_id, files[1].path, start_s=2.0, end_s=9.0)
    sources.append(EpisodeSource("broken", broken))
    out = tmp_path / "dataset"
    out.mkdir()
    seen: list[float] = []

    build = build_vn_dataset(
        sources,
        VNParams(rate_hz=5.0),
        out,
        name="t",
        task="synthetic",
        dataset_id="d",
        progress=lambda fraction, _message: seen.append(fraction),
    )

    assert build.episode_count == 5
    assert [s["episode_id"] for s in build.manifest["skipped"]] == ["broken"]
    assert seen == sorted(seen) and seen[-1] == 1.0
    frames = pq.read_table(out / "frames.parquet")
    trimmed = frames.filter(frames["episode_index"].to_numpy() == 1)
    assert trimmed["source_t_s"].to_numpy().min() >= 2.0
    assert trimmed["source_t_s"].to_numpy().max() <= 9.0
    row = build.manifest["episodes"][1]
    assert row["first_source_frame"] == 100 and row["duration_s"] <= 7.0
    assert json.loads((out / "manifest.json").read_text())["frame_count"] == frames.num_rows
