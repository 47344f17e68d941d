"""docker-compose.yml against the compose specification's rules that matter here, and run.

Static checks need no Docker.  `test_compose_commands_run_as_processes` starts every service's
command (Redis included) as a local process.  `test_docker_compose_up` is the real thing: it builds
the images and drives the stack through the API's published port.  It uses the Docker engine that
answers, else installs and starts a private one, and builds local base images where Docker Hub is
out of reach (scripts/docker_engine/); it is skipped only where neither is possible (not root).
"""

from __future__ import annotations

import ast
import json
import os
import re
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import packages_distributions
from pathlib import Path

import httpx
import pytest

from scripts import image_requirements, localrun
from scripts.docker_engine import base_images, client, daemon, host_state
from shared.config import Settings
from tests.e2e.helpers import download_mesh, follow_events, submit, wait_final, wait_until
from tests.utils.redis_server import free_port

ROOT = Path(__file__).resolve().parents[1]
#: Top-level keys the compose specification defines.
TOP_LEVEL = {"version", "name", "services", "networks", "volumes", "configs", "secrets", "include", "models"}
SERVICE_KEYS = {
    "build",
    "command",
    "container_name",
    "depends_on",
    "deploy",
    "entrypoint",
    "env_file",
    "environment",
    "expose",
    "healthcheck",
    "image",
    "labels",
    "logging",
    "ports",
    "profiles",
    "restart",
    "stop_grace_period",
    "volumes",
    "working_dir",
    "user",
    "runtime",
    "gpus",
    "networks",
    "ulimits",
    "shm_size",
}
NAME = re.compile(r"^[a-zA-Z0-9][a-zA-Z0-9_.-]+$")


@pytest.fixture(scope="module")
def compose():
    return localrun.load_compose()


def named_volumes(service):
    return {v.split(":")[0]: v.split(":")[1] for v in service.get("volumes", []) if not v.startswith((".", "/"))}


def test_structure_follows_the_specification(compose):
    assert set(compose) <= TOP_LEVEL | {k for k in compose if k.startswith("x-")}
    assert {"redis", "api", "worker", "worker-gpu"} == set(compose["services"])
    for name, service in compose["services"].items():
        assert NAME.match(name)
        unknown = set(service) - SERVICE_KEYS
        assert not unknown, f"{name}: keys outside the spec: {unknown}"
        assert "image" in service or "build" in service, name
        assert isinstance(service["command"], list), f"{name}: exec-form command"
        if "build" in service:
            assert (ROOT / service["build"]["context"] / service["build"]["dockerfile"]).is_file()
        for dep, cond in service.get("depends_on", {}).items():
            assert dep in compose["services"] and cond["condition"] in {"service_started", "service_healthy"}
            if cond["condition"] == "service_healthy":
                assert "healthcheck" in compose["services"][dep]
        for volume in named_volumes(service):
            assert volume in compose["volumes"], f"{name} mounts undeclared volume {volume}"
        for value in (service.get("environment") or {}).values():
            assert isinstance(value, str), f"{name}: environment values must be strings"
        for port in service.get("ports", []):
            host, container = str(port).rsplit(":", 1)
            assert container.isdigit()


def test_redis_persists_append_only_on_a_volume(compose):
    redis = compose["services"]["redis"]
    assert redis["command"][:3] == ["redis-server", "--appendonly", "yes"]
    assert named_volumes(redis) == {"redis-data": "/data"}


def test_api_and_workers_share_redis_and_one_artifacts_volume(compose):
    services = compose["services"]
    for name in ("api", "worker", "worker-gpu"):
        env = services[name]["environment"]
        assert env["MARSPRINT_REDIS_URL"] == "redis://redis:6379/0"
        assert named_volumes(services[name]) == {"artifacts": env["MARSPRINT_ARTIFACT_DIR"]}
    assert services["api"]["ports"] == ["${MARSPRINT_API_PORT:-8000}:8000"]
    assert services["api"]["environment"]["MARSPRINT_API_PORT"] == "8000"


