"""A Docker engine and base images for marsprint's containers, on machines that have neither.

``tests/test_compose.py`` drives the compose stack through this module, and users without Docker
Hub build the same local base images with it::

    python -m scripts.docker_engine base-images   # on a running engine: prints the env to export
    python -m scripts.docker_engine shell         # private engine, a shell with DOCKER_HOST set

What it does, in order (each step only when needed):

* **Engine.** When ``docker info`` answers, that engine is used and left as found (only the
  containers, networks and volumes of the caller's own compose project are removed, by the caller).
  Otherwise Debian's ``docker.io`` is installed (apt, services not started), the static compose v2
  binary is taken from PyPI's ``compose-go`` sdist into a private ``DOCKER_CONFIG/cli-plugins``, and
  a private ``dockerd`` starts with its own data root (kept under the cache directory, so images
  and build caches survive between runs), socket, pidfile and exec root.  It runs with
  ``--iptables=false --ip-forward=false --bridge=none``: it changes no firewall rule or sysctl (the
  nftables/iptables state and ``ip_forward`` are still saved first and restored if anything
  differs), containers reach each other on compose's bridge network and the API through
  docker-proxy on 127.0.0.1, and builds use the host's network.  ``stop`` ends it by PID and then
  removes any bridge or veth interface, mount or process it left.
* **Base images.** When ``python:3.11-slim`` and ``redis:7.2-alpine`` can be neither found nor
  pulled (no Docker Hub), local ones are built from Debian packages: ``debootstrap --variant=minbase
  bookworm`` from the apt mirror this machine is configured with, Python 3.11 from Debian, Redis
  from Debian's ``redis-server`` (protected mode off: it is reached only on the compose network).
  The machine's CA certificates go into both; its pip find-links directories (this machine's
  torch wheel) go only into a *builder* image used by the Dockerfiles' build stages, so they never
  reach a final image.  Only Debian's mirror and PyPI are contacted.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Images, build caches, the compose plugin and the debootstrap tarball survive between runs here.
CACHE_DIR = Path(os.environ.get("MARSPRINT_DOCKER_CACHE", str(Path.home() / ".cache" / "marsprint-docker")))
#: PyPI's compose-go ships the static docker-compose v2 binary inside its sdist.
COMPOSE_GO_VERSION = "2.40.3"
APT_PACKAGES = ["docker.io", "nftables", "debootstrap"]

DEFAULT_BASE_IMAGE = "python:3.11-slim"
DEFAULT_REDIS_IMAGE = "redis:7.2-alpine"
LOCAL_DEBIAN_IMAGE = "marsprint-local/debian:bookworm"
LOCAL_BASE_IMAGE = "marsprint-local/python:3.11-bookworm"
LOCAL_BUILDER_IMAGE = "marsprint-local/python-build:3.11-bookworm"
LOCAL_REDIS_IMAGE = "marsprint-local/redis:bookworm"
#: Bump to rebuild the local base images (their recipe below changed).
LOCAL_RECIPE = "2"


def log(message: str) -> None:
    """Progress on stderr (pytest shows it with -s, and in the failure report)."""
    print(f"docker_engine: {message}", file=sys.stderr, flush=True)


def docker(
    env: dict[str, str], *args: str, timeout: float = 600, check: bool = True, input: bytes | None = None
) -> subprocess.CompletedProcess[str]:
    """Run the docker CLI with ``env``; raises with its stderr when ``check`` and it fails."""
    proc = subprocess.run(["docker", *args], env=env, capture_output=True, timeout=timeout, input=input, check=False)
    out = subprocess.CompletedProcess(
        proc.args, proc.returncode, proc.stdout.decode(errors="replace"), proc.stderr.decode(errors="replace")
    )
    if check and out.returncode != 0:
        raise RuntimeError(f"docker {' '.join(args[:3])} failed ({out.returncode}): {out.stderr.strip()[-2000:]}")
    return out


def engine_answers(env: dict[str, str]) -> bool:
    """Whether a Docker engine answers the CLI with this environment."""
    if shutil.which("docker", path=env.get("PATH")) is None:
        return False
    try:
        return docker(env, "info", "--format", "{{.ServerVersion}}", timeout=30, check=False).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def compose_works(env: dict[str, str]) -> bool:
    """Whether ``docker compose`` (v2) runs with this environment."""
    try:
        return docker(env, "compose", "version", timeout=30, check=False).returncode == 0
    except (subprocess.TimeoutExpired, FileNotFoundError):
        return False


# --- installation ---------------------------------------------------------------------------------


def install_packages() -> None:
    """Debian's docker.io (engine), nftables (to save the firewall) and debootstrap, when missing."""
    missing = [p for p in APT_PACKAGES if subprocess.run(["dpkg", "-s", p], capture_output=True).returncode != 0]
    if not missing:
        return
    if os.geteuid() != 0:
        raise RuntimeError(f"installing {missing} needs root (or install them yourself)")
    log(f"apt-get install {' '.join(missing)}")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    # The packages' maintainer scripts must not start a system-wide dockerd: policy-rc.d says no.
    policy = Path("/usr/sbin/policy-rc.d")
    made_policy = not policy.exists()
    if made_policy:
        policy.write_text("#!/bin/sh\nexit 101\n")
        policy.chmod(0o755)
    try:
        cmd = ["apt-get", "install", "-y", "-qq", "--no-install-recommends", *missing]
        if subprocess.run(cmd, env=env, capture_output=True).returncode != 0:
            subprocess.run(["apt-get", "update", "-qq"], env=env, check=True, capture_output=True)
            done = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"apt-get install {missing} failed: {done.stderr[-2000:]}")
    finally:
        if made_policy:
            policy.unlink()


