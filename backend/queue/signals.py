"""What the queue tells the fleet and the tutors, over Redis (sent only after commits).

Two channels per user: ``user:{id}:events`` is the tutor protocol's server messages, relayed
as they are to the user's teleop sockets; ``user:{id}:credentials`` tells every replica's
sockets of that user that a credential ended (``backend.auth.revocation``).
"""

from __future__ import annotations

from typing import Any

import orjson
import redis

from sim_fleet import bus


def user_channel(user_id: int) -> str:
    return f"user:{user_id}:events"


def credentials_channel(user_id: int) -> str:
    return f"user:{user_id}:credentials"


def send_control(client: redis.Redis, robot_id: str, kind: str, **body: Any) -> None:
    bus.send_control(client, robot_id, kind, **body)


def notices_key(user_id: int) -> str:
    return f"user:{user_id}:notices"


# A kept notice waits this long for the user's next socket, at most this many per user.
NOTICE_KEEP_S = 24 * 3600
MAX_NOTICES = 20


def notify_user(
    client: redis.Redis, user_id: int, message: dict[str, Any], *, keep: bool = False
) -> None:
    """Publish ``message`` to the user's open sockets.

    With ``keep``, a message no socket received (the user is offline: when a disconnected
    tutor's grace runs out, for one) is kept for their next socket, which `take_notices`
    hands it to on connect.
    """
    raw = orjson.dumps(message)
    received = int(client.publish(user_channel(user_id), raw))  # type: ignore[arg-type]
    if keep and received == 0:
        key = notices_key(user_id)
        pipe = client.pipeline(transaction=True)
        pipe.rpush(key, raw)
        pipe.ltrim(key, -MAX_NOTICES, -1)
        pipe.expire(key, NOTICE_KEEP_S)
        pipe.execute()


def take_notices(client: redis.Redis, user_id: int) -> list[dict[str, Any]]:
    """The kept messages of a user, oldest first, removed so each is delivered once."""
    pipe = client.pipeline(transaction=True)
    pipe.lrange(notices_key(user_id), 0, -1)
    pipe.delete(notices_key(user_id))
    kept, _ = pipe.execute()
    return [orjson.loads(raw) for raw in kept]


def notify_credentials(client: redis.Redis, user_id: int, message: dict[str, Any]) -> None:
    client.publish(credentials_channel(user_id), orjson.dumps(message))
