"""docker-compose.yml against the compose specification's rules that matter here, and run.

Static checks need no Docker.  `test_compose_commands_run_as_processes` starts every service's
command (Redis included) as a local process.  The images built and the stack driven through its
published port: tests/test_compose_containers.py.
"""

from __future__ import annotations

import ast
import re
import socket
import subprocess
import sys
import time
import uuid
from importlib.metadata import packages_distributions
from pathlib import Path

import httpx
import pytest

from scripts import image_requirements, localrun
from shared.config import Settings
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