def test_workers_queues_concurrency_and_gpu_profile(compose):
    services = compose["services"]
    worker, gpu = services["worker"], services["worker-gpu"]
    assert worker["command"][worker["command"].index("--queues") + 1] == "cpu"
    assert "profiles" not in worker
    assert worker["environment"]["MARSPRINT_WORKER_CONCURRENCY"] == "${MARSPRINT_WORKER_CONCURRENCY:-}"
    assert gpu["profiles"] == ["gpu"]
    assert gpu["command"][gpu["command"].index("--queues") + 1] == "gpu"
    devices = gpu["deploy"]["resources"]["reservations"]["devices"]
    assert devices == [{"driver": "nvidia", "count": "all", "capabilities": ["gpu"]}]


def test_interpolation_matches_compose_semantics():
    env = {"SET": "v", "EMPTY": ""}
    assert localrun.interpolate("${SET:-d}/${EMPTY:-d}/${EMPTY-d}/${UNSET-d}/$SET/$${SET}", env) == "v/d//d/v/${SET}"
    with pytest.raises(ValueError, match="needed"):
        localrun.interpolate("${UNSET:?needed}", env)


def test_local_processes_get_the_compose_environment(compose):
    spec = localrun.process_spec(
        "worker",
        overrides=localrun.local_overrides("redis://127.0.0.1:1/0", Path("/tmp/a"), 8123),
        base_env={"MARSPRINT_WORKER_CONCURRENCY": "3", "PATH": "/usr/bin"},
        compose=compose,
    )
    assert spec.argv[1:5] == ["-m", "celery", "-A", "services.worker.celery_app"]
    assert spec.env["MARSPRINT_WORKER_CONCURRENCY"] == "3"
    assert spec.env["MARSPRINT_REDIS_URL"] == "redis://127.0.0.1:1/0"
    # An unset knob arrives empty, and Settings applies its own (only) default.
    assert spec.env["MARSPRINT_JOB_TIME_LIMIT_S"] == ""
    knobs = {k: v for k, v in spec.env.items() if k.startswith("MARSPRINT_")}
    with pytest.MonkeyPatch.context() as mp:
        for key, value in knobs.items():
            mp.setenv(key, value)
        conf = Settings(_env_file=None)
    assert conf.job_time_limit_s == Settings.model_fields["job_time_limit_s"].default
    assert conf.worker_concurrency == 3 and conf.redis_url == "redis://127.0.0.1:1/0"


