"""Corrections in a dataset: demonstrations plus a supervised and a policy episode, recorded
by the real recorder with the shard's intervention events, built into a dataset, read by the
training view and trained on with correction weights (HG-DAgger)."""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, replace
from pathlib import Path

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
from sqlalchemy.orm import Session

from backend.config import Settings
from sim_fleet.episode_reader import read_episode
from tests.factories import bearer, make_user, token_for
from tests.workers.rewards_support import submit_job
from tests.workers.support import TASK, make_task, register_episodes
from tests.workers.train.conftest import FIT, TINY_CHUNK
from workers.datasets.corrections import episode_mode, intervention_segments
from workers.datasets.synthetic import record_motion, record_synthetic_episodes
from workers.datasets.training_view import load_training_frames
from workers.datasets.vn_dataset import DatasetBuild, EpisodeSource, build_vn_dataset
from workers.datasets.vn_job import run_vn_job
from workers.runtime import run_job
from workers.train.objectives import ObjectiveError
from workers.train.trainer import train
from workers.vn import VNParams
from workers.vn_synthetic import mixed_style_demonstrations

START = dt.datetime(2025, 3, 1, tzinfo=dt.UTC)
# The supervisor drove the supervised episode twice: 2-5 s and 8-10 s.
SPANS = ((2.0, 5.0), (8.0, 10.0))


@dataclass(frozen=True)
class Built:
    folder: Path
    build: DatasetBuild
    sources: list[EpisodeSource]


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Built:
    root = tmp_path_factory.mktemp("corrections")
    episodes = root / "episodes"
    files = record_synthetic_episodes(episodes, 3, seed=4, started_at=START)
    supervised_motion, policy_motion = mixed_style_demonstrations(2, seed=9)
    # As the shard writes them: the file says "policy" (written when the episode started).
    supervised = record_motion(
        episodes, "supervised-0", supervised_motion, START, mode="policy", interventions=SPANS
    )
    policy = record_motion(episodes, "policy-0", policy_motion, START, mode="policy")
    sources = [EpisodeSource(f.episode_id, f.path) for f in files]
    # The registry knows the supervised episode's mode; the policy episode's comes from its file.
    sources += [
        EpisodeSource(supervised.episode_id, supervised.path, mode="supervised"),
        EpisodeSource(policy.episode_id, policy.path),
    ]
    folder = root / "dataset"
    folder.mkdir()
    build = build_vn_dataset(
        sources, VNParams(rate_hz=10.0), folder, name="dagger", task="synthetic", dataset_id="d"
    )
    return Built(folder, build, sources)


def test_frames_carry_the_intervention_flag_of_the_frame_they_took(built: Built) -> None:
    frames = pq.read_table(built.folder / "frames.parquet")
    assert frames.schema.field("intervention").type == "bool"
    ids = np.asarray(frames["episode_id"].to_numpy(zero_copy_only=False))
    flags = np.asarray(frames["intervention"].to_numpy(zero_copy_only=False))
    source_frame = frames["source_frame"].to_numpy()
    for source in built.sources:
        recorded = read_episode(source.path).intervention
        rows = ids == source.episode_id
        assert flags[rows].tolist() == recorded[source_frame[rows]].tolist()
    supervised = flags[ids == "supervised-0"]
    times = frames["source_t_s"].to_numpy()[ids == "supervised-0"]
    inside = ((times >= 2.0) & (times < 5.0)) | ((times >= 8.0) & (times < 10.0))
    assert supervised.tolist() == inside.tolist() and supervised.any()
    assert not flags[ids != "supervised-0"].any()


def test_episodes_and_manifest_record_mode_and_corrections(built: Built) -> None:
    manifest = json.loads((built.folder / "manifest.json").read_text())
    assert manifest["format"] == "dfactory.vn_dataset/3"
    rows = pq.read_table(built.folder / "episodes.parquet").to_pylist()
    by_id = {r["episode_id"]: r for r in rows}
    assert [by_id[s.episode_id]["mode"] for s in built.sources] == [
        "teleop",
        "teleop",
        "teleop",
        "supervised",
        "policy",
    ]
    supervised = by_id["supervised-0"]
    assert supervised["interventions"] == 2
    assert supervised["intervention_frames"] > 0
    assert manifest["episodes"] == rows
    assert manifest["episode_modes"] == {"teleop": 3, "supervised": 1, "policy": 1}
    assert manifest["intervention_frame_count"] == supervised["intervention_frames"]
    assert built.build.result["episode_modes"] == manifest["episode_modes"]


def test_the_training_view_reads_flags_and_modes(built: Built) -> None:
    view = load_training_frames(built.folder)
    assert view.episode_modes == ["teleop", "teleop", "teleop", "supervised", "policy"]
    assert view.intervention is not None
    flags = np.asarray(pq.read_table(built.folder / "frames.parquet")["intervention"])
    assert view.intervention.tolist() == flags.tolist()
    assert "intervention" not in view.columns


