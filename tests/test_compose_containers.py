"""The compose stack for real: both images built, the stack driven through the API's published port.

It uses the Docker engine that answers, else installs and starts a private one, and builds local
base images where Docker Hub is out of reach (scripts/docker_engine/); it is skipped only where
neither is possible (not root).  The static checks of docker-compose.yml: tests/test_compose.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from scripts.docker_engine import base_images, client, daemon, host_state
from tests.e2e.helpers import download_mesh, follow_events, poll, submit, wait_final, wait_until
from tests.utils.navcam import navcam_pairs, pair_parts
from tests.utils.redis_server import free_port

ROOT = Path(__file__).resolve().parents[1]


# --- the real thing: images built, the stack started and driven through its published port -------

#: A short job lease so a killed worker's job comes back within the test, as in the process e2e
#: tests: the restarted worker waits one lease before it reaps, then requeues the lapsed job.
STACK_ENV = {
    "MARSPRINT_JOB_LEASE_S": "6",
    "MARSPRINT_WORKER_HEARTBEAT_S": "2",
}
#: Time to a killed worker's job succeeding again: the container's restart and the worker's boot
#: (30 s on a busy 2-core machine), one lease before the restarted worker reaps, one lease for the
#: lapse itself, a heartbeat, and the job itself (up to 40 s here).
RESUME_WAIT_S = 30 + 6 + 6 + 2 + 40 + 30


#: Time for the other worker to take over a paused worker's job: its own lease of reaching Redis
#: before it reaps (it was paused a moment itself), the paused worker's lease lapsing, a heartbeat.
TAKEOVER_WAIT_S = 6 + 6 + 2 + 60

#: Run inside a worker container: SIGKILL the Celery main process (tini's child, PID 1's).
KILL_WORKER_MAIN = """
import os, signal
for pid in filter(str.isdigit, os.listdir("/proc")):
    try:
        ppid = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1]
        if ppid == "1" and b"celery" in open(f"/proc/{pid}/cmdline", "rb").read():
            os.kill(int(pid), signal.SIGKILL)
    except (OSError, IndexError):
        pass
