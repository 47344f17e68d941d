"""The docker CLI run as a subprocess, and the cache directory every part of the package shares."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

#: Images, build caches, the compose plugin and the debootstrap tarball survive between runs here.
CACHE_DIR = Path(os.environ.get("MARSPRINT_DOCKER_CACHE", str(Path.home() / ".cache" / "marsprint-docker")))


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