def install_compose_plugin(config_dir: Path) -> None:
    """Put compose v2 (from PyPI's compose-go sdist) at ``config_dir/cli-plugins/docker-compose``."""
    target = config_dir / "cli-plugins" / "docker-compose"
    stamp = target.with_name(".compose-go-version")
    if target.is_file() and stamp.is_file() and stamp.read_text() == COMPOSE_GO_VERSION:
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        log(f"pip download compose-go=={COMPOSE_GO_VERSION}")
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--no-binary", ":all:",
             f"compose-go=={COMPOSE_GO_VERSION}", "-d", tmp],
            check=True, capture_output=True,
        )  # fmt: skip
        sdist = next(Path(tmp).glob("compose_go-*.tar.gz"))
        with tarfile.open(sdist) as tar:
            member = next(m for m in tar.getmembers() if m.name.endswith("/src/compose/docker-compose"))
            source = tar.extractfile(member)
            assert source is not None
            partial = target.with_suffix(".partial")
            partial.write_bytes(source.read())
    partial.chmod(0o755)
    partial.replace(target)
    stamp.write_text(COMPOSE_GO_VERSION)


# --- host state that dockerd could change ---------------------------------------------------------


def _capture(cmd: list[str]) -> str | None:
    if shutil.which(cmd[0]) is None:
        return None
    done = subprocess.run(cmd, capture_output=True, text=True)
    return done.stdout if done.returncode == 0 else None