"""


@dataclass
class ComposeStack:
    """One compose project on an engine; ``run`` is ``docker compose -p <project> ...``."""

    engine: daemon.Engine
    project: str
    files: list[Path]
    env: dict[str, str]
    base_url: str
    timings: dict[str, float]

    def run(self, *args: str, timeout: float = 600, check: bool = True) -> subprocess.CompletedProcess[str]:
        argv = ["docker", "compose", "-p", self.project]
        for path in self.files:
            argv += ["-f", str(path)]
        done = subprocess.run([*argv, *args], cwd=ROOT, env=self.env, capture_output=True, text=True, timeout=timeout)
        if check and done.returncode != 0:
            raise AssertionError(
                f"docker compose {' '.join(args)} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
            )
        return done

    def logs(self, service: str) -> str:
        return self.run("logs", "--no-color", "--tail", "80", service, check=False).stdout

    def healthy(self, services: tuple[str, ...], timeout_s: float) -> None:
        deadline, states = time.monotonic() + timeout_s, {}
        while time.monotonic() < deadline:
            for service in services:
                for container in self.run("ps", "--quiet", service).stdout.split():
                    inspect = ["inspect", "--format", "{{.State.Health.Status}}", container]
                    states[container] = client.docker(self.env, *inspect).stdout.strip()
            if states and set(states.values()) == {"healthy"}:
                return
            time.sleep(2)
        raise AssertionError(f"health checks: {states}")

    def ready(self, workers: int, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        last: object = None
        while time.monotonic() < deadline:
            try:
                last = httpx.get(f"{self.base_url}/readyz", timeout=5).json()
                if last.get("status") == "ready" and last.get("workers") == workers:
                    return last
            except (httpx.HTTPError, ValueError) as exc:
                last = exc
            time.sleep(0.5)
        raise AssertionError(f"not ready with {workers} worker(s) in {timeout_s} s: {last}\n{self.logs('worker')}")


def _override(path: Path) -> Path:
    """The test's additions: NASA unreachable from the workers; builds on the host's network.

    Host-network builds need no engine bridge or NAT (the private engine has neither, as it never
    touches the firewall), and keep one build cache key for every engine this test runs on.
    """
    services: dict = daemon.host_network_builds()
    services["worker"]["extra_hosts"] = ["mars.nasa.gov:127.0.0.1", "mars.jpl.nasa.gov:127.0.0.1"]
    path.write_text(json.dumps({"services": services}))
    return path


@pytest.fixture(scope="module")
def compose_stack(tmp_path_factory) -> Iterator[ComposeStack]:
    if not client.engine_answers(dict(os.environ)) and os.geteuid() != 0:
        pytest.skip("no Docker engine answers and installing one needs root")
    timings: dict[str, float] = {}
    t0 = time.monotonic()
    with daemon.engine() as engine:
        timings["engine_s"] = time.monotonic() - t0
        t = time.monotonic()
        added: list[str] = []
        env = {**engine.env, **base_images.base_image_env(engine.env, added=added), **STACK_ENV}
        timings["base_images_s"] = time.monotonic() - t
        port = free_port()
        env["MARSPRINT_API_PORT"] = str(port)
        # A private engine keeps its images for the next run under one project name; on a found
        # engine the project is unique and its images are removed at the end.
        project = "marsprint-test" if engine.owned else f"marsprint-test-{uuid.uuid4().hex[:6]}"
        files = [ROOT / "docker-compose.yml", _override(tmp_path_factory.mktemp("compose") / "test.json")]
        stack = ComposeStack(engine, project, files, env, f"http://127.0.0.1:{port}", timings)
        try:
            t = time.monotonic()
            stack.run("build", timeout=1500)
            timings["build_s"] = time.monotonic() - t
            t = time.monotonic()
            stack.run("up", "--detach", "--no-build", timeout=300)
            stack.ready(1, 180)
            timings["ready_s"] = time.monotonic() - t
            yield stack
        finally:
            for name in ("api", "worker"):
                size = client.docker(
                    engine.env, "image", "inspect", "--format", "{{.Size}}", f"{project}-{name}", check=False
                ).stdout.strip()
                timings[f"{name}_image_MB"] = int(size or 0) / 1e6
            down = ["down", "--volumes", "--remove-orphans", "--timeout", "20"]
            stack.run(*down, *([] if engine.owned else ["--rmi", "local"]), timeout=300, check=False)
            if not engine.owned and added:  # a found engine keeps none of the base images made for the test
                client.docker(engine.env, "image", "rm", *added, check=False)
            if engine.owned:  # the private engine's cache keeps current images and a bounded build cache
                client.docker(engine.env, "image", "prune", "--force", check=False)
                classic = {**engine.env, "DOCKER_BUILDKIT": "0"}  # the CLI asks buildx otherwise
                client.docker(classic, "builder", "prune", "--force", "--keep-storage", "8GB", check=False)
            left = client.docker(engine.env, "ps", "-aq", "--filter", f"label=com.docker.compose.project={project}")
            print(f"\ncompose test figures: { {k: round(v, 1) for k, v in timings.items()} }", file=sys.stderr)
            assert not left.stdout.split(), f"containers left behind: {left.stdout}"
    if engine.owned:
        assert not engine.before.differences(host_state.HostState.capture()), "the host was not restored"


def _worker_containers(stack: ComposeStack) -> list[str]:
    return stack.run("ps", "--quiet", "worker").stdout.split()


def _container_log(stack: ComposeStack, container: str) -> str:
    done = client.docker(stack.env, "logs", container, check=False)
    return done.stdout + done.stderr


def _demo_scene(tmp_path: Path) -> Path:
    """`make demo`'s pair: the synthetic Mars scene, seed 0."""
    scene = tmp_path / "scene"
    from services.worker.cli.main import main as marsprint

    assert marsprint(["synth", "--seed", "0", "-o", str(scene)]) == 0
    return scene