def test_a_format_2_dataset_still_reads_as_demonstrations(built: Built, tmp_path: Path) -> None:
    old = tmp_path / "old"
    old.mkdir()
    manifest = json.loads((built.folder / "manifest.json").read_text())
    (old / "manifest.json").write_text(json.dumps({**manifest, "format": "dfactory.vn_dataset/2"}))
    (old / "stats.json").write_text((built.folder / "stats.json").read_text())
    frames = pq.read_table(built.folder / "frames.parquet")
    pq.write_table(frames.drop(["intervention"]), old / "frames.parquet")
    episodes = pq.read_table(built.folder / "episodes.parquet")
    pq.write_table(
        episodes.drop(["mode", "intervention_frames", "interventions"]), old / "episodes.parquet"
    )

    view = load_training_frames(old)

    assert view.intervention is None and view.episode_modes is None
    assert view.frame_count == frames.num_rows


def test_hg_dagger_training_learns_from_demonstrations_and_corrections(
    built: Built, tmp_path: Path
) -> None:
    frames = load_training_frames(built.folder)
    # Seed 0 holds out the first demonstration, so the supervised episode trains.
    config = replace(FIT, steps=40, batch_size=32, val_fraction=0.2, intervention_weight=3.0)

    run = train(TINY_CHUNK, config, frames, tmp_path / "run")

    metrics = run.metrics
    assert run.steps_done == 40
    # Held out by episode: no episode on both sides.
    val = set(metrics["val_episode_ids"])
    assert val and len(val) == metrics["val_episodes"]
    assert metrics["train_episodes"] + metrics["val_episodes"] == frames.episode_count
    # The policy's own frames weigh 0, so the training frames are the demonstrations' and
    # the corrections' of the training episodes.
    assert frames.intervention is not None and frames.episode_modes is not None
    train_ids = [e for e in frames.episode_ids if e not in val]
    demo = sum(
        frames.episode_rows(i).stop - frames.episode_rows(i).start
        for i, e in enumerate(frames.episode_ids)
        if e in train_ids and frames.episode_modes[i] == "teleop"
    )
    assert "supervised-0" in train_ids and metrics["val_frames"] > 0
    corrections = int(frames.intervention[frames.episode_rows(3)].sum())
    assert corrections > 0
    assert metrics["train_frames"] == demo + corrections
    assert metrics["correction_frames"] == corrections
    expected = 3.0 * corrections / (demo + 3.0 * corrections)
    assert metrics["correction_weight_share"] == pytest.approx(expected)


def test_only_the_policy_frames_leave_nothing_to_learn_from(built: Built, tmp_path: Path) -> None:
    frames = load_training_frames(built.folder)
    policy_only = replace(frames, episode_modes=["policy"] * frames.episode_count)
    policy_only = replace(policy_only, intervention=None)
    with pytest.raises(ObjectiveError, match="no training frame is left"):
        train(TINY_CHUNK, replace(FIT, steps=2), policy_only, tmp_path / "none")


def test_the_job_takes_the_mode_from_the_registry(
    http: httpx.Client, db: Session, settings: Settings
) -> None:
    admin = bearer(token_for(db, make_user(db, "admin")))
    tutor, task = make_user(db, "tutor"), make_task(db)
    demos = record_synthetic_episodes(settings.episodes_dir, 2, seed=4, started_at=START)
    corrected_motion, policy_motion = mixed_style_demonstrations(2, seed=9)
    corrected = record_motion(
        settings.episodes_dir,
        "supervised-1",
        corrected_motion,
        START,
        mode="policy",
        interventions=SPANS[:1],
    )
    alone = record_motion(settings.episodes_dir, "policy-1", policy_motion, START, mode="policy")
    register_episodes(db, task, tutor, [f"episodes/{f.relpath}" for f in demos])
    later = START + dt.timedelta(hours=1)
    register_episodes(
        db, task, tutor, [f"episodes/{corrected.relpath}"], started_at=later, mode="supervised"
    )
    register_episodes(db, task, tutor, [f"episodes/{alone.relpath}"], mode="policy")

    job = submit_job(http, admin, "velocity_normalization", {"task": TASK, "vn": {"rate_hz": 10}})
    assert run_job(str(job["id"]), run_vn_job, settings) == "succeeded"

    done = http.get(f"/api/jobs/{job['id']}", headers=admin).json()
    assert done["result"]["episode_modes"] == {"teleop": 2, "supervised": 1}
    assert done["result"]["intervention_frame_count"] > 0
    folder = settings.storage_dir / done["result"]["path"]
    view = load_training_frames(folder)
    assert view.episode_ids[-1] == "supervised-1"
    assert view.episode_modes == ["teleop", "teleop", "supervised"]


def test_episode_mode_and_segments() -> None:
    assert episode_mode("policy", None, [False, True]) == "supervised"
    assert episode_mode("policy", "policy", [False, False]) == "policy"
    assert episode_mode("policy", "supervised", [False]) == "supervised"
    assert episode_mode(None, None, []) == "teleop"
    assert intervention_segments([True, True, False, True, False, False, True]) == 3
    assert intervention_segments([]) == 0