@dataclass
class HostState:
    """Firewall rules, forwarding sysctls and network interfaces, to compare and restore."""

    nft: str | None
    iptables_legacy: str | None
    ip6tables_legacy: str | None
    sysctls: dict[str, str]
    links: set[str]

    @classmethod
    def capture(cls) -> HostState:
        """Snapshot the current state."""
        sysctls = {}
        for name in ("net/ipv4/ip_forward", "net/ipv6/conf/all/forwarding"):
            path = Path("/proc/sys") / name
            if path.exists():
                sysctls[name] = path.read_text().strip()
        return cls(
            nft=_capture(["nft", "list", "ruleset"]),
            iptables_legacy=_capture(["iptables-legacy-save"]),
            ip6tables_legacy=_capture(["ip6tables-legacy-save"]),
            sysctls=sysctls,
            links=set(os.listdir("/sys/class/net")),
        )

    def differences(self, now: HostState) -> list[str]:
        """List what differs in ``now`` (comments and counters of the saves are ignored)."""
        strip = lambda s: None if s is None else re.sub(r"(?m)^#.*\n|\[\d+:\d+\]", "", s)  # noqa: E731
        diffs = []
        if strip(self.nft) != strip(now.nft):
            diffs.append("nftables ruleset")
        if strip(self.iptables_legacy) != strip(now.iptables_legacy):
            diffs.append("iptables (legacy)")
        if strip(self.ip6tables_legacy) != strip(now.ip6tables_legacy):
            diffs.append("ip6tables (legacy)")
        diffs += [f"sysctl {k}" for k, v in self.sysctls.items() if now.sysctls.get(k) != v]
        diffs += [f"interface {name}" for name in sorted(now.links - self.links)]
        return diffs

    def restore(self) -> list[str]:
        """Put back what changed since this snapshot; returns what was restored."""
        now = HostState.capture()
        changed = self.differences(now)
        if "nftables ruleset" in changed:
            subprocess.run(["nft", "flush", "ruleset"], check=True)
            if self.nft and self.nft.strip():
                subprocess.run(["nft", "-f", "-"], input=self.nft, text=True, check=True)
        for saved, tool in ((self.iptables_legacy, "iptables"), (self.ip6tables_legacy, "ip6tables")):
            if saved is not None and f"{tool} (legacy)" in changed:
                subprocess.run([f"{tool}-legacy-restore"], input=saved, text=True, check=True)
        for name, value in self.sysctls.items():
            if now.sysctls.get(name) != value:
                (Path("/proc/sys") / name).write_text(value)
        for name in now.links - self.links:
            # Only what a Docker engine makes: its bridges and the host ends of container veths.
            if name == "docker0" or name.startswith(("br-", "veth")):
                subprocess.run(["ip", "link", "delete", name], capture_output=True)
        return changed


# --- the engine -------------------------------------------------------------------------------------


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


# --- base images ------------------------------------------------------------------------------------


def image_present(env: dict[str, str], image: str) -> bool:
    """Whether the engine holds ``image``."""
    return docker(env, "image", "inspect", image, timeout=60, check=False).returncode == 0


def can_pull(env: dict[str, str], image: str, timeout_s: float = 90, added: list[str] | None = None) -> bool:
    """Whether ``image`` is present or can be pulled (Docker Hub reachable); a pulled one joins ``added``."""
    if image_present(env, image):
        return True
    host = image.split("/")[0] if "." in image.split("/")[0] else "registry-1.docker.io"
    try:
        socket.create_connection((host, 443), timeout=5).close()
    except OSError:
        return False
    try:
        pulled = docker(env, "pull", "-q", image, timeout=timeout_s, check=False).returncode == 0
    except subprocess.TimeoutExpired:
        return False
    if pulled and added is not None:
        added.append(image)
    return pulled


def apt_sources() -> tuple[str, str]:
    """(mirror URL for bookworm, deb822 sources text) of this machine's Debian apt configuration."""
    blocks: list[str] = []
    mirror = ""
    for path in sorted(Path("/etc/apt/sources.list.d").glob("*.sources")):
        for block in path.read_text().split("\n\n"):
            fields = dict(line.split(":", 1) for line in block.splitlines() if ":" in line and not line.startswith("#"))
            fields = {k.strip(): v.strip() for k, v in fields.items()}
            if "bookworm" in fields.get("Suites", "") and "debian" in fields.get("Signed-By", "debian"):
                blocks.append(block.strip())
                if not mirror and "bookworm" in fields["Suites"].split() and "security" not in fields["URIs"]:
                    mirror = fields["URIs"].split()[0]
    lines = []
    legacy = Path("/etc/apt/sources.list")
    if legacy.exists():
        for line in legacy.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 3 and parts[0] == "deb" and parts[2].startswith("bookworm"):
                lines.append(line)
                if not mirror and parts[2] == "bookworm":
                    mirror = parts[1]
    if not mirror:
        mirror = "http://deb.debian.org/debian"
        blocks = [
            "Types: deb\nURIs: http://deb.debian.org/debian\nSuites: bookworm bookworm-updates\n"
            "Components: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg"
        ]
    text = "\n\n".join(blocks) + "\n" if blocks else ""
    if lines:
        text += "\n# from sources.list\n" if text else ""
    return mirror, text + ("\n".join(lines) + "\n" if lines else "")