@pytest.mark.e2e
@pytest.mark.slow
def test_up_refuses_an_api_port_already_in_use(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(localrun, "_run_dir", lambda: tmp_path / "run")
    monkeypatch.setattr(localrun, "start", lambda *a, **k: pytest.fail("nothing may start"))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        monkeypatch.setenv("MARSPRINT_API_PORT", str(port))
        assert localrun.port_in_use("127.0.0.1", port)
        assert localrun.up() == 1
    assert f"127.0.0.1:{port} is already in use" in capsys.readouterr().err
    assert not localrun.port_in_use("127.0.0.1", port)


def test_compose_commands_run_as_processes(tmp_path, compose):
    """Every service's own command, Redis included, started locally: the stack becomes ready."""
    redis_port, api_port = free_port(), free_port()
    redis_spec = localrun.ProcessSpec("redis", localrun.redis_command(redis_port, tmp_path, compose), {})
    procs = [localrun.start(redis_spec, tmp_path / "redis.log")]
    try:
        deadline = time.monotonic() + 10
        while not localrun.redis_answers("127.0.0.1", redis_port):
            assert time.monotonic() < deadline, (tmp_path / "redis.log").read_text()
            time.sleep(0.1)
        overrides = {
            **localrun.local_overrides(f"redis://127.0.0.1:{redis_port}/0", tmp_path / "artifacts", api_port),
            "MARSPRINT_REDIS_PREFIX": f"c{uuid.uuid4().hex[:6]}",
            "MARSPRINT_WORKER_HEARTBEAT_S": "1",
        }
        for name in ("worker", "api"):
            spec = localrun.process_spec(name, overrides=overrides, compose=compose)
            procs.append(localrun.start(spec, tmp_path / f"{name}.log"))
        base = f"http://127.0.0.1:{api_port}"
        assert localrun.wait_http(f"{base}/readyz", 90), (tmp_path / "worker.log").read_text()[-3000:]
        assert httpx.get(f"{base}/readyz").json()["queues"] == ["cpu"]
        # The append-only file is on: the compose command's persistence flags took effect.
        info = subprocess.run(
            ["redis-cli", "-p", str(redis_port), "config", "get", "appendonly"], capture_output=True, text=True
        )
        assert "yes" in info.stdout
    finally:
        for proc in reversed(procs):
            localrun.stop(proc.pid, timeout_s=15)
            proc.wait(timeout=30)


def test_compose_builds_from_base_image_arguments(compose):
    """Both images take their base as a build argument; compose passes Docker Hub's by default."""
    services = compose["services"]
    assert services["redis"]["image"] == "${MARSPRINT_REDIS_IMAGE:-redis:7.2-alpine}"
    for name in ("api", "worker", "worker-gpu"):
        args = services[name]["build"]["args"]
        assert args["BASE_IMAGE"] == "${MARSPRINT_BASE_IMAGE:-python:3.11-slim}"
        dockerfile = (ROOT / services[name]["build"]["dockerfile"]).read_text()
        assert "ARG BASE_IMAGE=python:3.11-slim" in dockerfile
        assert re.search(r"(?m)^FROM \$\{BASE_IMAGE\}$", dockerfile), "the final stage runs on the base image"
        assert re.search(r"(?m)^USER marsprint$", dockerfile) and "HEALTHCHECK" in dockerfile
    worker = services["worker"]["build"]["args"]
    assert worker["TORCH_INDEX_URL"] == "${MARSPRINT_TORCH_INDEX_URL-https://download.pytorch.org/whl/cpu}"


def test_dockerignore_keeps_local_state_out_of_the_context():
    ignored = {line.strip() for line in (ROOT / ".dockerignore").read_text().splitlines()}
    assert {".venv", ".git", "out", "var", "weights"} <= ignored


def _third_party_imports(*packages: str) -> set[str]:
    """Top-level modules outside the standard library and this repository that ``packages`` import."""
    names = set()
    for package in packages:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names |= {alias.name.split(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"services", "shared", "scripts", "__future__"}


def _listed(path: Path) -> set[str]:
    return set(image_requirements.pins(path.read_text()))


def test_image_requirement_lists_are_current():
    assert image_requirements.main(["--check"]) == 0, "run python -m scripts.image_requirements"
    pinned = image_requirements.pins((ROOT / "requirements.txt").read_text())
    for path in image_requirements.OUTPUTS.values():
        for name, line in image_requirements.pins(path.read_text()).items():
            assert pinned.get(name, line) == line, f"{path.name}: {line} differs from requirements.txt"


def test_api_image_list_covers_every_api_import_and_no_pipeline():
    listed = _listed(ROOT / "requirements-api.txt")
    assert not {"numpy", "torch", "open3d", "opencv-contrib-python-headless", "scipy", "trimesh"} & listed
    # kombu's Redis transport imports packaging (the image once lacked it): the extra is followed.
    assert {"packaging", "redis", "kombu"} <= listed
    dists = packages_distributions()
    for module in _third_party_imports("services/api", "shared"):
        # A bare extension module (manifold3d) is missing from the map: its name is its distribution's.
        owners = {image_requirements.canonicalize_name(d) for d in dists.get(module, [module])}
        assert owners & listed, f"the API imports {module} ({owners}), absent from requirements-api.txt"


def test_worker_image_list_covers_every_worker_import():
    listed = _listed(ROOT / "requirements-worker.txt")
    dists = packages_distributions()
    # Installed by scripts/setup_extras.sh with --no-deps (see there why), not from the list.
    extras = {"mc_cnn", "c_libsgm"}
    for module in _third_party_imports("services/worker", "shared") - extras:
        # A bare extension module (manifold3d) is missing from the map: its name is its distribution's.
        owners = {image_requirements.canonicalize_name(d) for d in dists.get(module, [module])}
        assert owners & listed, f"the worker imports {module} ({owners}), absent from requirements-worker.txt"
    assert not {"pytest", "mypy", "ruff", "selenium", "schemathesis", "moto"} & listed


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
