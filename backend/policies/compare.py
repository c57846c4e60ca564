"""``GET /api/policies/compare``: policies' newest evaluations side by side (staff).

Registered before the registry's router, so ``/policies/compare`` is not read as a policy id.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from backend.auth.dependencies import SupervisorOnly
from backend.dependencies import SessionDep
from backend.policies import evaluation

router = APIRouter(prefix="/api", tags=["policies"])


@router.get(
    "/policies/compare",
    response_model=evaluation.PolicyComparison,
    responses={404: {"description": "one of the ids names no policy"}},
)
def compare_policies(
    _: SupervisorOnly,
    db: SessionDep,
    ids: Annotated[
        str,
        Query(min_length=1, max_length=1000, description="comma-separated policy ids, 1 to 12"),
    ],
    task: Annotated[
        str | None, Query(min_length=1, max_length=64, description="only evaluations on it")
    ] = None,
) -> evaluation.PolicyComparison:
    """Each policy's newest evaluation: success rate with its 95 % Wilson interval, subtask
    completion rates and median time to success, in the order of ``ids``."""
    return evaluation.compare_policies(db, evaluation.parse_ids(ids), task)
