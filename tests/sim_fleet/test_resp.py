"""The raw RESP connections of the hot paths, against a real Redis."""

from __future__ import annotations

import time

import pytest
import redis

from sim_fleet import resp


def test_endpoints_come_from_urls_and_clients() -> None:
    assert resp.Endpoint.from_url("redis://10.0.0.5:6380/2") == resp.Endpoint("10.0.0.5", 6380)
    secured = resp.Endpoint.from_url("rediss://user:p%40ss@cache.example:6390/0")
    assert (secured.username, secured.password, secured.tls) == ("user", "p@ss", True)
    assert secured.handshake() == [resp.command("AUTH", "user", "p@ss")]
    assert resp.Endpoint.from_url("unix:///run/redis.sock").path == "/run/redis.sock"
    client = redis.Redis.from_url("redis://:secret@127.0.0.1:6399/0")
    assert resp.Endpoint.from_client(client) == resp.Endpoint("127.0.0.1", 6399, password="secret")
    with pytest.raises(ValueError, match="unsupported Redis URL scheme 'http'"):
        resp.Endpoint.from_url("http://127.0.0.1:6379")


def test_a_subscription_drains_every_message_without_waiting(
    redis_url: str, redis_client: redis.Redis
) -> None:
    subscription = resp.PubSubSocket(resp.Endpoint.from_url(redis_url), ["robot:s00-r*:cmd"])
    subscription.connect()
    try:
        assert list(subscription.drain()) == []
        payloads = [bytes([k]) * (k * 1000) for k in range(1, 40)]  # spans several reads
        for k, payload in enumerate(payloads):
            redis_client.publish(f"robot:s00-r{k:03d}:cmd", payload)
        redis_client.publish("robot:s01-r000:cmd", b"another shard's")
        time.sleep(0.1)
        received = list(subscription.drain())
        assert [data for _, data in received] == payloads
        assert received[3][0] == b"robot:s00-r003:cmd"
    finally:
        subscription.close()


def test_publishes_on_the_wire_reach_subscribers(redis_url: str, redis_client: redis.Redis) -> None:
    pubsub = redis_client.pubsub(ignore_subscribe_messages=True)
    pubsub.subscribe("robot:s00-r000:state")
    time.sleep(0.05)
    sock = resp.open_socket(resp.Endpoint.from_url(redis_url))
    try:
        sock.sendall(resp.command("CLIENT", "REPLY", "OFF"))
        sock.sendall(resp.publish(b"robot:s00-r000:state", b'{"seq": 1}') * 2)
        deadline = time.monotonic() + 2.0
        got = []
        while len(got) < 2 and time.monotonic() < deadline:
            message = pubsub.get_message(timeout=0.05)
            if message is not None:
                got.append(message["data"])
        assert got == [b'{"seq": 1}', b'{"seq": 1}']
    finally:
        sock.close()
        pubsub.close()