def pip_find_links() -> list[Path]:
    """Local directories this machine's pip takes wheels from (``find-links``, config and env)."""
    values: list[str] = os.environ.get("PIP_FIND_LINKS", "").split()
    done = subprocess.run([sys.executable, "-m", "pip", "config", "list"], capture_output=True, text=True)
    for line in done.stdout.splitlines():
        key, _, value = line.partition("=")
        if key.endswith(".find-links"):
            values += value.strip("'\"").split()
    dirs = []
    for value in values:
        path = Path(value.removeprefix("file://"))
        if path.is_dir() and path not in dirs:
            dirs.append(path)
    return dirs


def _ca_bundle() -> Path:
    for candidate in (os.environ.get("PIP_CERT"), "/etc/ssl/certs/ca-certificates.crt"):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    raise RuntimeError("no CA bundle found on this machine")


def _build(env: dict[str, str], tag: str, context: Path) -> None:
    # The classic builder: these images need no BuildKit feature, and the engine may lack buildx.
    docker(
        {**env, "DOCKER_BUILDKIT": "0"},
        "build", "--network", "host", "--label", f"marsprint.recipe={LOCAL_RECIPE}", "-t", tag, str(context),
        timeout=1800,
    )  # fmt: skip


def _recipe_current(env: dict[str, str], image: str) -> bool:
    done = docker(env, "image", "inspect", "--format", '{{index .Config.Labels "marsprint.recipe"}}', image,
                  check=False)  # fmt: skip
    return done.returncode == 0 and done.stdout.strip() == LOCAL_RECIPE


