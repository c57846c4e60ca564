"""Dependencies of the job endpoints: the Celery app that job messages are sent with."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request


def get_celery(request: Request) -> Any:
    return request.app.state.celery


CeleryDep = Annotated[Any, Depends(get_celery)]
