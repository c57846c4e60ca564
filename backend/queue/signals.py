"""What the queue tells the fleet and the tutors, over Redis (sent only after commits)."""

from __future__ import annotations

from typing import Any

import orjson
import redis

from sim_fleet import bus


def user_channel(user_id: int) -> str:
    return f"user:{user_id}:events"


def send_control(client: redis.Redis, robot_id: str, kind: str, **body: Any) -> None:
    bus.send_control(client, robot_id, kind, **body)


def notify_user(client: redis.Redis, user_id: int, message: dict[str, Any]) -> None:
    client.publish(user_channel(user_id), orjson.dumps(message))