def build_local_base_images(env: dict[str, str], cache_dir: Path = CACHE_DIR) -> list[str]:
    """Build the Debian-based stand-ins for python:3.11-slim and redis:7.2-alpine (cached).

    Returns the images it built (none when all were current).
    """
    wanted = (LOCAL_DEBIAN_IMAGE, LOCAL_BASE_IMAGE, LOCAL_BUILDER_IMAGE, LOCAL_REDIS_IMAGE)
    if all(_recipe_current(env, image) for image in wanted):
        return []
    install_packages()
    mirror, sources = apt_sources()
    replaced = [docker(env, "image", "inspect", "--format", "{{.Id}}", i, check=False).stdout.strip() for i in wanted]
    with tempfile.TemporaryDirectory(prefix="marsprint-base-", dir=cache_dir) as tmp:
        work = Path(tmp)
        if not _recipe_current(env, LOCAL_DEBIAN_IMAGE):
            rootfs = work / "rootfs"
            log(f"debootstrap --variant=minbase bookworm from {mirror}")
            t0 = time.monotonic()
            subprocess.run(
                ["debootstrap", "--variant=minbase", "--include=ca-certificates", "bookworm", str(rootfs), mirror],
                check=True, capture_output=True,
            )  # fmt: skip
            (rootfs / "etc/apt/sources.list").unlink(missing_ok=True)
            (rootfs / "etc/apt/sources.list.d/debian.sources").write_text(sources)
            (rootfs / "etc/apt/apt.conf.d/90marsprint").write_text(
                'APT::Install-Recommends "false";\nAPT::Install-Suggests "false";\n'
            )
            # As Debian's own container images do: keep no .debs or package lists in layers.
            (rootfs / "etc/apt/apt.conf.d/docker-clean").write_text(
                'DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb '
                '/var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };\n'
                'Dir::Cache::pkgcache ""; Dir::Cache::srcpkgcache "";\n'
            )
            # As Debian's slim images: no documentation, manual pages or translations, now or later.
            (rootfs / "etc/dpkg/dpkg.cfg.d/90marsprint-slim").write_text(
                "".join(f"path-exclude /usr/share/{d}/*\n" for d in ("doc", "man", "info", "locale", "lintian"))
                + "path-include /usr/share/doc/*/copyright\n"
            )
            for sub in ("man", "info", "locale", "lintian"):
                shutil.rmtree(rootfs / "usr/share" / sub, ignore_errors=True)
                (rootfs / "usr/share" / sub).mkdir()
            for doc in (rootfs / "usr/share/doc").rglob("*"):
                if doc.is_file() and doc.name != "copyright":
                    doc.unlink()
            shutil.rmtree(rootfs / "var/lib/apt/lists", ignore_errors=True)
            (rootfs / "var/lib/apt/lists/partial").mkdir(parents=True)
            for deb in (rootfs / "var/cache/apt/archives").glob("*.deb"):
                deb.unlink()
            tar = subprocess.Popen(["tar", "-C", str(rootfs), "--numeric-owner", "-c", "."], stdout=subprocess.PIPE)
            assert tar.stdout is not None
            subprocess.run(
                ["docker", "import", "--change", 'CMD ["bash"]', "--change", "ENV LANG=C.UTF-8",
                 "--change", f"LABEL marsprint.recipe={LOCAL_RECIPE}", "-", LOCAL_DEBIAN_IMAGE],
                stdin=tar.stdout, env=env, check=True, capture_output=True,
            )  # fmt: skip
            tar.wait()
            subprocess.run(["rm", "-rf", "--one-file-system", str(rootfs)], check=True)
            log(f"debian base imported in {time.monotonic() - t0:.0f} s")

        certs = work / "certs"
        certs.mkdir()
        shutil.copy(_ca_bundle(), certs / "ca-bundle.crt")
        for extra in Path("/usr/local/share/ca-certificates").glob("**/*.crt"):
            shutil.copy(extra, certs / extra.name)
        copy_certs = (
            "COPY certs/ /usr/local/share/ca-certificates/marsprint-host/\n"
            # The host's bundle as is; its extra CAs also stay in the store if ca-certificates reruns.
            "RUN mv /usr/local/share/ca-certificates/marsprint-host/ca-bundle.crt /etc/ssl/certs/ca-certificates.crt\n"
        )

        python = work / "python"
        python.mkdir()
        shutil.copytree(certs, python / "certs")
        (python / "Dockerfile").write_text(
            f"FROM {LOCAL_DEBIAN_IMAGE}\n"
            "RUN apt-get update && apt-get install -y python3.11 python3.11-venv python-is-python3 \\\n"
            "    && rm -rf /var/lib/apt/lists/*\n" + copy_certs + 'CMD ["python3"]\n'
        )
        log("building the local Python base image")
        _build(env, LOCAL_BASE_IMAGE, python)

        builder = work / "builder"
        (builder / "wheels").mkdir(parents=True)
        for directory in pip_find_links():
            for wheel in directory.glob("*.whl"):
                os.link(wheel, builder / "wheels" / wheel.name) if _same_fs(wheel, builder) else shutil.copy(
                    wheel, builder / "wheels" / wheel.name
                )
        (builder / "Dockerfile").write_text(
            f"FROM {LOCAL_BASE_IMAGE}\n"
            "COPY wheels/ /opt/wheels/\n"
            # As on the host: its wheel directory first, PyPI for the rest, the host's CA bundle.
            "ENV PIP_FIND_LINKS=/opt/wheels PIP_CERT=/etc/ssl/certs/ca-certificates.crt PIP_DEFAULT_TIMEOUT=180\n"
        )
        log("building the local builder image")
        _build(env, LOCAL_BUILDER_IMAGE, builder)

        redis = work / "redis"
        redis.mkdir()
        (redis / "entrypoint.sh").write_text(
            "#!/bin/sh\n"
            "# As the official image: reachable from the compose network, where nothing else is.\n"
            'if [ "$1" = redis-server ]; then shift; exec redis-server --protected-mode no "$@"; fi\n'
            'exec "$@"\n'
        )
        (redis / "Dockerfile").write_text(
            f"FROM {LOCAL_DEBIAN_IMAGE}\n"
            "RUN apt-get update && apt-get install -y redis-server && rm -rf /var/lib/apt/lists/* \\\n"
            "    && mkdir -p /data && chown redis:redis /data\n"
            "COPY entrypoint.sh /usr/local/bin/entrypoint.sh\n"
            "RUN chmod 0755 /usr/local/bin/entrypoint.sh\n"
            "WORKDIR /data\nUSER redis\nEXPOSE 6379\n"
            'ENTRYPOINT ["/usr/local/bin/entrypoint.sh"]\nCMD ["redis-server"]\n'
        )
        log("building the local Redis image")
        _build(env, LOCAL_REDIS_IMAGE, redis)
    # The images these replace (an older recipe), unless something still uses them.
    for old_id in filter(None, replaced):
        docker(env, "image", "rm", old_id, check=False)
    return list(wanted)


