"""Redis' wire protocol (RESP2) for the two hot paths that bypass redis-py: pub/sub reads and
fire-and-forget publishes.

At full fleet load a shard reads about 3 000 commands a second and the API reads the states of
every driven robot; redis-py's pub/sub returns one message per call (with a timeout context
per call), which cost more than the work done with the message. Here a connection reads
whatever bytes the socket holds and hiredis (C) parses every complete reply in the buffer at
once. Publishes go over a ``CLIENT REPLY OFF`` connection so nobody waits for, or parses,
the subscriber count Redis would answer.

Raw connections speak RESP2 (no ``HELLO 3``), so pub/sub messages are plain arrays.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import ssl
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any
from urllib.parse import unquote, urlparse

import hiredis

log = logging.getLogger("dfactory.fleet")


def command(*parts: bytes | str | int) -> bytes:
    """One command as a RESP2 array of bulk strings."""
    encoded = [p if isinstance(p, bytes) else str(p).encode() for p in parts]
    head = b"*%d\r\n" % len(encoded)
    return head + b"".join(b"$%d\r\n%s\r\n" % (len(p), p) for p in encoded)


def publish(channel: bytes, payload: bytes) -> bytes:
    """``PUBLISH channel payload`` on the wire, without the per-argument encoding loop."""
    return b"*3\r\n$7\r\nPUBLISH\r\n$%d\r\n%s\r\n$%d\r\n%s\r\n" % (
        len(channel),
        channel,
        len(payload),
        payload,
    )


@dataclass(frozen=True)
class Endpoint:
    """Where and how to reach Redis, from a ``redis://``, ``rediss://`` or ``unix://`` URL."""

    host: str = "127.0.0.1"
    port: int = 6379
    path: str | None = None
    username: str | None = None
    password: str | None = None
    tls: bool = False

    @classmethod
    def from_url(cls, url: str) -> Endpoint:
        parsed = urlparse(url)
        if parsed.scheme not in ("redis", "rediss", "unix"):
            raise ValueError(f"unsupported Redis URL scheme {parsed.scheme!r} in {url!r}")
        username = unquote(parsed.username) if parsed.username else None
        password = unquote(parsed.password) if parsed.password else None
        if parsed.scheme == "unix":
            return cls(path=parsed.path, username=username, password=password)
        return cls(
            host=parsed.hostname or "127.0.0.1",
            port=parsed.port or 6379,
            username=username,
            password=password,
            tls=parsed.scheme == "rediss",
        )

    @classmethod
    def from_client(cls, client: Any) -> Endpoint:
        """The endpoint a redis-py client connects to."""
        kwargs = client.connection_pool.connection_kwargs
        common = {"username": kwargs.get("username"), "password": kwargs.get("password")}
        if kwargs.get("path"):
            return cls(path=kwargs["path"], **common)
        tls = "SSL" in client.connection_pool.connection_class.__name__
        return cls(
            host=kwargs.get("host", "127.0.0.1"),
            port=int(kwargs.get("port", 6379)),
            tls=tls,
            **common,
        )

    def handshake(self) -> list[bytes]:
        """Commands to send right after connecting (authentication), each answered ``+OK``."""
        if self.password is None:
            return []
        if self.username:
            return [command("AUTH", self.username, self.password)]
        return [command("AUTH", self.password)]


def _check_reply(reply: object) -> None:
    if isinstance(reply, hiredis.ReplyError):
        raise ConnectionError(f"Redis refused the connection: {reply}")


def open_socket(endpoint: Endpoint, timeout_s: float = 5.0) -> socket.socket:
    """A connected, authenticated blocking socket."""
    sock: socket.socket
    if endpoint.path is not None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(timeout_s)
        sock.connect(endpoint.path)
    else:
        sock = socket.create_connection((endpoint.host, endpoint.port), timeout=timeout_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if endpoint.tls:
            sock = ssl.create_default_context().wrap_socket(sock, server_hostname=endpoint.host)
    reader = hiredis.Reader()
    for request in endpoint.handshake():
        sock.sendall(request)
        reply: object = False
        while reply is False:
            data = sock.recv(65536)
            if not data:
                raise ConnectionError("Redis closed the connection during the handshake")
            reader.feed(data)
            reply = reader.gets()
        _check_reply(reply)
    return sock


class PubSubSocket:
    """A non-blocking pattern subscription for a loop that polls once per tick.

    `drain` returns every message that arrived since the last call without waiting. A lost
    connection is reopened (at most once a second) and resubscribed; messages published
    meanwhile are lost, which is right for latest-wins traffic.
    """

    def __init__(self, endpoint: Endpoint, patterns: list[str]) -> None:
        self.endpoint = endpoint
        self.patterns = patterns
        self._sock: socket.socket | None = None
        self._reader = hiredis.Reader()
        self._next_connect_s = 0.0
        self.reconnects = 0

    def connect(self) -> None:
        sock = open_socket(self.endpoint)
        sock.sendall(command("PSUBSCRIBE", *self.patterns))
        reader = hiredis.Reader()
        confirmed = 0
        while confirmed < len(self.patterns):
            data = sock.recv(65536)
            if not data:
                raise ConnectionError("Redis closed the connection while subscribing")
            reader.feed(data)
            while (reply := reader.gets()) is not False:
                _check_reply(reply)
                confirmed += 1
        sock.setblocking(False)
        self._sock, self._reader = sock, reader

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None

    def drain(self) -> Iterator[tuple[bytes, bytes]]:
        """(channel, payload) of every message received so far, oldest first."""
        if self._sock is None and not self._reconnect():
            return
        assert self._sock is not None
        try:
            while True:  # until the socket has nothing more: a read may return a part
                data = self._sock.recv(1 << 20)
                if not data:
                    raise ConnectionError("Redis closed the subscription")
                self._reader.feed(data)
        except (BlockingIOError, ssl.SSLWantReadError):
            pass
        except OSError:
            log.warning("command subscription lost; reconnecting")
            self.close()
        while (reply := self._reader.gets()) is not False:
            # ["pmessage", pattern, channel, payload]; confirmations have 3 elements.
            if isinstance(reply, list) and len(reply) == 4:
                yield reply[2], reply[3]

    def _reconnect(self) -> bool:
        now = time.monotonic()
        if now < self._next_connect_s:
            return False
        self._next_connect_s = now + 1.0
        try:
            self.connect()
        except OSError:
            log.warning("reconnecting the command subscription failed; retrying in 1 s")
            return False
        self.reconnects += 1
        return True
