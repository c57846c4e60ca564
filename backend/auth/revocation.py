"""The end of a credential, told to the sockets it opened on every API replica.

A WebSocket outlives the handshake that authenticated it, so revoking a browser session or
an API token must reach its open sockets too. Each revocation is published, after the
commit, as ``{"type": "revoked", "reason", …}`` on the user's credential channel
(``backend.queue.signals.credentials_channel``), which every replica's hub relays to the
sockets of that user. A socket also re-checks its credential now and then (``why_ended``),
so a message lost while Redis reconnected only delays the close.

Message fields, one of: ``session_id`` (one browser session), ``token_id`` (one API
token), ``all: true`` (every credential of the user, but ``except_session_id``).
"""

from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import redis
from sqlalchemy.orm import Session

from backend.auth.models import ApiToken, User, UserSession
from backend.db import utcnow
from backend.dependencies import on_commit
from backend.queue import signals

log = logging.getLogger("dfactory.auth")


@dataclass(frozen=True)
class Credential:
    """What authenticated a connection: a browser session or an API token of a user."""

    user_id: int
    session_id: int | None = None
    token_id: int | None = None
    expires_at: dt.datetime | None = None  # None: until revoked

    def ended_by(self, message: Mapping[str, Any]) -> bool:
        """Whether a credential-channel message revokes this credential."""
        if message.get("type") != "revoked":
            return False
        if message.get("all") is True:
            keep = message.get("except_session_id")
            return self.session_id is None or keep is None or keep != self.session_id
        if self.session_id is not None:
            return message.get("session_id") == self.session_id
        return self.token_id is not None and message.get("token_id") == self.token_id


def why_ended(db: Session, credential: Credential) -> str | None:
    """None while ``credential`` is valid, else why it is not (said in the close reason)."""
    user = db.get(User, credential.user_id)
    if user is None or not user.is_active:
        return "the account was deactivated"
    now = utcnow()
    if credential.session_id is not None:
        session = db.get(UserSession, credential.session_id)
        if session is None or session.revoked_at is not None:
            return "the session was logged out or revoked"
        if session.expires_at <= now:
            return "the session expired"
    if credential.token_id is not None:
        token = db.get(ApiToken, credential.token_id)
        if token is None or token.revoked_at is not None:
            return "the API token was revoked"
        if token.expires_at is not None and token.expires_at <= now:
            return "the API token expired"
    return None


def announce(
    db: Session,
    client: redis.Redis,
    user_id: int,
    *,
    reason: str,
    session_id: int | None = None,
    token_id: int | None = None,
    every: bool = False,
    except_session_id: int | None = None,
) -> None:
    """Publish a revocation once the request's transaction commits.

    ``every`` revokes all of the user's credentials but ``except_session_id``; otherwise
    give ``session_id`` or ``token_id``.
    """
    message: dict[str, Any] = {"type": "revoked", "reason": reason}
    if every:
        message.update({"all": True, "except_session_id": except_session_id})
    elif session_id is not None:
        message["session_id"] = session_id
    elif token_id is not None:
        message["token_id"] = token_id
    else:
        raise ValueError("announce needs session_id, token_id or every=True")

    def publish() -> None:
        try:
            signals.notify_credentials(client, user_id, message)
        except redis.RedisError as exc:
            # Committed already; the sockets' periodic re-check closes them instead.
            log.warning("could not publish a revocation for user %s: %s", user_id, exc)

    on_commit(db, publish)
