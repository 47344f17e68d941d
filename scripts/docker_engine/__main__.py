"""The command line: ``python -m scripts.docker_engine base-images`` and ``... shell`` (see the package)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from scripts import docker_engine
from scripts.docker_engine.base_images import base_image_env
from scripts.docker_engine.client import CACHE_DIR, log
from scripts.docker_engine.daemon import engine, host_network_builds

ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    """``base-images``: print the exports for local base images; ``shell``: a private engine."""
    parser = argparse.ArgumentParser(
        prog="python -m scripts.docker_engine", description=(docker_engine.__doc__ or "").split("\n\n")[0]
    )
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
