"""The deployment table: which robot runs which policy, and which runner drives it.

| key                 | kind             | semantics                                         |
| ------------------- | ---------------- | ------------------------------------------------- |
| ``fleet:deployments`` | hash id → JSON | robot → policy, version, task, session, runner, lease |
| ``fleet:pilots``    | hash runner → JSON | each runner's stats, refreshed every second     |

A deploy writes a robot's entry with no runner; runners claim entries with a lease
(`LEASE_S`) that they renew every second, all in one Lua script so two runners never hold
one robot. A runner that dies stops renewing: once its lease has expired another runner
claims the robot, and until then the robot holds (the shard stops a silent policy robot).
An undeploy deletes the entry; its runner drops the robot at its next renewal.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import orjson

DEPLOYMENTS_KEY = "fleet:deployments"
PILOTS_KEY = "fleet:pilots"
# A runner's claim on a robot lasts this long unless renewed [s].
LEASE_S = 3.0
# How often a runner renews its leases and publishes its stats [s].
RENEW_PERIOD_S = 1.0
# A runner whose stats are older than this is gone [s].
PILOT_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Deployment:
    """One robot's entry in ``fleet:deployments``.

    Attributes:
        policy_id, version: the policy and its checkpoint digest.
        task: the task the robot runs.
        checkpoint_path: the policy folder relative to the storage dir.
        session: the deployment's session; the shard takes commands carrying it only.
        runner: the runner holding the robot ("" when none).
        lease_until: Unix time in [s] when the runner's claim lapses (0 when none).
        deployed_at: Unix time in [s] of the deploy.
        paused_by: the supervisor (user id) who has taken the robot over, None otherwise;
            the runner keeps its lease but sends the robot nothing while it is set.
    """

    policy_id: str
    version: str
    task: str
    checkpoint_path: str
    session: str
    runner: str = ""
    lease_until: float = 0.0
    deployed_at: float = 0.0
    paused_by: int | None = None

    def encode(self) -> bytes:
        return orjson.dumps(asdict(self))

    @classmethod
    def decode(cls, raw: bytes | str) -> Deployment:
        data: dict[str, Any] = orjson.loads(raw)
        return cls(
            policy_id=str(data["policy_id"]),
            version=str(data.get("version", "")),
            task=str(data["task"]),
            checkpoint_path=str(data.get("checkpoint_path", "")),
            session=str(data["session"]),
            runner=str(data.get("runner") or ""),
            lease_until=float(data.get("lease_until") or 0.0),
            deployed_at=float(data.get("deployed_at") or 0.0),
            paused_by=int(data["paused_by"]) if data.get("paused_by") else None,
        )

    @property
    def assignment(self) -> tuple[str, str, str, str, str]:
        """What the robot runs (policy, version, task, checkpoint, session), without the
        runner's lease, which changes at every renewal."""
        return (self.policy_id, self.version, self.task, self.checkpoint_path, self.session)

    def held(self, now_s: float | None = None) -> bool:
        """Whether a runner holds the robot with a lease that has not lapsed."""
        now = time.time() if now_s is None else now_s
        return bool(self.runner) and self.lease_until >= now


def read_all(client: Any) -> dict[str, Deployment]:
    """Every deployment, by robot id (``client``: a redis-py client, bytes responses)."""
    return {
        (k.decode() if isinstance(k, bytes) else str(k)): Deployment.decode(v)
        for k, v in client.hgetall(DEPLOYMENTS_KEY).items()
    }


# Add every robot's entry, or none when one of them is deployed already (returned).
_DEPLOY = """
for i = 1, #KEYS - 1 do
  if redis.call('HEXISTS', KEYS[1], KEYS[i + 1]) == 1 then return KEYS[i + 1] end
end
for i = 1, #KEYS - 1 do redis.call('HSET', KEYS[1], KEYS[i + 1], ARGV[i]) end
return false
"""

# Renew this runner's leases, claim free or lapsed entries up to the runner's capacity;
# returns the robot ids the runner holds. ARGV: runner, now [s], lease [s], capacity.
_CLAIM = """
local runner, now, lease, capacity = ARGV[1], tonumber(ARGV[2]), tonumber(ARGV[3]),
  tonumber(ARGV[4])
local flat = redis.call('HGETALL', KEYS[1])
local held, free = {}, {}
for i = 1, #flat, 2 do
  local d = cjson.decode(flat[i + 1])
  if d.runner == runner then
    table.insert(held, flat[i])
    d.lease_until = now + lease
    redis.call('HSET', KEYS[1], flat[i], cjson.encode(d))
  elseif d.runner == nil or d.runner == '' or (tonumber(d.lease_until) or 0) < now then
    table.insert(free, {flat[i], d})
  end
end
table.sort(free, function(a, b) return a[1] < b[1] end)
for _, item in ipairs(free) do
  if #held >= capacity then break end
  item[2].runner = runner
  item[2].lease_until = now + lease
  redis.call('HSET', KEYS[1], item[1], cjson.encode(item[2]))
  table.insert(held, item[1])
end
return held
"""

# Give up this runner's robots at once (a runner stopping cleanly). ARGV: runner.
_RELEASE = """
local flat = redis.call('HGETALL', KEYS[1])
for i = 1, #flat, 2 do
  local d = cjson.decode(flat[i + 1])
  if d.runner == ARGV[1] then
    d.runner = ''
    d.lease_until = 0
    redis.call('HSET', KEYS[1], flat[i], cjson.encode(d))
  end
end
return 0
"""


def add(client: Any, entries: dict[str, Deployment]) -> str | None:
    """Deploy every robot of ``entries`` or none; returns a robot deployed already, or None."""
    robots = sorted(entries)
    clash = client.eval(
        _DEPLOY, 1 + len(robots), DEPLOYMENTS_KEY, *robots, *[entries[r].encode() for r in robots]
    )
    if clash is None:
        return None
    return clash.decode() if isinstance(clash, bytes) else str(clash)


def claim(client: Any, runner: str, capacity: int, lease_s: float = LEASE_S) -> list[str]:
    """Renew ``runner``'s leases and claim free robots up to ``capacity``; the robots held."""
    held = client.eval(_CLAIM, 1, DEPLOYMENTS_KEY, runner, repr(time.time()), lease_s, capacity)
    return sorted(r.decode() if isinstance(r, bytes) else str(r) for r in held or [])


# Set or clear a robot's ``paused_by``; false when the robot is not deployed.
# KEYS: the table, the robot. ARGV: the supervisor's user id, or "" to clear it.
_PAUSE = """
local raw = redis.call('HGET', KEYS[1], KEYS[2])
if not raw then return false end
local d = cjson.decode(raw)
if ARGV[1] == '' then d.paused_by = nil else d.paused_by = tonumber(ARGV[1]) end
redis.call('HSET', KEYS[1], KEYS[2], cjson.encode(d))
return 1
"""


def set_paused(client: Any, robot_id: str, supervisor_id: int | None) -> bool:
    """Pause the runner for ``robot_id`` (a supervisor took it over) or resume it (None).

    Returns False when the robot is not deployed (nothing changed)."""
    arg = "" if supervisor_id is None else str(supervisor_id)
    return bool(client.eval(_PAUSE, 2, DEPLOYMENTS_KEY, robot_id, arg))


def release_runner(client: Any, runner: str) -> None:
    """Leave ``runner``'s robots to the other runners now, not when the leases lapse."""
    client.eval(_RELEASE, 1, DEPLOYMENTS_KEY, runner)
