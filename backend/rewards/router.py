"""Reward endpoints: the rating ladder, versioned fusion weights, episode rewards with their
per-frame track, and the reward artifacts the ``rewards`` job publishes.

Staff (labelers, supervisors, admins) read ratings, weights, rewards and artifacts; the
ladder names each episode's tutor to supervisors and admins only (labelers judge blind).
A tutor reads the reward of their own episodes, nobody else's. Admins write weights.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query
from fastapi.responses import FileResponse

from backend.auth.dependencies import AdminOnly, AnyUser, Principal, Staff
from backend.auth.models import Role
from backend.dependencies import CommitOnReturnRoute, SessionDep, SettingsDep
from backend.episodes import service as episodes
from backend.fleet import service as fleet_service
from backend.rewards import schemas as s
from backend.rewards import service
from backend.rewards.dependencies import RewardJobsOnCommit
from kit.errors import NotFound
from kit.pagination import PageParams, page_params

router = APIRouter(prefix="/api", tags=["rewards"], route_class=CommitOnReturnRoute)
Page = Annotated[PageParams, Depends(page_params)]
TASK_HELP = "a task name, e.g. pick_place"
QC_ROLES = frozenset({Role.supervisor.value, Role.admin.value})
STAFF_ROLES = frozenset({Role.labeler.value, Role.supervisor.value, Role.admin.value})
NO_TASK: dict[int | str, dict[str, Any]] = {404: {"description": "no task of that name"}}


def _qc(principal: Principal) -> bool:
    return bool(QC_ROLES.intersection(principal.user.roles))


@router.get("/ratings", response_model=s.RatingsPublic, responses=NO_TASK)
def ratings(
    principal: Staff,
    db: SessionDep,
    page: Page,
    task: Annotated[str, Query(max_length=64, description=TASK_HELP)],
) -> s.RatingsPublic:
    """The task's rating ladder, strongest first: each compared episode's strength and
    standard error in logits and its score on [0, 10] with a 95 % interval. Supervisors and
    admins also see each episode's tutor."""
    row = fleet_service.get_task_by_name(db, task)
    return service.ratings_ladder(db, row, page, with_tutor=_qc(principal))


@router.get("/tasks/{task}/reward-weights", response_model=s.RewardWeightsPublic)
def get_reward_weights(task: str, _: Staff, db: SessionDep) -> s.RewardWeightsPublic:
    """The task's current fusion weights (version 1, the unit weights, until an admin
    writes one) and every stored version."""
    return service.weights_public(db, fleet_service.get_task_by_name(db, task))


@router.post(
    "/tasks/{task}/reward-weights",
    response_model=s.RewardWeightsPublic,
    status_code=201,
    responses={409: {"description": "another version was stored at the same moment"}},
    dependencies=[RewardJobsOnCommit],
)
def create_reward_weights(
    task: str, body: s.RewardWeightsCreate, principal: AdminOnly, db: SessionDep
) -> s.RewardWeightsPublic:
    """A new version of the task's weights. Rewards already computed keep their version
    and turn stale; the task's reward job runs again (debounced) with the new one."""
    row = fleet_service.get_task_by_name(db, task)
    return service.create_weights(db, row, body, principal.user.id)


@router.get("/episodes/{episode_id}/reward", response_model=s.EpisodeRewardPublic)
def episode_reward(
    episode_id: str,
    principal: AnyUser,
    db: SessionDep,
    settings: SettingsDep,
    track: Annotated[bool, Query(description="false: leave out the per-frame track")] = True,
) -> s.EpisodeRewardPublic:
    """The episode's latest R, its breakdown by label kind, whether labels or weights
    changed since, and its per-frame track (t_s, r_prog, r) from the artifact that computed
    it. Staff read any episode's; a tutor only their own."""
    episode, task = episodes.get_episode(db, episode_id)
    if not STAFF_ROLES.intersection(principal.user.roles) and episode.tutor_id != principal.user.id:
        raise NotFound(f"no episode with id {episode_id!r}")
    return service.episode_reward(db, episode, task, settings.storage_dir, with_track=track)


@router.get("/rewards", response_model=s.EpisodeRewardsPublic, responses=NO_TASK)
def list_rewards(
    _: Staff,
    db: SessionDep,
    page: Page,
    task: Annotated[str, Query(max_length=64, description=TASK_HELP)],
    stale: Annotated[bool | None, Query(description="only stale (true) or fresh (false)")] = None,
) -> s.EpisodeRewardsPublic:
    """The task's episode rewards, highest R first, those not computed yet last."""
    row = fleet_service.get_task_by_name(db, task)
    return service.list_rewards(db, row, page, stale=stale)


@router.get("/reward-artifacts", response_model=s.RewardArtifactsPublic, responses=NO_TASK)
def list_reward_artifacts(
    _: Staff,
    db: SessionDep,
    page: Page,
    task: Annotated[str | None, Query(max_length=64, description=TASK_HELP)] = None,
    job_id: Annotated[str | None, Query(max_length=36, description="the job that made it")] = None,
) -> s.RewardArtifactsPublic:
    """Published reward artifacts, newest first."""
    row = fleet_service.get_task_by_name(db, task) if task else None
    return service.list_artifacts(db, page, task=row, job_id=job_id)


@router.get("/reward-artifacts/{artifact_id}", response_model=s.RewardArtifactPublic)
def get_reward_artifact(artifact_id: str, _: Staff, db: SessionDep) -> s.RewardArtifactPublic:
    return service.artifact_public(service.get_artifact(db, artifact_id))


@router.get("/reward-artifacts/{artifact_id}/files/{name}", response_class=FileResponse)
def reward_artifact_file(
    artifact_id: str, name: s.ArtifactFile, _: Staff, db: SessionDep, settings: SettingsDep
) -> FileResponse:
    """One file of the artifact: rewards.parquet, manifest.json or one of the PNG plots."""
    row = service.get_artifact(db, artifact_id)
    path = service.artifact_file(settings.storage_dir, row, name)
    media = {"png": "image/png", "json": "application/json"}.get(
        name.rsplit(".", 1)[-1], "application/vnd.apache.parquet"
    )
    return FileResponse(path, media_type=media, filename=name)
