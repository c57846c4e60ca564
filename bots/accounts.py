"""Bot accounts, created directly in the configured database (a local admin action).

Bot tutors are ordinary users named ``bot-000``, ``bot-001``, … with the tutor role; bot
labelers ``bot-labeler-000``, … with the labeler role. Their password is derived from the
deployment's secret key, so the ``dfactory bot`` command can log them in over HTTP on every
run without storing a password anywhere. Alternatively a run mints one API token per bot
and revokes them all when it ends.
"""

from __future__ import annotations

import hashlib
import hmac
import multiprocessing
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from backend.auth import service as auth_service
from backend.auth.models import ApiToken, Role, User
from backend.db import make_engine, make_session_factory, session_scope
from bots.client import Credentials
from kit.errors import Conflict

BOT_ROLE = Role.tutor.value
TOKEN_NAME = "bot tutor run"
LABELER_ROLE = Role.labeler.value
LABELER_PREFIX = "bot-labeler"
LABELER_TOKEN_NAME = "bot labeler run"
_TITLES = {BOT_ROLE: "Bot tutor", LABELER_ROLE: "Bot labeler"}
# Password hashing (argon2) takes ~0.3 s per user; beyond this many new users the work is
# spread over one process per core.
PARALLEL_CREATE_ABOVE = 8


def bot_username(index: int, prefix: str = "bot") -> str:
    """The account name of bot number `index`, e.g. ``bot-007`` (``bot-labeler-007``)."""
    return f"{prefix}-{index:03d}"


def bot_password(secret_key: str, username: str) -> str:
    """The bot's password, derived from the deployment's secret key."""
    digest = hmac.new(secret_key.encode(), f"bot-password:{username}".encode(), hashlib.sha256)
    return digest.hexdigest()[:32]


def _create_users(
    database_url: str, secret_key: str, usernames: list[str], role: str = BOT_ROLE
) -> None:
    """Create each account unless it exists; safe against another process doing the same.

    Two ``dfactory bot`` runs started together both find ``bot-000`` missing and both
    insert it: the unique username lets one insert win and the other's fail (a Conflict
    when the winner committed first, else an IntegrityError at the flush or commit). The
    loser then finds the winner's row, which is the account it wanted (same name, same
    derived password).
    """
    engine = make_engine(database_url)
    try:
        factory = make_session_factory(engine)
        for username in usernames:
            try:
                for db in session_scope(factory):
                    auth_service.create_user(
                        db,
                        username=username,
                        password=bot_password(secret_key, username),
                        roles=[role],
                        display_name=f"{_TITLES.get(role, 'Bot')} {username.rsplit('-', 1)[-1]}",
                    )
            except (Conflict, IntegrityError):
                with factory() as db:
                    if db.scalar(select(User.id).where(User.username == username)) is None:
                        raise  # a different constraint failed: not the race
    finally:
        engine.dispose()


def ensure_bot_users(
    database_url: str,
    secret_key: str,
    count: int,
    *,
    role: str = BOT_ROLE,
    prefix: str = "bot",
) -> list[str]:
    """Create the missing accounts among ``{prefix}-000`` … with `role` and return all
    `count` names.

    Existing bot accounts are kept as they are (an admin may have deactivated one).
    """
    wanted = [bot_username(i, prefix) for i in range(count)]
    engine = make_engine(database_url)
    try:
        with make_session_factory(engine)() as db:
            existing = set(db.scalars(select(User.username).where(User.username.in_(wanted))))
    finally:
        engine.dispose()
    missing = [name for name in wanted if name not in existing]
    if len(missing) <= PARALLEL_CREATE_ABOVE:
        _create_users(database_url, secret_key, missing, role)
        return wanted
    workers = max(1, min(os.cpu_count() or 1, 8))
    chunks = [missing[k::workers] for k in range(workers)]
    # Spawned, not forked: a forked child inherits the caller's open sockets (a Celery
    # client's Redis connection) and its after-fork cleanup can block on them forever.
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=spawn) as pool:
        futures = [
            pool.submit(_create_users, database_url, secret_key, chunk, role) for chunk in chunks
        ]
        for future in futures:
            future.result()
    return wanted


def user_ids(database_url: str, usernames: Sequence[str]) -> dict[str, int]:
    """The database ids of these accounts, by username (missing ones are absent)."""
    engine = make_engine(database_url)
    try:
        with make_session_factory(engine)() as db:
            rows = db.execute(select(User.username, User.id).where(User.username.in_(usernames)))
            return {name: user_id for name, user_id in rows}
    finally:
        engine.dispose()


def password_credentials(secret_key: str, usernames: list[str]) -> list[Credentials]:
    """Credentials that log each bot in with its derived password."""
    return [Credentials(name, password=bot_password(secret_key, name)) for name in usernames]


def mint_tokens(
    database_url: str, usernames: list[str], token_name: str = TOKEN_NAME
) -> list[Credentials]:
    """One fresh API token per bot (revoke them with `revoke_tokens` when the run ends)."""
    engine = make_engine(database_url)
    try:
        credentials = []
        for db in session_scope(make_session_factory(engine)):
            rows = db.scalars(select(User).where(User.username.in_(usernames)))
            users = {user.username: user for user in rows}
            for name in usernames:
                raw, _ = auth_service.create_api_token(db, users[name], token_name)
                credentials.append(Credentials(name, token=raw))
        return credentials
    finally:
        engine.dispose()


def revoke_tokens(database_url: str, usernames: list[str], token_name: str = TOKEN_NAME) -> int:
    """Revoke every open bot-run token of these bots; returns how many were revoked."""
    engine = make_engine(database_url)
    try:
        revoked = 0
        for db in session_scope(make_session_factory(engine)):
            rows = db.execute(
                select(ApiToken, User)
                .join(User, User.id == ApiToken.user_id)
                .where(
                    User.username.in_(usernames),
                    ApiToken.name == token_name,
                    ApiToken.revoked_at.is_(None),
                )
            ).all()
            for token, owner in rows:
                auth_service.revoke_api_token(db, token.id, actor=owner)
                revoked += 1
        return revoked
    finally:
        engine.dispose()
