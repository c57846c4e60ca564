"""The shard's Redis transport: commands in, control requests in, states out.

Every write a caller batches goes through a pipeline it passes in; nothing here picks a
pipeline up from the thread it runs on.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Sequence
from typing import Any

import msgpack
import redis

from sim_fleet import bus
from sim_fleet.frames import FrameBatch
from sim_fleet.resp import Endpoint, PubSubSocket
from sim_fleet.shard.states import RobotStatus, StateEncoder

log = logging.getLogger("dfactory.fleet")

StreamEntries = list[tuple[str, list[tuple[bytes, dict[bytes, bytes]]]]]
CONTROL_GROUP = "shard"


def stream_entries(reply: Any) -> StreamEntries:
    """Normalize an XREADGROUP reply (RESP2 list or RESP3 map, parsed or raw)."""
    if not reply:
        return []
    items = reply.items() if isinstance(reply, dict) else reply
    result = []
    for stream, entries in items:
        name = stream.decode() if isinstance(stream, bytes) else str(stream)
        normalized = []
        for entry_id, fields in entries:
            if isinstance(fields, list):
                fields = dict(zip(fields[::2], fields[1::2], strict=True))
            normalized.append((entry_id, fields))
        result.append((name, normalized))
    return result


def reply_off_connection(client: redis.Redis) -> Any:
    """A dedicated connection that never reads replies (``CLIENT REPLY OFF``).

    State is latest-wins and published 5000 times a second at full fleet load; waiting for
    and parsing each integer reply would cost more than the publish itself.
    """
    connection = client.connection_pool.make_connection()
    connection.connect()
    connection.send_command("CLIENT", "REPLY", "OFF")
    return connection


def command_socket(client: redis.Redis, shard: int) -> PubSubSocket:
    """The subscription to this shard's robots' commands and control hints."""
    return PubSubSocket(
        Endpoint.from_client(client),
        [f"robot:s{shard:02d}-r*:cmd", f"robot:s{shard:02d}-r*:ctl"],
    )


def drain_commands(
    socket: PubSubSocket,
    robot_ids: Iterable[str] | dict[str, Any],
    hinted: set[str],
    channels: dict[bytes, tuple[str, bool]] | None = None,
) -> dict[str, dict[str, Any]]:
    """The latest command of each robot since the last drain (latest wins); the robots whose
    control stream was hinted are added to ``hinted``. Undecodable commands are dropped.

    ``channels`` caches, per channel of one of ``robot_ids``, its robot id and whether it
    is a control hint: the caller keeps it from one drain to the next."""
    latest: dict[str, dict[str, Any]] = {}
    known = {} if channels is None else channels
    unpackb = msgpack.unpackb
    for channel, data in socket.drain():
        seen = known.get(channel)
        if seen is None:
            rid = channel.decode().split(":")[1]
            seen = (rid, channel.endswith(b":ctl"))
            if rid in robot_ids:  # only the shard's own robots: the cache stays bounded
                known[channel] = seen
        rid, is_hint = seen
        if is_hint:
            if rid in robot_ids:
                hinted.add(rid)
            continue
        try:
            command = unpackb(data, raw=False)
        except ValueError:
            continue
        if isinstance(command, dict):  # `bus.unpack`, without the call
            latest[rid] = command
    return latest


class ControlReader:
    """Reads the robots' control streams as consumer ``shard-{n}`` of group ``shard``.

    The sweep over every stream sends the same command each time, packed once, on a
    connection of its own.
    """

    def __init__(self, client: redis.Redis, shard: int, robot_ids: Iterable[str]) -> None:
        self.client, self.consumer = client, f"shard-{shard}"
        self.all_streams = {bus.control_stream(rid): ">" for rid in robot_ids}
        self._conn = client.connection_pool.make_connection()
        self._sweep = self._conn.pack_command(
            "XREADGROUP",
            "GROUP",
            CONTROL_GROUP,
            self.consumer,
            "COUNT",
            16,
            "STREAMS",
            *self.all_streams,
            *self.all_streams.values(),
        )

    def create_groups(self) -> None:
        for stream in self.all_streams:
            try:
                self.client.xgroup_create(stream, CONTROL_GROUP, id="0", mkstream=True)
            except redis.ResponseError as exc:
                if "BUSYGROUP" not in str(exc):
                    raise

    def sweep(self) -> StreamEntries:
        """New requests on every stream; nothing if the read failed (they stay unread)."""
        if not self.all_streams:
            return []
        try:
            self._conn.send_packed_command(self._sweep, check_health=False)
            return stream_entries(self._conn.read_response())
        except (redis.ConnectionError, OSError):
            # The connection reconnects on the next sweep; unread requests stay pending.
            log.warning("control stream read failed; retrying on the next sweep")
            self._conn.disconnect()
            return []

    def read(self, robot_ids: Iterable[str], from_id: str = ">") -> StreamEntries:
        """Requests of some robots: new ones (``>``), or those delivered but never
        acknowledged (``0``, after a crash)."""
        streams = {bus.control_stream(rid): from_id for rid in robot_ids}
        if not streams:
            return []
        reply = self.client.xreadgroup(CONTROL_GROUP, self.consumer, streams, count=16)  # type: ignore[arg-type]
        return stream_entries(reply)

    @staticmethod
    def ack(writes: Any, stream: str, entry_id: bytes) -> None:
        writes.xack(stream, CONTROL_GROUP, entry_id)

    def close(self) -> None:
        self._conn.disconnect()


class StatePublisher:
    """Sends packed PUBLISHes of states on a reply-off connection; a lost connection is
    reopened (at most once a second) and the states of the ticks in between are dropped,
    as latest-wins states may be."""

    def __init__(self, client: redis.Redis) -> None:
        self.client = client
        self._connection: Any = reply_off_connection(client)
        self._reconnect_at = 0.0
        self._encoder = StateEncoder()

    def publish_states(
        self,
        rows: Sequence[int],
        batch: FrameBatch,
        robots: Sequence[RobotStatus],
        t_server_ms: float,
    ) -> None:
        """Publish the ``state`` messages of the robots ``rows`` in one write (see
        `StateEncoder.publishes`)."""
        self.write(self._encoder.publishes(rows, batch, robots, t_server_ms))

    def write(self, packed: bytes) -> None:
        if self._connection is None:
            if time.monotonic() < self._reconnect_at:
                return
            self._reconnect_at = time.monotonic() + 1.0
            try:
                self._connection = reply_off_connection(self.client)
            except (redis.ConnectionError, OSError):
                log.warning("state publisher reconnect failed; retrying in 1 s")
                return
        try:
            self._connection.send_packed_command([packed], check_health=False)
        except (redis.ConnectionError, OSError):
            log.warning("state publisher connection lost; reconnecting")
            self._connection.disconnect()
            self._connection = None

    def close(self) -> None:
        if self._connection is not None:
            self._connection.disconnect()
