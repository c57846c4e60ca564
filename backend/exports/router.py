"""Export downloads: an export job's LeRobot dataset as one tarball (staff)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse

from backend.auth.dependencies import Staff
from backend.dependencies import SessionDep, SettingsDep
from backend.exports import service

router = APIRouter(prefix="/api", tags=["exports"])


@router.get(
    "/exports/{job_id}/download",
    response_class=FileResponse,
    responses={
        200: {"content": {"application/gzip": {}}, "description": "the export as .tar.gz"},
        409: {"description": "the export job has not succeeded"},
    },
)
def download_export(job_id: str, _: Staff, db: SessionDep, settings: SettingsDep) -> FileResponse:
    path = service.export_tarball(db, settings.storage_dir, job_id)
    return FileResponse(path, media_type="application/gzip", filename=f"lerobot-{job_id}.tar.gz")
