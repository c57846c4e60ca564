"""The bodies of the ``rewards`` and ``rating_refit`` jobs.

``rewards``: read the task's current labels, weights and ratings in one transaction (the
episode_reward revisions first), re-fit the ratings (unless ``refit`` is false), compute R
and its breakdown per labeled episode (``backend.rewards.assemble``), the per-frame track
of each episode with R at its recorded frames (a task) or at the frames a VN dataset
selected (a dataset), write ``rewards.parquet``, ``manifest.json`` and the plots in a
staging folder, fsync them, and hand `run_job` a publish step that, in the transaction
that marks the job succeeded, renames the folder to ``artifacts/rewards/{id}``, registers
its ``reward_artifact`` row, upserts the ``episode_reward`` rows and stores the re-fitted
ratings. Killed at any point, it leaves either nothing visible or the whole artifact; the
next attempt of the same job writes the same one.

``rating_refit``: re-fit the task's ratings over all current comparisons and store them
(method "bt") in the final transaction; no artifact.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend import __version__
from backend.db import session_scope, utcnow
from backend.fleet.models import Task
from backend.rewards import repository, shaping
from backend.rewards.assemble import (
    Assessment,
    EpisodeInputs,
    assess,
    episode_track,
    snapshot_hash,
)
from backend.rewards.fusion import check_weights
from backend.rewards.models import RewardArtifact
from backend.rewards.ratings import Rating, rescale
from backend.rewards.repository import RewardRow, TaskInputs
from workers.datasets.publish import make_durable, publish_dir, staging_dir
from workers.rewards import plots
from workers.rewards.artifact import (
    FORMAT,
    REWARDS_SUBDIR,
    EpisodeTrack,
    artifact_id_for,
    snapshot_digest,
    write_manifest,
    write_rewards_parquet,
)
from workers.rewards.frames import Frames, dataset_frames, per_frame, recorded_frames
from workers.rewards.refit import Refit, refit_task
from workers.runtime import JobContext, JobInputError, JobOutcome

# Share of the progress bar per step: reading labels and re-fitting, the tracks, the rest.
READ_SHARE, TRACKS_SHARE = 0.1, 0.7


def _read(
    ctx: JobContext, episode_ids: list[str] | None
) -> tuple[Task, int, dict[str, float], TaskInputs]:
    task_id = int(ctx.params["task_id"])
    for db in session_scope(ctx.sessions):
        task = db.get(Task, task_id)
        if task is None:
            raise JobInputError(f"task {ctx.params.get('task')!r} no longer exists")
        version, weights, _ = repository.current_weights(db, task_id)
        inputs = repository.load_task_inputs(db, task_id, list(task.subtasks), episode_ids)
    return task, version, check_weights(weights), inputs


def _ratings(inputs: TaskInputs, refit: Refit | None) -> tuple[dict[str, Rating], dict[str, int]]:
    if refit is not None:
        return refit.ratings, dict(refit.counts)
    ratings = {e: r for e, (r, _, _) in inputs.ratings.items()}
    return ratings, {e: n for e, (_, n, _) in inputs.ratings.items()}


def run_reward_job(ctx: JobContext) -> JobOutcome:
    """Compute and publish the rewards of the job's task or dataset (module docstring)."""
    params = ctx.params
    storage = ctx.settings.storage_dir
    width_s = float(params.get("width_s", shaping.DEFAULT_WIDTH_S))
    dataset_id = params.get("dataset_id")
    ctx.report(0.0, "reading labels", force=True)
    selected: dict[str, Frames] | None = None
    if dataset_id is not None:
        try:
            selected = dataset_frames(storage, str(params["dataset_path"]))
        except (OSError, ValueError) as exc:
            raise JobInputError(f"dataset {dataset_id} cannot be read: {exc}") from None
    task, version, weights, inputs = _read(ctx, None if selected is None else list(selected))
    refit = refit_task(inputs.comparisons, inputs.ratings) if params.get("refit", True) else None
    ratings, counts = _ratings(inputs, refit)

    labeled = [e for e in inputs.episodes.values() if e.labeled]
    if not labeled:
        raise JobInputError(
            f"no episode of {task.name}{' in dataset ' + dataset_id if dataset_id else ''} "
            "has a current label"
        )
    assessed: dict[str, Assessment] = {
        e.episode_id: assess(
            e,
            subtasks=inputs.subtasks,
            rubrics=inputs.rubrics,
            rating=ratings.get(e.episode_id),
            comparisons=counts.get(e.episode_id, 0),
            weights=weights,
        )
        for e in labeled
    }

    artifact_id = artifact_id_for(ctx.job_id)
    root = ctx.settings.artifacts_dir / REWARDS_SUBDIR
    staging = staging_dir(root, artifact_id, ctx.attempt)
    try:
        tracks, without_track = _tracks(ctx, labeled, assessed, selected, width_s)
        manifest, rows = _write(
            ctx,
            staging,
            task,
            version,
            weights,
            width_s,
            inputs,
            assessed,
            ratings,
            counts,
            tracks,
            without_track,
            refit,
        )
        make_durable(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    final = root / artifact_id
    relative = final.relative_to(storage).as_posix()
    frame_count = sum(int(t.t_s.shape[0]) for t in tracks)
    summary = {k: v for k, v in manifest.items() if k not in ("episodes", "without_track")}
    summary["without_track"] = len(without_track)

    def publish(db: Session) -> None:
        publish_dir(staging, final)
        artifact = repository.register_artifact(
            db,
            RewardArtifact(
                id=artifact_id,
                job_id=ctx.job_id,
                task_id=task.id,
                dataset_id=dataset_id,
                path=relative,
                episode_count=len(rows),
                frame_count=frame_count,
                weights_version=version,
                manifest=summary,
                created_at=utcnow(),
            ),
        )
        repository.store_rewards(
            db,
            task.id,
            rows,
            weights_version=version,
            artifact_id=artifact.id,
            computed_at=utcnow(),
        )
        if refit is not None:
            repository.store_refit(db, task.id, refit.rows)

    rewarded = [a.reward for a in assessed.values() if a.reward is not None]
    result = {
        "artifact_id": artifact_id,
        "path": relative,
        "task": task.name,
        "dataset_id": dataset_id,
        "episodes": len(rows),
        "rewarded": len(rewarded),
        "tracks": len(tracks),
        "frames": frame_count,
        "weights_version": version,
        "mean_reward": round(sum(rewarded) / len(rewarded), 4) if rewarded else None,
    }
    return JobOutcome(
        result=result, publish=publish, discard=lambda: shutil.rmtree(staging, ignore_errors=True)
    )


def _tracks(
    ctx: JobContext,
    labeled: list[EpisodeInputs],
    assessed: Mapping[str, Assessment],
    selected: Mapping[str, Frames] | None,
    width_s: float,
) -> tuple[list[EpisodeTrack], list[dict[str, str]]]:
    """The track of every episode with R, at the dataset's frames or its recorded ones;
    and the episodes with R but no frames, with why."""
    ctx.report(READ_SHARE, f"{len(labeled)} labeled episodes; computing tracks", force=True)
    tracks: list[EpisodeTrack] = []
    without_track: list[dict[str, str]] = []
    with_reward = [e for e in labeled if assessed[e.episode_id].reward is not None]
    for k, episode in enumerate(with_reward):
        if selected is not None:
            frames: Frames | str = selected[episode.episode_id]
        else:
            frames = recorded_frames(
                ctx.settings.storage_dir,
                episode.file_path,
                episode.trim_start_s,
                episode.trim_end_s,
            )
        if isinstance(frames, str):
            without_track.append({"episode_id": episode.episode_id, "reason": frames})
        else:
            a = assessed[episode.episode_id]
            r_prog, r = per_frame(frames, lambda t, a=a: episode_track(a, t, width_s=width_s))
            tracks.append(
                EpisodeTrack(episode.episode_id, frames.frame_index, frames.t_s, r_prog, r)
            )
        done = (k + 1) / len(with_reward)
        ctx.report(
            READ_SHARE + TRACKS_SHARE * done, f"tracks of {k + 1} of {len(with_reward)} episodes"
        )
    return tracks, without_track


def _write(
    ctx: JobContext,
    staging: Path,
    task: Task,
    version: int,
    weights: Mapping[str, float],
    width_s: float,
    inputs: TaskInputs,
    assessed: Mapping[str, Assessment],
    ratings: Mapping[str, Rating],
    counts: Mapping[str, int],
    tracks: list[EpisodeTrack],
    without_track: list[dict[str, str]],
    refit: Refit | None,
) -> tuple[dict[str, Any], list[RewardRow]]:
    """The files of the artifact, in ``staging``; returns the manifest and the rows to store."""
    write_rewards_parquet(staging / "rewards.parquet", tracks)
    frames_of = {t.episode_id: int(t.t_s.shape[0]) for t in tracks}
    episodes, rows = [], []
    for episode_id, a in assessed.items():
        episode = inputs.episodes[episode_id]
        digest = snapshot_hash(episode, version)
        rating = ratings.get(episode_id)
        episodes.append(
            {
                "episode_id": episode_id,
                "R": a.reward,
                "breakdown": a.breakdown,
                "rating": None
                if rating is None
                else {
                    "mu": rating.mu,
                    "sigma": rating.sigma,
                    "comparisons": counts.get(episode_id, 0),
                },
                "frames": frames_of.get(episode_id, 0),
                "snapshot_hash": digest,
                "labels": episode.label_ids(),
            }
        )
        rows.append(RewardRow(episode_id, a.reward, a.breakdown, digest, episode.revision))
    params = ctx.params
    manifest: dict[str, Any] = {
        "format": FORMAT,
        "dfactory_version": __version__,
        "job_id": ctx.job_id,
        "artifact_id": artifact_id_for(ctx.job_id),
        "created_at": utcnow().isoformat(),
        "task": task.name,
        "task_id": task.id,
        "dataset_id": params.get("dataset_id"),
        "frames": "dataset" if params.get("dataset_id") else "recorded",
        "weights": {"version": version, "weights": dict(weights)},
        "parameters": {
            "width_s": width_s,
            "bump_share": shaping.DEFAULT_BUMP_SHARE,
            "max_down_share": shaping.MAX_DOWN_SHARE,
            "R_max": shaping.R_MAX,
            "rating_scale": 1.0,
            "ratings": "bt re-fit" if refit is not None else "stored",
        },
        "counts": {
            "episodes": len(episodes),
            "rewarded": sum(1 for e in episodes if e["R"] is not None),
            "tracks": len(tracks),
            "comparisons": len(inputs.comparisons),
        },
        "label_snapshot_hash": snapshot_digest(episodes),
        "files": {
            "rewards": "rewards.parquet",
            "plots": [
                "reward_distribution.png",
                "value_curves.png",
                "episode_track.png",
                "rating_ladder.png",
            ],
        },
        "episodes": episodes,
        "without_track": without_track,
    }
    write_manifest(staging / "manifest.json", manifest)
    ctx.report(READ_SHARE + TRACKS_SHARE, "drawing the plots", force=True)
    _plots(staging, task.name, assessed, tracks, ratings)
    return manifest, rows


def _plots(
    staging: Path,
    title: str,
    assessed: Mapping[str, Assessment],
    tracks: list[EpisodeTrack],
    ratings: Mapping[str, Rating],
) -> None:
    rewards = [a.reward for a in assessed.values() if a.reward is not None]
    plots.reward_distribution_png(staging / "reward_distribution.png", rewards, title=title)
    curves = [
        plots.Curve(
            t.episode_id,
            float(assessed[t.episode_id].reward or 0.0),
            t.t_s,
            t.r_prog,
            t.r,
            [(th.t_s, th.up) for th in assessed[t.episode_id].thumbs],
        )
        for t in tracks
    ]
    plots.value_curves_png(staging / "value_curves.png", curves, title=title)
    plots.episode_track_png(staging / "episode_track.png", plots.pick_episode(curves), title=title)
    rated = [r for e, r in ratings.items() if e in assessed]
    mu = [r.mu for r in rated]
    sigma = [r.sigma for r in rated]
    plots.rating_ladder_png(
        staging / "rating_ladder.png",
        rescale([m for m in mu]).tolist(),
        rescale([m - 1.96 * s for m, s in zip(mu, sigma, strict=True)]).tolist(),
        rescale([m + 1.96 * s for m, s in zip(mu, sigma, strict=True)]).tolist(),
        title=title,
    )


def run_refit_job(ctx: JobContext) -> JobOutcome:
    """Re-fit the task's ratings over all current comparisons and store them."""
    task_id = int(ctx.params["task_id"])
    ctx.report(0.0, "reading comparisons", force=True)
    for db in session_scope(ctx.sessions):
        task = db.get(Task, task_id)
        if task is None:
            raise JobInputError(f"task {ctx.params.get('task')!r} no longer exists")
        comparisons = repository.task_comparisons(db, task_id)
        stored = repository.task_ratings(db, task_id)
    ctx.report(0.2, f"re-fitting {len(comparisons)} comparisons", force=True)
    refit = refit_task(comparisons, stored)

    def publish(db: Session) -> None:
        repository.store_refit(db, task_id, refit.rows)

    result = {
        "task": task.name,
        "episodes": len(refit.rows),
        "comparisons": len(comparisons),
    }
    return JobOutcome(result=result, publish=publish)
