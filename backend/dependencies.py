"""App-wide dependencies: the DB session (committed here, once per request), settings, Redis."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated

import redis
from fastapi import Depends, Request
from sqlalchemy.orm import Session
from starlette.requests import HTTPConnection

from backend.config import Settings


def on_commit(db: Session, action: Callable[[], None]) -> None:
    """Run ``action`` once the request's transaction has committed (never if it rolls back).

    Used for side effects others must only see after the rows exist: Redis control
    messages, notifications, job enqueues.
    """
    db.info.setdefault("after_commit", []).append(action)


def get_db(request: HTTPConnection) -> Iterator[Session]:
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
