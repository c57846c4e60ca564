"""`dfactory up` keeps the factory running: a killed child comes back, the others carry on.

One stack serves every test of the module (starting it takes most of the time). Each test
kills one process with SIGKILL, as the kernel's OOM killer or a crash would, and checks what
a user sees: health ok again, the robots online again, the episode in flight `recovered` in
the registry and its tutor back on a robot.
"""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import orjson
import pytest
import redis

from backend.health.monitor import PERIOD_S
from kit.redis import free_port
from tests.backend.teleop.tutor import Tutor
from tests.backend.viewer.hand import ViewerHand

DFACTORY = [sys.executable, "-m", "cli"]
pytestmark = pytest.mark.slow


@dataclass
class RunningStack:
    proc: subprocess.Popen[str]
    root: Path
    env: dict[str, str]
    url: str
    admin_password: str
    stdout: list[str]
    stderr: list[str] = field(default_factory=list)
    admin_token: str | None = None

    def descendants(self) -> dict[int, tuple[int, str]]:
        """Every live process below the supervisor: pid → (parent pid, command line)."""
        parents: dict[int, int] = {}
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    parents[int(entry.name)] = int(
                        (entry / "stat").read_text().rsplit(")", 1)[1].split()[1]
                    )
                except (OSError, IndexError, ValueError):
                    continue
        found: dict[int, tuple[int, str]] = {}
        frontier = {self.proc.pid}
        while frontier:
            children = {pid for pid, parent in parents.items() if parent in frontier}
            for pid in children:
                try:
                    raw = Path(f"/proc/{pid}/cmdline").read_bytes()
                except OSError:
                    continue
                command = " ".join(part.decode() for part in raw.split(b"\0") if part)
                found[pid] = (parents[pid], command)
            frontier = children
        return found

    def pid_of(self, predicate: Callable[[str], bool], parent: int | None = None) -> int:
        """The one process below the supervisor (below ``parent`` if given) that matches."""
        parent = self.proc.pid if parent is None else parent
        matches = [
            pid
            for pid, (ppid, cmd) in self.descendants().items()
            if ppid == parent and predicate(cmd)
        ]
        assert len(matches) == 1, f"expected one such process, found {matches}"
        return matches[0]

    def redis_url(self) -> str:
        password = (self.root / "var" / "redis_password").read_text().strip()
        return f"redis://:{password}@127.0.0.1:{self.env['DFACTORY_EMBEDDED_REDIS_PORT']}/0"