@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(2400)  # a cold run builds the base and service images first (~10 min on 2 cores)
def test_docker_compose_up(compose_stack, tmp_path):
    stack, base = compose_stack, compose_stack.base_url
    assert stack.run("--profile", "gpu", "config", "--quiet").returncode == 0

    # The web page comes from the API container.
    page = httpx.get(f"{base}/", timeout=10)
    assert page.status_code == 200 and "marsprint" in page.text and page.headers["content-type"].startswith("text/html")

    # A bad upload is refused with its code.
    files = {"left": ("l.png", b"not an image", "image/png"), "right": ("r.png", b"x", "image/png")}
    bad = httpx.post(f"{base}/v1/jobs", files=files, timeout=30)
    assert bad.status_code == 415 and bad.json()["code"] == "invalid_image", bad.text

    # The demo pair: events to the end, then a watertight print in every format.
    scene = _demo_scene(tmp_path)
    t = time.monotonic()
    upload = {name: (name, (scene / name).read_bytes()) for name in ("left.png", "right.png")}
    resp = httpx.post(
        f"{base}/v1/jobs",
        files={"left": upload["left.png"], "right": upload["right.png"],
               "calibration": ("calib.json", (scene / "calib.json").read_bytes(), "application/json")},
        data={"formats": "stl,obj,3mf"},
        timeout=60,
    )  # fmt: skip
    assert resp.status_code == 202, resp.text
    job = resp.json()
    events = follow_events(base, job["id"], timeout_s=300)
    stack.timings["demo_job_s"] = time.monotonic() - t
    assert events[-1][0] == "succeeded", (events[-3:], stack.logs("worker"))
    for name in ("printable.stl", "printable.obj", "printable.3mf"):
        assert download_mesh(base, job["id"], name).is_watertight, name

    # A rover request with NASA unreachable from the workers ends failed with that reason.
    body = {"source": {"mission": "msl", "sol": 1000, "sclk": "398373245", "camera": "navcam"}}
    rover = httpx.post(f"{base}/v1/jobs", json=body, timeout=30)
    assert rover.status_code == 202, rover.text
    final = wait_final(base, rover.json()["id"], timeout_s=120)
    assert final["status"] == "failed" and final["error"]["code"] == "source_unreachable", final["error"]

    # Every service's health check passes (the worker's pings its own Celery node).
    stack.healthy(("redis", "api", "worker"), timeout_s=120)

    # Redis restarted with a job queued (no worker running): the job survives on the append-only file.
    stack.run("stop", "worker")
    queued = submit(base, seed=3)
    time.sleep(1.5)  # appendfsync everysec
    stack.run("restart", "redis")
    stack.run("start", "worker")
    final = wait_final(base, queued["id"], timeout_s=180)
    assert final["status"] == "succeeded" and final["attempts"] == 1, final

    # Two workers, six jobs: each succeeds exactly once.
    stack.run("up", "--detach", "--no-build", "--no-recreate", "--scale", "worker=2", "worker")
    stack.ready(2, 180)
    jobs = [submit(base, seed=20 + i) for i in range(6)]
    finals = [wait_final(base, j["id"], timeout_s=300) for j in jobs]
    assert [f["status"] for f in finals] == ["succeeded"] * 6, [f.get("error") for f in finals]
    assert [f["attempts"] for f in finals] == [1] * 6
    # Each job started once, and both containers took part (compose prefixes a log line with its container).
    logs = stack.run("logs", "--no-color", "worker").stdout.splitlines()
    starts = {j["id"]: [line.split("|")[0].strip() for line in logs if f"job {j['id']}: attempt" in line] for j in jobs}
    assert all(len(where) == 1 for where in starts.values()), starts
    assert len({where[0] for where in starts.values()}) == 2, starts

    # A two-pair job (synthetic Navcam pairs with their camera models): one marsprint.pair task per
    # pair on whichever container is free, then the chord's marsprint.fuse; each pair runs once.
    t = time.monotonic()
    resp = httpx.post(f"{base}/v1/jobs", files=pair_parts(navcam_pairs()), data={"formats": "stl"}, timeout=60)
    assert resp.status_code == 202, resp.text
    mosaic = wait_final(base, resp.json()["id"], timeout_s=600)
    stack.timings["two_pair_job_s"] = time.monotonic() - t
    assert mosaic["status"] == "succeeded", (mosaic, stack.logs("worker"))
    assert [p["status"] for p in mosaic["pairs"]] == ["succeeded", "succeeded"], mosaic["pairs"]
    assert download_mesh(base, mosaic["id"]).is_watertight
    assert "dem.tif" in {a["name"] for a in mosaic["artifacts"]}
    logs = stack.run("logs", "--no-color", "worker").stdout.splitlines()
    for index in (0, 1):
        done = [line for line in logs if f"job {mosaic['id']} pair {index}: succeeded" in line]
        assert len(done) == 1, done

    # A worker paused (docker pause) past its lease mid-job: the other worker takes the job over,
    # and the paused one, resumed, finds its attempt superseded and publishes nothing.  The one to
    # pause is the one that started the job (read from its log): pausing the other first would not
    # steer the job, since a paused worker's pending BRPOP can still take the message off Redis.
    job = submit(base, width=640, height=480, seed=13)
    wait_until(base, job["id"], lambda j: j["status"] == "running" and j["stage"] is not None, 120)
    started = f"job {job['id']}: attempt 1"
    runners = [c for c in _worker_containers(stack) if started in _container_log(stack, c)]
    assert len(runners) == 1, runners
    (worker_a,) = runners
    client.docker(stack.env, "pause", worker_a)
    t = time.monotonic()
    try:
        wait_until(base, job["id"], lambda j: j["attempts"] >= 2, TAKEOVER_WAIT_S, poll_s=0.2)
        stack.timings["takeover_after_pause_s"] = time.monotonic() - t
    finally:
        client.docker(stack.env, "unpause", worker_a)
    final = wait_final(base, job["id"], timeout_s=180)
    assert final["status"] == "succeeded" and final["attempts"] == 2, (final, stack.logs("worker"))
    assert download_mesh(base, job["id"]).is_watertight
    superseded = f"job {job['id']}: attempt 1 superseded"
    poll(lambda: _container_log(stack, worker_a), lambda log: superseded in log, "the paused worker's log", 120, 1.0)
    stack.run("up", "--detach", "--no-build", "--no-recreate", "--scale", "worker=1", "worker")
    stack.ready(1, 120)

    # The worker's main process SIGKILLed mid-job, from inside its container: the container's
    # restart policy brings it back, and the job is re-run to success (attempt 2).
    (container,) = _worker_containers(stack)
    job = submit(base, width=320, height=240, seed=11)
    running = wait_until(base, job["id"], lambda j: j["status"] == "running" and j["stage"] is not None, 120)
    assert running["attempts"] == 1
    stack.run("exec", "-T", "worker", "python", "-c", KILL_WORKER_MAIN, check=False)  # its container ends with it
    t = time.monotonic()
    final = wait_final(base, job["id"], timeout_s=RESUME_WAIT_S)
    stack.timings["resume_after_kill_s"] = time.monotonic() - t
    restarts = client.docker(stack.env, "inspect", "--format", "{{.RestartCount}}", container).stdout
    assert int(restarts) >= 1, "the restart policy brought the container back"
    assert final["status"] == "succeeded" and final["attempts"] == 2, (final, stack.logs("worker"))
    assert download_mesh(base, job["id"]).is_watertight


@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_api_image_holds_no_pipeline_and_submits_a_job(compose_stack):
    """The API image imports the API and submits a job itself; numpy, torch and open3d are absent."""
    script = (
        "import importlib.util, json, urllib.request\n"
        "present = [m for m in ('numpy', 'torch', 'open3d', 'cv2', 'trimesh') if importlib.util.find_spec(m)]\n"
        "assert not present, present\n"
        "import services.api.app.main, kombu.transport.redis, packaging\n"
        "body = json.dumps({'source': {'mission': 'msl', 'sol': 1000, 'sclk': '1', 'camera': 'navcam'}}).encode()\n"
        "req = urllib.request.Request('http://127.0.0.1:8000/v1/jobs', body, {'Content-Type': 'application/json'})\n"
        "print(json.load(urllib.request.urlopen(req, timeout=20))['id'])\n"
    )
    done = compose_stack.run("exec", "-T", "api", "python", "-c", script)
    job_id = done.stdout.strip().splitlines()[-1]
    # Queued through the API image's own Celery producer: a worker took it (NASA is unreachable to it).
    final = wait_final(compose_stack.base_url, job_id, timeout_s=120)
    assert final["status"] == "failed" and final["error"]["code"] == "source_unreachable", final
