"""Job endpoints: submit and cancel (admins), read and list with progress (staff)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query

from backend.auth.dependencies import AdminOnly, Staff
from backend.dependencies import SessionDep
from backend.jobs import service
from backend.jobs.dependencies import CeleryDep
from backend.jobs.models import JobKind, JobStatus
from backend.jobs.schemas import JobPublic, JobsPublic, JobSubmit
from kit.pagination import PageParams, page_params

router = APIRouter(prefix="/api", tags=["jobs"])
Page = Annotated[PageParams, Depends(page_params)]


@router.post(
    "/jobs",
    response_model=JobPublic,
    status_code=201,
    responses={404: {"description": "the params name a task or episodes that do not exist"}},
)
def submit_job(
    body: JobSubmit, principal: AdminOnly, db: SessionDep, celery_app: CeleryDep
) -> JobPublic:
    job = service.submit_job(db, celery_app, principal.user, body.kind, body.params)
    return JobPublic.model_validate(job)


@router.get("/jobs", response_model=JobsPublic)
def list_jobs(
    _: Staff,
    db: SessionDep,
    page: Page,
    kind: Annotated[JobKind | None, Query(description="only jobs of this kind")] = None,
    status: Annotated[JobStatus | None, Query(description="only jobs in this state")] = None,
) -> JobsPublic:
    jobs, total = service.list_jobs(db, page, kind=kind, status=status)
    return JobsPublic(items=[JobPublic.model_validate(j) for j in jobs], total=total)


@router.get("/jobs/{job_id}", response_model=JobPublic)
def get_job(job_id: str, _: Staff, db: SessionDep) -> JobPublic:
    return JobPublic.model_validate(service.get_job(db, job_id))


@router.post(
    "/jobs/{job_id}/cancel",
    response_model=JobPublic,
    responses={409: {"description": "the job has already ended"}},
)
def cancel_job(job_id: str, principal: AdminOnly, db: SessionDep) -> JobPublic:
    return JobPublic.model_validate(service.cancel_job(db, job_id, principal.user))
