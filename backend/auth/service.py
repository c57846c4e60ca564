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
from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from backend.auth.models import ApiToken, Role, User, UserSession
from backend.db import utcnow, write_at_commit
from kit.errors import Conflict, Forbidden, InvalidInput, NotAuthenticated, NotFound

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


def count_active_api_tokens(db: Session, user_id: int) -> int:
    """Tokens of the user that are neither revoked nor expired."""
    query = select(func.count()).where(
        ApiToken.user_id == user_id,
        ApiToken.revoked_at.is_(None),
        or_(ApiToken.expires_at.is_(None), ApiToken.expires_at > utcnow()),
    )
    return db.scalar(query) or 0


def create_api_token(
    db: Session,
    user: User,
    name: str,
    *,
    expires_at: dt.datetime | None = None,
    cap: int | None = None,
) -> tuple[str, ApiToken]:
    """Create a bearer token for ``user``. Returns (the secret, shown once; the row).

    Raises:
        Conflict: the user already holds ``cap`` active tokens.
    """
    if cap is not None:
        active = count_active_api_tokens(db, user.id)
        if active >= cap:
            raise Conflict(
                f"{user.username} already has {active} active API tokens, the most allowed; "
                "revoke one (DELETE /api/auth/tokens/{id}) first",
                detail={"active_tokens": active, "limit": cap},
            )
    raw = TOKEN_PREFIX + secrets.token_urlsafe(32)
    token = ApiToken(
        user_id=user.id,
        name=name,
        prefix=raw[:10],
        token_hash=digest(raw),
        expires_at=expires_at,
    )
    db.add(token)
    db.flush()
    return raw, token


def resolve_api_token(db: Session, raw: str) -> tuple[User, ApiToken]:
    """The user and row of a bearer token.

    Raises:
        NotAuthenticated: unknown, revoked or expired token, or a deactivated user.
    """
    token = db.scalar(select(ApiToken).where(ApiToken.token_hash == digest(raw)))
    if token is None or token.revoked_at is not None:
        raise NotAuthenticated("invalid or revoked API token")
    now = utcnow()
    if token.expires_at is not None and token.expires_at <= now:
        raise NotAuthenticated(
            f"API token expired at {token.expires_at.isoformat()}; create a new one",
            detail={"expired_at": token.expires_at.isoformat()},
        )
    user = db.get(User, token.user_id)
    if user is None or not user.is_active:
        raise NotAuthenticated("invalid or revoked API token")
    # Written at most once a minute: a write per request would serialize every API call
    # on SQLite's single writer. And at commit: set now, the request's next query would
    # flush it and hold that writer's lock for the rest of the request.
    if token.last_used_at is None or now - token.last_used_at > dt.timedelta(seconds=60):
        write_at_commit(db, lambda: setattr(token, "last_used_at", now))
    return user, token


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
    keep_session_id: int | None = None,
) -> User:
    """Change a user. Deactivating revokes every session and token (reactivating revives
    none); a new password revokes them too, but ``keep_session_id`` (the caller's own)."""
    if roles is not None:
        user.roles = validate_roles(roles)
    if is_active is not None:
        user.is_active = is_active
        if not is_active:
            revoke_credentials(db, user.id)
    if display_name is not None:
        user.display_name = display_name
    if password is not None:
        user.password_hash = hash_password(password)
        revoke_credentials(db, user.id, keep_session_id=keep_session_id)
    db.flush()
    return user


def revoke_credentials(
    db: Session, user_id: int, *, keep_session_id: int | None = None
) -> tuple[int, int]:
    """Revoke the user's open sessions (but ``keep_session_id``) and all their API tokens.

    Returns (sessions revoked, tokens revoked).
    """
    now = utcnow()
    open_sessions = select(UserSession).where(
        UserSession.user_id == user_id, UserSession.revoked_at.is_(None)
    )
    if keep_session_id is not None:
        open_sessions = open_sessions.where(UserSession.id != keep_session_id)
    sessions = db.scalars(open_sessions).all()
    tokens = db.scalars(
        select(ApiToken).where(ApiToken.user_id == user_id, ApiToken.revoked_at.is_(None))
    ).all()
    for session in sessions:
        session.revoked_at = now
    for token in tokens:
        token.revoked_at = now
    db.flush()
    return len(sessions), len(tokens)


def change_password(
    db: Session, user: User, *, current: str, new: str, keep_session_id: int | None
) -> tuple[int, int]:
    """Set a user's own password; their other sessions and all their tokens are revoked.

    Returns (sessions revoked, tokens revoked).

    Raises:
        Forbidden: ``current`` is not the user's password (nothing changes).
        InvalidInput: ``new`` is the current password.
    """
    if not _password_hash.verify(current, user.password_hash):
        raise Forbidden("the current password is wrong; nothing was changed")
    if new == current:
        raise InvalidInput(
            "the new password is the current one; choose another",
            detail={"field": "new_password"},
        )
    user.password_hash = hash_password(new)
    return revoke_credentials(db, user.id, keep_session_id=keep_session_id)
