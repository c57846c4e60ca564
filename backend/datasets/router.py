"""Dataset endpoints: the datasets jobs have published, with their manifests (staff)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query

from backend.auth.dependencies import Staff
from backend.datasets import service
from backend.datasets.schemas import DatasetDetail, DatasetPublic, DatasetsPublic
from backend.dependencies import SessionDep
from kit.pagination import PageParams, page_params

router = APIRouter(prefix="/api", tags=["datasets"])
Page = Annotated[PageParams, Depends(page_params)]


@router.get(
    "/datasets", response_model=DatasetsPublic, responses={404: {"description": "no such task"}}
)
def list_datasets(
    _: Staff,
    db: SessionDep,
    page: Page,
    task: Annotated[str | None, Query(description="only datasets of this task")] = None,
    job_id: Annotated[str | None, Query(description="only the dataset of this job")] = None,
) -> DatasetsPublic:
    rows, total = service.list_datasets(db, page, task=task, job_id=job_id)
    return DatasetsPublic(items=[DatasetPublic.model_validate(d) for d in rows], total=total)


@router.get("/datasets/{dataset_id}", response_model=DatasetDetail)
def get_dataset(dataset_id: str, _: Staff, db: SessionDep) -> DatasetDetail:
    return DatasetDetail.model_validate(service.get_dataset(db, dataset_id))