def _pump(stream: object, lines: list[str]) -> None:
    for line in stream:  # type: ignore[attr-defined]
        lines.append(line)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningStack]:
    root = tmp_path_factory.mktemp("stack")
    env = {k: v for k, v in os.environ.items() if not k.startswith("DFACTORY_")}
    env.update(
        DFACTORY_PORT=str(free_port()),
        DFACTORY_EMBEDDED_REDIS_PORT=str(free_port()),
        DFACTORY_FLEET_ROBOTS="2",
        MUJOCO_GL="egl",
    )
    # cwd is the stack's own folder: var/ (database, Redis, secrets, storage) lives there.
    proc = subprocess.Popen(
        [*DFACTORY, "up"],
        env=env,
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stdout: list[str] = []
    stderr: list[str] = []
    assert proc.stdout is not None and proc.stderr is not None
    threading.Thread(target=_pump, args=(proc.stderr, stderr), daemon=True).start()
    deadline = time.monotonic() + 150
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        stdout.append(line)
        if line.startswith("Ctrl-C"):
            break
    else:
        line = ""
    if not line.startswith("Ctrl-C"):
        proc.kill()
        proc.wait()
        raise AssertionError(f"stack did not come up: {''.join(stdout)}{''.join(stderr)}")
    threading.Thread(target=_pump, args=(proc.stdout, stdout), daemon=True).start()
    admin = next(line for line in stdout if "admin /" in line).split("admin / ")[1].split()[0]
    running = RunningStack(
        proc, root, env, f"http://127.0.0.1:{env['DFACTORY_PORT']}", admin, stdout, stderr
    )
    tree = running.descendants()
    try:
        yield running
    finally:
        tree |= running.descendants()
        proc.send_signal(signal.SIGINT)
        status = proc.wait(timeout=60)
        time.sleep(0.2)  # the pumps read to the end
        proc.stdout.close()
        proc.stderr.close()
    assert status == 0, "".join(stderr)
    time.sleep(0.5)
    assert [pid for pid in tree if Path(f"/proc/{pid}/cmdline").exists()] == []


def _wait_for(
    what: str, predicate: Callable[[], object], timeout_s: float, log: list[str] | None = None
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if predicate():
                return
        except (httpx.HTTPError, redis.RedisError):
            pass
        time.sleep(0.2)
    tail = "".join((log or [])[-20:])
    raise AssertionError(f"{what}: not within {timeout_s} s\n{tail}")


def _health(stack: RunningStack) -> dict[str, object]:
    report: dict[str, object] = httpx.get(f"{stack.url}/api/health", timeout=5).json()
    return report


def _healthy_with_robots(stack: RunningStack) -> bool:
    report = _health(stack)
    fleet = report["components"]["fleet"]  # type: ignore[index]
    return bool(report["status"] == "ok" and fleet["detail"]["robots_online"] == 2)


def _admin(stack: RunningStack) -> httpx.Client:
    """A client with an admin token (logged in once per stack: logins are rate limited)."""
    if stack.admin_token is None:
        with httpx.Client(base_url=stack.url, timeout=10) as client:
            res = client.post(
                "/api/auth/login", json={"username": "admin", "password": stack.admin_password}
            )
            res.raise_for_status()
            client.headers["X-CSRF-Token"] = res.json()["csrf_token"]
            token = client.post("/api/auth/tokens", json={"name": "supervision test"})
            token.raise_for_status()
            stack.admin_token = str(token.json()["token"])
    return httpx.Client(
        base_url=stack.url, timeout=10, headers={"Authorization": f"Bearer {stack.admin_token}"}
    )


_tutors = iter(range(1, 1000))


def _tutor_token(stack: RunningStack) -> str:
    with _admin(stack) as admin:
        name = f"tutor{next(_tutors)}"
        user = admin.post(
            "/api/users",
            json={"username": name, "password": "correct-horse-battery", "roles": ["tutor"]},
        )
        user.raise_for_status()
        token = admin.post("/api/auth/tokens", json={"name": "test", "user_id": user.json()["id"]})
        token.raise_for_status()
        return str(token.json()["token"])


def _episode_status(stack: RunningStack, episode_id: str) -> str | None:
    with _admin(stack) as admin:
        res = admin.get(f"/api/episodes/{episode_id}")
        return str(res.json()["status"]) if res.status_code == 200 else None


def _start_episode(stack: RunningStack) -> tuple[Tutor, str, str]:
    """A tutor on a robot with an episode recording; returns (tutor, robot, episode id)."""
    tutor = Tutor(stack.url, _tutor_token(stack))
    tutor.send(type="join")
    robot = str(tutor.wait_for("assigned", timeout_s=30)["robot_id"])
    tutor.send(type="start")
    episode = str(tutor.wait_for("episode", status="started")["episode_id"])
    tutor.wait_for("state", state="teleop")
    _wait_for("episode registered", lambda: _episode_status(stack, episode) == "recording", 10)
    time.sleep(0.5)  # some frames in the file
    return tutor, robot, episode


def _leave(tutor: Tutor) -> None:
    """Give the robot back at once (a closed socket would hold it for the grace period)."""
    tutor.send(type="leave")
    tutor.wait_for("queue", status="left")
    tutor.close()


def _kill_and_check_recovery(stack: RunningStack, pid: int, name: str) -> None:
    tutor, robot, episode = _start_episode(stack)
    try:
        logged = len(stack.stderr)
        os.kill(pid, signal.SIGKILL)
        _wait_for(
            f"{name} restart logged",
            lambda: any(
                line.startswith(f"{name} exited with status") and "restarting in" in line
                for line in stack.stderr[logged:]
            ),
            20,
            stack.stderr,
        )
        _wait_for("health ok with every robot", lambda: _healthy_with_robots(stack), 90)
        _wait_for("episode recovered", lambda: _episode_status(stack, episode) == "recovered", 30)
        # The tutor is back on a robot and can record again.
        again = tutor.wait_for("assigned", timeout_s=30)
        assert again["robot_id"] == robot
        tutor.send(type="start")
        assert tutor.wait_for("episode", status="started")["episode_id"] != episode
        tutor.send(type="discard")
    finally:
        _leave(tutor)


def test_up_serves_a_healthy_stack_at_the_url_it_prints(stack: RunningStack) -> None:
    """Once ``dfactory up`` says Ctrl-C stops it, the factory is whole: health ok, both
    robots online, a worker, the printed admin password signs in; the fixture's SIGINT
    then checks the exit status and that no child outlives the stack."""
    assert any(stack.url in line for line in stack.stdout), stack.stdout
    report = _health(stack)
    assert report["status"] == "ok", report
    components = report["components"]
    assert components["fleet"]["detail"]["robots_online"] == 2  # type: ignore[index]
    assert components["workers"]["detail"]["workers"]  # type: ignore[index]
    _admin(stack).close()  # signs in with the printed password
    assert len(stack.descendants()) >= 4, "redis, api, worker and fleet run as children"


def test_secrets_are_generated_private_and_never_printed(stack: RunningStack) -> None:
    var = stack.root / "var"
    for name in ("secret_key", "redis_password"):
        assert stat.S_IMODE((var / name).stat().st_mode) == 0o600, name
    password = (var / "redis_password").read_text().strip()
    port = int(stack.env["DFACTORY_EMBEDDED_REDIS_PORT"])
    with (
        redis.Redis(port=port, socket_timeout=2) as anonymous,
        pytest.raises(redis.AuthenticationError),
    ):
        anonymous.ping()
    with redis.Redis.from_url(stack.redis_url(), socket_timeout=2) as client:
        assert client.ping()
        assert client.config_get("protected-mode") == {"protected-mode": "yes"}
    info = subprocess.run(
        [*DFACTORY, "info"], env=stack.env, cwd=stack.root, capture_output=True, text=True
    )
    assert info.returncode == 0 and '"redis": "ok"' in info.stdout
    shown = "".join(stack.stdout) + "".join(stack.stderr) + info.stdout + info.stderr
    assert password not in shown
    assert (var / "secret_key").read_text().strip() not in shown
    assert any("redis      embedded on redis://:***@127.0.0.1" in line for line in stack.stdout)
    # The API signs viewer tickets and the viewer checks them: both read the same secret.
    _admin(stack).close()
    view = ViewerHand(stack.url.replace("http://", "ws://") + "/viewer/s00-r000", stack.admin_token)
    try:
        _wait_for("the robot in the 3D view", lambda: "/ghost" in view.names or view.closed, 20)
        assert view.closed is None
    finally:
        view.close()


def test_a_killed_fleet_shard_comes_back(stack: RunningStack) -> None:
    shard = stack.pid_of(lambda cmd: "-m cli fleet" in cmd)
    _kill_and_check_recovery(stack, shard, "fleet shard 0")
    assert stack.pid_of(lambda cmd: "-m cli fleet" in cmd) != shard


def test_a_killed_recorder_process_is_recovered_with_its_shard(stack: RunningStack) -> None:
    shard = stack.pid_of(lambda cmd: "-m cli fleet" in cmd)
    recorder = stack.pid_of(lambda cmd: "spawn_main" in cmd, parent=shard)
    _kill_and_check_recovery(stack, recorder, "fleet shard 0")
    assert stack.pid_of(lambda cmd: "-m cli fleet" in cmd) != shard


def test_a_killed_worker_comes_back(stack: RunningStack) -> None:
    worker = stack.pid_of(lambda cmd: "-m cli worker" in cmd)
    others = {pid for pid, (_, cmd) in stack.descendants().items() if "-m cli worker" not in cmd}
    logged = len(stack.stderr)
    os.kill(worker, signal.SIGKILL)
    _wait_for(
        "worker restart logged",
        lambda: any(
            line.startswith("worker exited with status -9") for line in stack.stderr[logged:]
        ),
        20,
    )

    def new_worker_beats() -> bool:
        with redis.Redis.from_url(stack.redis_url(), socket_timeout=2) as client:
            pids = [orjson.loads(v)["pid"] for v in client.hvals("workers:heartbeat")]
        workers = _health(stack)["components"]["workers"]  # type: ignore[index]
        return pids != [worker] and bool(pids) and workers["status"] == "ok"

    _wait_for("a new worker's heartbeat", new_worker_beats, 60)
    assert stack.pid_of(lambda cmd: "-m cli worker" in cmd) != worker
    # The rest of the factory never stopped.
    assert others <= set(stack.descendants())


def test_a_killed_embedded_redis_comes_back_with_its_data_and_password(
    stack: RunningStack,
) -> None:
    server = stack.pid_of(lambda cmd: "redis-server" in cmd)
    with redis.Redis.from_url(stack.redis_url(), socket_timeout=2) as client:
        client.set("supervision:probe", b"kept")
        time.sleep(1.5)  # appendfsync everysec
    logged = len(stack.stderr)
    os.kill(server, signal.SIGKILL)
    _wait_for(
        "redis restart logged",
        lambda: any(
            line.startswith("redis exited with status -9; restarting in")
            for line in stack.stderr[logged:]
        ),
        20,
        stack.stderr,
    )
    _wait_for(
        "redis started again",
        lambda: any(line.startswith("redis started again") for line in stack.stderr[logged:]),
        30,
        stack.stderr,
    )
    time.sleep(2 * PERIOD_S)  # the health report is at most one probe period old
    _wait_for("health ok with every robot", lambda: _healthy_with_robots(stack), 90, stack.stderr)
    with redis.Redis.from_url(stack.redis_url(), socket_timeout=2) as client:
        assert client.get("supervision:probe") == b"kept"
    port = int(stack.env["DFACTORY_EMBEDDED_REDIS_PORT"])
    with (
        redis.Redis(port=port, socket_timeout=2) as anonymous,
        pytest.raises(redis.AuthenticationError),
    ):
        anonymous.ping()
    # A tutor can still be matched and drive after the bus came back.
    tutor, _, _ = _start_episode(stack)
    tutor.send(type="discard")
    _leave(tutor)