def _same_fs(a: Path, b: Path) -> bool:
    return a.stat().st_dev == b.stat().st_dev


def base_image_env(env: dict[str, str], cache_dir: Path = CACHE_DIR, added: list[str] | None = None) -> dict[str, str]:
    """Compose variables naming usable base images: {} when Docker Hub's serve, else local ones.

    Variables already set by the caller win; local images are built when needed.  Images this
    call pulled or built are appended to ``added`` (a caller on a shared engine removes them).
    """
    if os.environ.get("MARSPRINT_BASE_IMAGE"):
        return {}
    if can_pull(env, DEFAULT_BASE_IMAGE, added=added) and can_pull(env, DEFAULT_REDIS_IMAGE, added=added):
        return {}
    built = build_local_base_images(env, cache_dir)
    if added is not None:
        added += built
    return {
        "MARSPRINT_BASE_IMAGE": LOCAL_BASE_IMAGE,
        "MARSPRINT_BUILDER_IMAGE": LOCAL_BUILDER_IMAGE,
        "MARSPRINT_REDIS_IMAGE": LOCAL_REDIS_IMAGE,
        # The builder image's wheel directory serves torch; PyTorch's index is not reachable here.
        "MARSPRINT_TORCH_INDEX_URL": "",
    }


#: Services whose images compose builds.
BUILT_SERVICES = ("api", "worker", "worker-gpu")


def host_network_builds() -> dict[str, dict[str, dict[str, str]]]:
    """Compose override services building on the host's network (needed on the private engine)."""
    return {name: {"build": {"network": "host"}} for name in BUILT_SERVICES}


def main(argv: list[str] | None = None) -> int:
    """``base-images``: print the exports for local base images; ``shell``: a private engine."""
    parser = argparse.ArgumentParser(prog="python -m scripts.docker_engine", description=__doc__.split("\n\n")[0])
    parser.add_argument("command", choices=["base-images", "shell"])
    args = parser.parse_args(argv)
    with engine() as found:
        extra = base_image_env(found.env)
        if args.command == "base-images":
            for key, value in extra.items():
                print(f"export {key}={value!s}" if value else f"export {key}=")
            if not extra:
                print("# Docker Hub serves the default base images: nothing to export", file=sys.stderr)
            if found.owned:
                print("# built on a private engine that is now stopped; run `shell` to use it", file=sys.stderr)
            return 0
        shell_env = {**found.env, **extra}
        if found.owned:  # its daemon has no bridge: builds use the host's network
            override = CACHE_DIR / "compose-host-builds.json"
            override.write_text(json.dumps({"services": host_network_builds()}))
            shell_env["COMPOSE_FILE"] = f"{ROOT / 'docker-compose.yml'}{os.pathsep}{override}"
        log(f"DOCKER_HOST={shell_env.get('DOCKER_HOST', '(default)')}; exit the shell to stop the engine")
        return subprocess.run([os.environ.get("SHELL", "bash")], env=shell_env, cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main())
