"""Policy endpoints: the registry of trained policies, their evaluations and checkpoints.

Supervisors and admins read policies, evaluations and download checkpoints, deploy a policy
on robots and undeploy it (`backend.policies.deploy`); admins retire a policy and upload one
trained elsewhere (``dfactory train --url``). Training itself is
the ``train`` job (``POST /api/jobs``).
"""

from __future__ import annotations

import tempfile
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from backend.auth.dependencies import AdminOnly, SupervisorOnly
from backend.dependencies import CommitOnReturnRoute, RedisDep, SessionDep, SettingsDep
from backend.policies import deploy, service
from backend.policies import schemas as s
from backend.policies.models import PolicyStatus
from kit.errors import ContentTooLarge
from kit.pagination import PageParams, page_params

router = APIRouter(prefix="/api", tags=["policies"], route_class=CommitOnReturnRoute)
Page = Annotated[PageParams, Depends(page_params)]
TASK_HELP = "a task name, e.g. pick_place"
TAR_MEDIA = "application/x-tar"
# Upload bodies up to this size stay in memory; larger ones spill to a temporary file.
_SPOOL_BYTES = 8 << 20


@router.get(
    "/policies", response_model=s.PoliciesPublic, responses={404: {"description": "no such task"}}
)
def list_policies(
    _: SupervisorOnly,
    db: SessionDep,
    page: Page,
    task: Annotated[str | None, Query(max_length=64, description=TASK_HELP)] = None,
    status: Annotated[PolicyStatus | None, Query(description="active or retired")] = None,
) -> s.PoliciesPublic:
    """Policies, newest first, each with its newest evaluation."""
    return service.list_policies(db, page, task=task, status=status)


@router.get("/policies/{policy_id}", response_model=s.PolicyDetail)
def get_policy(policy_id: str, _: SupervisorOnly, db: SessionDep) -> s.PolicyDetail:
    """The policy with its configuration, metrics (per-epoch losses) and evaluations."""
    return service.policy_detail(db, service.get_policy(db, policy_id))


@router.get("/policies/{policy_id}/evaluations", response_model=s.EvaluationsPublic)
def list_evaluations(
    policy_id: str, _: SupervisorOnly, db: SessionDep, page: Page
) -> s.EvaluationsPublic:
    """The policy's evaluations, newest first, with their per-seed outcomes."""
    return service.list_evaluations(db, service.get_policy(db, policy_id), page)


@router.get(
    "/policies/{policy_id}/download",
    response_class=StreamingResponse,
    responses={200: {"content": {TAR_MEDIA: {}}, "description": "a tar of the checkpoint"}},
)
def download_policy(
    policy_id: str, _: SupervisorOnly, db: SessionDep, settings: SettingsDep
) -> StreamingResponse:
    """The checkpoint folder (weights, config.json, stats.json, metrics.json, loss.png) as
    an uncompressed tar under ``policy-{id}/``, streamed; ``LoadedPolicy.load`` reads the
    extracted folder."""
    policy = service.get_policy(db, policy_id)
    folder = service.checkpoint_dir(settings.storage_dir, policy)
    prefix = f"policy-{policy.id}"
    return StreamingResponse(
        service.tar_stream(folder, prefix),
        media_type=TAR_MEDIA,
        headers={"Content-Disposition": f'attachment; filename="{prefix}.tar"'},
    )


@router.post(
    "/policies/{policy_id}/retire",
    response_model=s.PolicyPublic,
    responses={409: {"description": "the policy is retired already"}},
)
def retire_policy(policy_id: str, _: AdminOnly, db: SessionDep) -> s.PolicyPublic:
    """Retire the policy: it keeps its files and evaluations, and shows as retired."""
    policy = service.retire_policy(db, service.get_policy(db, policy_id))
    return service.policy_detail(db, policy)


UPLOAD_BODY: dict[str, Any] = {
    "required": True,
    # Documented as octet-stream (what generic clients send); application/x-tar is read alike.
    "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
    "description": "a tar of the checkpoint folder (config.json, model.safetensors or "
    "model.pt, stats.json, metrics.json…), at the top level or in one folder; sent as "
    "application/octet-stream or application/x-tar",
}


@router.post(
    "/policies",
    response_model=s.PolicyDetail,
    status_code=201,
    openapi_extra={"requestBody": UPLOAD_BODY},
    responses={404: {"description": "no such task, dataset or reward artifact"}},
)
async def upload_policy(
    request: Request,
    principal: AdminOnly,
    db: SessionDep,
    settings: SettingsDep,
    name: Annotated[str | None, Query(min_length=1, max_length=128)] = None,
    task: Annotated[
        str | None, Query(max_length=64, description="when config.json names no task")
    ] = None,
    dataset_id: Annotated[
        str | None, Query(min_length=1, max_length=36, description="the dataset trained on")
    ] = None,
    reward_artifact_id: Annotated[str | None, Query(min_length=1, max_length=36)] = None,
) -> s.PolicyDetail:
    """Register a policy trained elsewhere (``dfactory train --url``): the body is a tar of
    its checkpoint folder; config.json is validated as the trainer's configuration."""
    meta = s.PolicyUpload(name=name, dataset_id=dataset_id, reward_artifact_id=reward_artifact_id)
    limit = settings.max_policy_upload_bytes
    with tempfile.SpooledTemporaryFile(max_size=_SPOOL_BYTES) as body:
        received = 0
        async for chunk in request.stream():
            received += len(chunk)
            if received > limit:
                raise ContentTooLarge(
                    f"a policy upload over {limit} bytes refused", detail={"max_bytes": limit}
                )
            await run_in_threadpool(body.write, chunk)
        body.seek(0)
        policy = await run_in_threadpool(
            service.register_upload,
            db,
            settings.storage_dir,
            settings.artifacts_dir,
            body,  # type: ignore[arg-type]
            meta,
            task_name=task,
            user=principal.user,
        )
        return await run_in_threadpool(service.policy_detail, db, policy)


@router.post(
    "/deployments/undeploy",
    response_model=s.UndeployResult,
    responses={409: {"description": "a robot that is not deployed"}},
)
def undeploy_policy(
    body: s.UndeployRequest, _: SupervisorOnly, redis_client: RedisDep
) -> s.UndeployResult:
    """Give deployed robots back to the tutors: the policy episode in progress ends (a
    failure, "undeployed") and each robot is idle for the queue again."""
    return deploy.undeploy(redis_client, body)


@router.post(
    "/policies/{policy_id}/deploy",
    response_model=s.DeployResult,
    responses={
        409: {"description": "retired policy, a robot that is not free, too few free robots"},
        422: {"description": "a task the policy was not trained on"},
    },
)
def deploy_policy(
    policy_id: str,
    body: s.DeployRequest,
    _: SupervisorOnly,
    db: SessionDep,
    redis_client: RedisDep,
    settings: SettingsDep,
) -> s.DeployResult:
    """Run the policy on robots (by id, or ``count`` idle ones): each is switched to policy
    mode, records policy episodes one after another and is driven by a policy runner
    (``dfactory pilot``). Only idle robots that no tutor holds can be deployed on."""
    policy = service.get_policy(db, policy_id)
    return deploy.deploy(
        db, redis_client, settings.storage_dir, policy, body, settings.heartbeat_timeout_s
    )


@router.get("/deployments", response_model=s.DeploymentsPublic)
def list_deployments(_: SupervisorOnly, redis_client: RedisDep) -> s.DeploymentsPublic:
    """Deployed robots with their policy and runner, and each runner's inference stats."""
    return deploy.list_deployments(redis_client)
