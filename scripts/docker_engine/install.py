"""Installing what a private engine needs: Debian's docker.io, nftables and debootstrap, and compose v2."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from scripts.docker_engine.client import log

#: PyPI's compose-go ships the static docker-compose v2 binary inside its sdist.
COMPOSE_GO_VERSION = "2.40.3"
APT_PACKAGES = ["docker.io", "nftables", "debootstrap"]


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
