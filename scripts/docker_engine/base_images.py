"""Base images: Debian-built stand-ins for python:3.11-slim and redis:7.2-alpine where Docker Hub is out of reach.

Also the machine's apt sources, pip find-links and CA bundle they are built from, and the compose
variables naming whichever base images are usable.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from scripts.docker_engine.client import CACHE_DIR, docker, log
from scripts.docker_engine.install import install_packages

DEFAULT_BASE_IMAGE = "python:3.11-slim"
DEFAULT_REDIS_IMAGE = "redis:7.2-alpine"
LOCAL_DEBIAN_IMAGE = "marsprint-local/debian:bookworm"
LOCAL_BASE_IMAGE = "marsprint-local/python:3.11-bookworm"
LOCAL_BUILDER_IMAGE = "marsprint-local/python-build:3.11-bookworm"
LOCAL_REDIS_IMAGE = "marsprint-local/redis:bookworm"
#: Bump to rebuild the local base images (their recipe below changed).
LOCAL_RECIPE = "2"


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
