"""The engine: the one that answers already (left as found), or a private dockerd started and stopped here."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from scripts.docker_engine.client import CACHE_DIR, compose_works, docker, engine_answers, log
from scripts.docker_engine.host_state import HostState
from scripts.docker_engine.install import install_compose_plugin, install_packages


@dataclass
class Engine:
    """A Docker engine for the CLI: ``env`` is what to run ``docker`` with."""

    env: dict[str, str]
    owned: bool
    process: subprocess.Popen[bytes] | None = None
    runtime_dir: Path | None = None
    data_root: Path | None = None
    before: HostState | None = None
    lock: int | None = None
    restored: list[str] = field(default_factory=list)

    def stop(self) -> None:
        """Stop a private engine by PID and put the host back as it was; a found engine is left alone."""
        if not self.owned or self.process is None:
            return
        assert self.runtime_dir is not None and self.before is not None
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=30)
        # Anything still running from this engine (containerd, shims) carries its exec root in argv.
        for pid in _pids_mentioning(str(self.runtime_dir)):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        for mount in _mounts_under([self.runtime_dir, *([self.data_root] if self.data_root else [])]):
            subprocess.run(["umount", "-l", mount], capture_output=True)
        self.restored = self.before.restore()
        shutil.rmtree(self.runtime_dir, ignore_errors=True)
        if self.lock is not None:
            os.close(self.lock)
            self.lock = None
        self.process = None


def _pids_mentioning(text: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if text.encode() in (entry / "cmdline").read_bytes():
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _mounts_under(dirs: list[Path]) -> list[str]:
    prefixes = tuple(str(d) + "/" for d in dirs)
    mounts = [line.split()[1] for line in Path("/proc/mounts").read_text().splitlines()]
    return sorted((m for m in mounts if m.startswith(prefixes)), key=len, reverse=True)


def start_private_engine(cache_dir: Path = CACHE_DIR) -> Engine:
    """Install what is missing and start a private dockerd; ``Engine.stop`` ends it."""
    install_packages()
    config_dir = cache_dir / "config"
    install_compose_plugin(config_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    # One private engine per data root: a second concurrent run gets a throw-away data root.
    lock = os.open(cache_dir / "data-root.lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        data_root = cache_dir / "data-root"
    except BlockingIOError:
        os.close(lock)
        lock = -1
        data_root = Path(tempfile.mkdtemp(prefix="data-root-", dir=cache_dir))
    # A short path: the engine's unix sockets live under it (108-byte limit).
    runtime_dir = Path(tempfile.mkdtemp(prefix="mpd-", dir="/tmp"))
    before = HostState.capture()
    sock = runtime_dir / "docker.sock"
    argv = [
        "dockerd",
        "--data-root", str(data_root),
        "--exec-root", str(runtime_dir / "exec"),
        "--pidfile", str(runtime_dir / "dockerd.pid"),
        "--host", f"unix://{sock}",
        "--iptables=false", "--ip6tables=false", "--ip-forward=false", "--ip-masq=false",
        "--bridge=none",
        "--storage-driver", "overlay2",
        "--log-level", "warn",
    ]  # fmt: skip
    log(f"starting dockerd (data root {data_root})")
    with open(runtime_dir / "dockerd.log", "wb") as out:
        process = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    env = {
        **os.environ,
        "DOCKER_HOST": f"unix://{sock}",
        "DOCKER_CONFIG": str(config_dir),
        "DOCKER_BUILDKIT": "1",
        # No buildx here: compose's own BuildKit client builds (without this it says so on every build).
        "COMPOSE_BAKE": "false",
    }
    env.pop("DOCKER_CONTEXT", None)
    engine = Engine(env, True, process, runtime_dir, data_root, before, lock if lock >= 0 else None)
    deadline = time.monotonic() + 60
    while not engine_answers(env):
        if process.poll() is not None or time.monotonic() > deadline:
            text = (runtime_dir / "dockerd.log").read_text(errors="replace")[-3000:]
            engine.stop()
            raise RuntimeError(f"dockerd did not come up:\n{text}")
        time.sleep(0.3)
    # A crashed earlier run may have left containers in the kept data root (restart policies bring
    # them back): this engine is ours alone, so it starts empty of them.
    ids = docker(env, "ps", "-aq").stdout.split()
    if ids:
        docker(env, "rm", "-f", "-v", *ids, check=False)
    docker(env, "network", "prune", "-f", check=False)
    docker(env, "volume", "prune", "-f", check=False)
    return engine


def find_or_start_engine(cache_dir: Path = CACHE_DIR) -> Engine:
    """Return the engine that answers already (left as found), else start a private one."""
    env = dict(os.environ)
    if engine_answers(env):
        if not compose_works(env):
            install_compose_plugin(cache_dir / "config")
            env["DOCKER_CONFIG"] = str(cache_dir / "config")
        return Engine(env, owned=False)
    return start_private_engine(cache_dir)


@contextlib.contextmanager
def engine(cache_dir: Path = CACHE_DIR) -> Iterator[Engine]:
    """``find_or_start_engine`` as a context: a private engine is stopped on exit."""
    found = find_or_start_engine(cache_dir)
    try:
        yield found
    finally:
        found.stop()


#: Services whose images compose builds.
BUILT_SERVICES = ("api", "worker", "worker-gpu")


def host_network_builds() -> dict[str, dict[str, dict[str, str]]]:
    """Compose override services building on the host's network (needed on the private engine)."""
    return {name: {"build": {"network": "host"}} for name in BUILT_SERVICES}
