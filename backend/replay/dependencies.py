"""The replay store of this API process, built in the app's lifespan."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from backend.replay.service import ReplayStore


def get_replay_store(request: Request) -> ReplayStore:
    store: ReplayStore = request.app.state.replay
    return store


ReplayStoreDep = Annotated[ReplayStore, Depends(get_replay_store)]
