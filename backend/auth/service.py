"""Auth business rules: users, password checks, cookie sessions and API tokens.

Secrets (session cookies, API tokens) are random, shown to the client once and stored
only as SHA-256 digests, so a database dump cannot be replayed. Services ``flush()``;
the request dependency commits.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import secrets

from pwdlib import PasswordHash
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.auth.models import ApiToken, Role, User, UserSession
from backend.db import utcnow
from backend.kit.errors import Conflict, InvalidInput, NotFound

TOKEN_PREFIX = "dft_"
_password_hash = PasswordHash.recommended()
# Verifying against a fixed hash for unknown users keeps login timing uniform.
_DUMMY_HASH = _password_hash.hash("not-a-real-password")


def digest(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def hash_password(password: str) -> str:
    return _password_hash.hash(password)


def validate_roles(roles: list[str]) -> list[str]:
    valid = {r.value for r in Role}
    unknown = [r for r in roles if r not in valid]
    if unknown:
        raise InvalidInput(f"unknown role(s) {unknown}", detail={"expected": sorted(valid)})
    return sorted(set(roles))


def create_user(
    db: Session, *, username: str, password: str, roles: list[str], display_name: str = ""
) -> User:
    """Create a user. Raises Conflict if the username is taken, InvalidInput on bad roles."""
    if db.scalar(select(User).where(User.username == username)) is not None:
        raise Conflict(f"username {username!r} is taken")
    user = User(
        username=username,
        display_name=display_name or username,
        password_hash=hash_password(password),
        roles=validate_roles(roles),
    )
    db.add(user)
    db.flush()
    return user


def authenticate(db: Session, username: str, password: str) -> User | None:
    user = db.scalar(select(User).where(User.username == username))
    if user is None or not user.is_active:
        _password_hash.verify(password, _DUMMY_HASH)
        return None
    if not _password_hash.verify(password, user.password_hash):
        return None
    return user


def open_session(db: Session, user: User, *, ttl_s: int, user_agent: str) -> tuple[str, str]:
    """Start a browser session. Returns (cookie token, CSRF token)."""
    raw = secrets.token_urlsafe(32)
    csrf = secrets.token_urlsafe(24)
    db.add(
        UserSession(
            user_id=user.id,
            token_hash=digest(raw),
            csrf_token=csrf,
            user_agent=user_agent[:255],
            expires_at=utcnow() + dt.timedelta(seconds=ttl_s),
        )
    )
    db.flush()
    return raw, csrf


def resolve_session(db: Session, raw: str) -> tuple[User, UserSession] | None:
    row = db.scalar(select(UserSession).where(UserSession.token_hash == digest(raw)))
    if row is None or row.revoked_at is not None or row.expires_at <= utcnow():
        return None
    user = db.get(User, row.user_id)
    if user is None or not user.is_active:
        return None
    return user, row


def revoke_session(db: Session, row: UserSession) -> None:
    row.revoked_at = utcnow()
    db.flush()


def create_api_token(db: Session, user: User, name: str) -> tuple[str, ApiToken]:
    """Create a bearer token for ``user``. Returns (the secret, shown once; the row)."""
    raw = TOKEN_PREFIX + secrets.token_urlsafe(32)
    token = ApiToken(user_id=user.id, name=name, prefix=raw[:10], token_hash=digest(raw))
    db.add(token)
    db.flush()
    return raw, token


def resolve_api_token(db: Session, raw: str) -> User | None:
    token = db.scalar(select(ApiToken).where(ApiToken.token_hash == digest(raw)))
    if token is None or token.revoked_at is not None:
        return None
    user = db.get(User, token.user_id)
    if user is None or not user.is_active:
        return None
    now = utcnow()
    # Written at most once a minute: a write per request would serialize every API call
    # on SQLite's single writer.
    if token.last_used_at is None or now - token.last_used_at > dt.timedelta(seconds=60):
        token.last_used_at = now
    return user


def list_api_tokens(db: Session, user_id: int | None) -> list[ApiToken]:
    query = select(ApiToken).order_by(ApiToken.id)
    if user_id is not None:
        query = query.where(ApiToken.user_id == user_id)
    return list(db.scalars(query))


def revoke_api_token(db: Session, token_id: int, *, actor: User) -> ApiToken:
    """Revoke a token. Owners revoke their own; admins revoke anyone's."""
    token = db.get(ApiToken, token_id)
    if token is None or (token.user_id != actor.id and Role.admin not in actor.roles):
        raise NotFound(f"no API token with id {token_id}")
    if token.revoked_at is None:
        token.revoked_at = utcnow()
        db.flush()
    return token


def get_user(db: Session, user_id: int) -> User:
    user = db.get(User, user_id)
    if user is None:
        raise NotFound(f"no user with id {user_id}")
    return user


def list_users(db: Session, *, limit: int, offset: int) -> tuple[list[User], int]:
    from sqlalchemy import func

    total = db.scalar(select(func.count()).select_from(User)) or 0
    rows = db.scalars(select(User).order_by(User.id).limit(limit).offset(offset))
    return list(rows), total


def update_user(
    db: Session,
    user: User,
    *,
    roles: list[str] | None,
    is_active: bool | None,
    display_name: str | None,
    password: str | None,
) -> User:
    if roles is not None:
        user.roles = validate_roles(roles)
    if is_active is not None:
        user.is_active = is_active
        if not is_active:
            # A deactivated user loses every open browser session immediately.
            for row in db.scalars(select(UserSession).where(UserSession.user_id == user.id)):
                row.revoked_at = row.revoked_at or utcnow()
    if display_name is not None:
        user.display_name = display_name
    if password is not None:
        user.password_hash = hash_password(password)
    db.flush()
    return user
