"""The moment counts of this API process, built in the app's lifespan."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from backend.leaderboards.moments import MomentStore


def get_moment_store(request: Request) -> MomentStore:
    store: MomentStore = request.app.state.moments
    return store


MomentStoreDep = Annotated[MomentStore, Depends(get_moment_store)]
