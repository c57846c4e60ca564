"""App-wide dependencies: the DB session (committed here, once per request), settings, Redis.

On SQLite a request that changes state first takes one of the app's write slots, waiting in
the event loop, not in a thread. Its thread may then wait for its turn at SQLite's one
writer (``backend.sqlite_writers``), and the writer holding the lock needs a thread of the
same pool to build its response before it commits; with fewer slots than threads, waiting
writers can never take every thread from it. Routes of a ``CommitOnReturnRoute`` router
commit before that, as their endpoint returns, so they hold the lock for their writes alone.
"""

from __future__ import annotations

import asyncio
import functools
import inspect
from collections.abc import AsyncIterator, Callable, Iterator
from typing import Annotated, Any

import anyio.to_thread
import redis
from fastapi import Depends, Request
from fastapi.routing import APIRoute
from sqlalchemy.orm import Session
from starlette.requests import HTTPConnection

from backend.config import Settings

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def on_commit(db: Session, action: Callable[[], None]) -> None:
    """Run ``action`` once the request's transaction has committed (never if it rolls back).

    Used for side effects others must only see after the rows exist: Redis control
    messages, notifications, job enqueues.
    """
    db.info.setdefault("after_commit", []).append(action)


def _write_slots(request: HTTPConnection) -> asyncio.Semaphore | None:
    """The app's write slots: half the API's threads on SQLite, None (no limit) elsewhere."""
    state = request.app.state
    if not hasattr(state, "write_slots"):
        threads = int(anyio.to_thread.current_default_thread_limiter().total_tokens)
        sqlite = state.engine.dialect.name == "sqlite"
        state.write_slots = asyncio.Semaphore(max(1, threads // 2)) if sqlite else None
    slots: asyncio.Semaphore | None = state.write_slots
    return slots


async def write_slot(request: HTTPConnection) -> AsyncIterator[None]:
    """Hold a write slot for a state-changing request, until after its commit."""
    slots = _write_slots(request)
    if slots is None or request.scope.get("method", "GET") in SAFE_METHODS:
        yield
        return
    async with slots:
        yield


def get_db(
    request: HTTPConnection, _slot: Annotated[None, Depends(write_slot, scope="function")]
) -> Iterator[Session]:
    session: Session = request.app.state.session_factory()
    try:
        yield session
        session.commit()
        for action in session.info.pop("after_commit", []):
            action()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def _commit_on_return(endpoint: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(endpoint)
    def run(*args: Any, **kwargs: Any) -> Any:
        result = endpoint(*args, **kwargs)
        for value in kwargs.values():
            if isinstance(value, Session):
                value.commit()
        return result

    return run


class CommitOnReturnRoute(APIRoute):
    """A route whose plain ``def`` endpoint commits the request's session as it returns,
    in its own thread, rather than after its response is validated (another trip through
    the event loop and the thread pool): on SQLite its write lock is held for its writes
    alone. ``get_db`` still runs the after-commit actions, and rolls back when the endpoint
    raises. ``APIRouter(route_class=CommitOnReturnRoute)`` makes a router's routes so."""

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        plain = not (
            inspect.iscoroutinefunction(endpoint)
            or inspect.isgeneratorfunction(endpoint)
            or inspect.isasyncgenfunction(endpoint)
        )
        super().__init__(path, _commit_on_return(endpoint) if plain else endpoint, **kwargs)


def get_settings_dep(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_redis(request: Request) -> redis.Redis:
    client: redis.Redis = request.app.state.redis
    return client


# scope="function": commit before the response is sent, so a client that reads right after
# a write always sees it.
SessionDep = Annotated[Session, Depends(get_db, scope="function")]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
RedisDep = Annotated[redis.Redis, Depends(get_redis)]
