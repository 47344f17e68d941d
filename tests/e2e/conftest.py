"""Real processes for the end-to-end tests: Redis, Celery workers and the API (uvicorn).

Commands and environment come from docker-compose.yml through scripts/localrun.py, exactly as
`make up` starts them; only the network names, the artifact volume and a few test knobs (short
visibility timeout and time limit, fast heartbeats) are overridden.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from scripts import localrun
from shared.jobs import JobStore
from tests.utils.redis_server import RedisProcess, free_port

#: Test knobs: short time limits and fast heartbeats (a lost worker's job resumes when its lease,
#: a few heartbeats, lapses; the visibility timeout is only the fallback redelivery).
TEST_ENV = {
    "MARSPRINT_JOB_TIME_LIMIT_S": "25",
    "MARSPRINT_JOB_KILL_GRACE_S": "2",
    "MARSPRINT_VISIBILITY_TIMEOUT_S": "28",
    "MARSPRINT_WORKER_HEARTBEAT_S": "1",
    "MARSPRINT_WORKER_CONCURRENCY": "1",
    "MARSPRINT_SSE_POLL_S": "0.1",
    # Rover requests must never leave the machine: point the source at a closed loopback port.
    "MARSPRINT_MSL_API_BASE": "http://127.0.0.1:9/api/",
    "MARSPRINT_M2020_API_BASE": "http://127.0.0.1:9/api/",
    "MARSPRINT_NASA_ALLOWED_HOSTS": '["127.0.0.1"]',
    "MARSPRINT_HTTP_RETRIES": "0",
    "MARSPRINT_HTTP_TIMEOUT_S": "2",
}


@dataclass
class Stack:
    """A running deployment: its URLs and the processes behind it."""

    root: Path
    redis_url: str
    api_port: int
    prefix: str
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    #: Environment on top of TEST_ENV for every process this stack starts (other suites' knobs).
    env: dict[str, str] = field(default_factory=dict)
    #: The stack's Redis (tests of persistence kill and restart it).
    redis: RedisProcess | None = None

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}"

    @property
    def artifact_dir(self) -> Path:
        return self.root / "artifacts"

    def overrides(self) -> dict[str, str]:
        env = localrun.local_overrides(self.redis_url, self.artifact_dir, self.api_port)
        return {
            **env,
            **TEST_ENV,
            "MARSPRINT_REDIS_PREFIX": self.prefix,
            "MARSPRINT_WORK_DIR": str(self.root),
            **self.env,
        }

    def start(
        self, service: str, name: str, extra_args: list[str] | None = None, env: dict[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
        spec = localrun.process_spec(service, overrides={**self.overrides(), **(env or {})}, extra_args=extra_args)
        proc = localrun.start(spec, self.root / "logs" / f"{name}.log")
        self.procs[name] = proc
        return proc

    def start_api(self) -> subprocess.Popen[bytes]:
        """Start the API (as ``api``) and wait until it answers."""
        proc = self.start("api", "api")
        if not localrun.wait_http(f"{self.base_url}/healthz", 60):
            raise RuntimeError(f"API did not start:\n{self.log('api')}")
        return proc

    def start_worker(self, name: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        # Distinct node names: two workers on one host must not share a heartbeat key.
        proc = self.start("worker", name, ["--hostname", f"{name}@%h"], env)
        self.wait_for_worker(name)
        return proc

    def wait_for_worker(self, name: str, timeout_s: float = 60) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            workers = httpx.get(f"{self.base_url}/readyz", timeout=5).json()
            if workers["workers"] and any(w.startswith(f"{name}@") for w in self.worker_names()):
                return
            if self.procs[name].poll() is not None:
                break
            time.sleep(0.3)
        raise RuntimeError(f"worker {name} did not come up:\n{self.log(name)}")

    def worker_names(self) -> list[str]:
        import redis

        client = redis.Redis.from_url(self.redis_url, decode_responses=True)
        return [w["name"] for w in JobStore(client, retention_s=60, prefix=self.prefix).live_workers()]

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        proc = self.procs.pop(name)
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        proc.wait(timeout=30)

    def log(self, name: str) -> str:
        path = self.root / "logs" / f"{name}.log"
        return path.read_text(errors="replace")[-4000:] if path.exists() else "(no log)"

    def stop_all(self) -> None:
        for name in list(self.procs):
            proc = self.procs.pop(name)
            localrun.stop(proc.pid, timeout_s=15)
            proc.wait(timeout=30)


@pytest.fixture(scope="module")
def stack_env() -> dict[str, str]:
    """Extra environment of the module's stack (override in a test module or conftest)."""
    return {}


@pytest.fixture(scope="module")
def stack_redis_args() -> list[str]:
    """Extra redis-server arguments of the module's stack (override to test persistence)."""
    return []


@pytest.fixture(scope="module")
def bare_stack(
    tmp_path_factory: pytest.TempPathFactory, stack_env: dict[str, str], stack_redis_args: list[str]
) -> Iterator[Stack]:
    """Redis and the API, no worker (tests start the workers they need)."""
    root = tmp_path_factory.mktemp("stack")
    server = RedisProcess(root / "redis", args=stack_redis_args)
    server.start()
    stack = Stack(root, server.url, free_port(), f"e2e{uuid.uuid4().hex[:6]}", env=stack_env, redis=server)
    try:
        stack.start_api()
        yield stack
    finally:
        stack.stop_all()
        server.stop()


@pytest.fixture(scope="module")
def stack(bare_stack: Stack) -> Stack:
    """The deployment with one worker."""
    if "worker" not in bare_stack.procs:
        bare_stack.start_worker("worker")
    return bare_stack
