"""The worker image's build-time smoke step: every pipeline module imports, a small job prints.

Run inside the image (services/worker/Dockerfile) as the user the worker runs as::

    python -m scripts.worker_smoke                 # imports, then the job
    python -m scripts.worker_smoke --imports-only  # imports (the image runs this as root for bytecode)

A system library a wheel loads only at run time (Open3D's libEGL, pymeshlab's libOpenGL) fails
the import of its stage or the job here, so the build fails instead of every job afterwards.
The job is the synthetic demo scene through ``marsprint reconstruct`` in every output format.
"""

from __future__ import annotations

import importlib
import io
import pkgutil
import sys
import tempfile
import time
from pathlib import Path


def import_every_stage() -> list[str]:
    """Import each module under ``services.worker.pipeline``; returns their names."""
    import services.worker.pipeline as pipeline

    names = [pipeline.__name__]
    for info in pkgutil.walk_packages(pipeline.__path__, prefix=pipeline.__name__ + "."):
        importlib.import_module(info.name)
        names.append(info.name)
    # Native parts loaded lazily by the learned matchers and the mesh tools.
    for name in ("torch", "open3d", "pymeshlab", "manifold3d", "cv2.ximgproc", "mc_cnn.weights", "c_libsgm"):
        importlib.import_module(name)
    return names


def run_small_job(work: Path) -> dict[str, int]:
    """Synthesise the demo scene and reconstruct it; returns the artifact sizes in bytes."""
    import trimesh

    from services.worker.cli.main import main as marsprint

    scene, out = work / "scene", work / "out"
    if marsprint(["synth", "--seed", "0", "-o", str(scene)]) != 0:
        raise SystemExit("smoke: marsprint synth failed")
    argv = ["reconstruct", "--left", str(scene / "left.png"), "--right", str(scene / "right.png")]
    argv += ["--calibration", str(scene / "calib.json"), "--formats", "stl,obj,3mf", "-o", str(out)]
    if marsprint(argv) != 0:
        raise SystemExit("smoke: marsprint reconstruct failed")
    sizes = {}
    for name in ("printable.stl", "printable.obj", "printable.3mf"):
        data = (out / name).read_bytes()
        mesh = trimesh.load(io.BytesIO(data), file_type=name.rsplit(".", 1)[1], force="mesh")
        if not mesh.is_watertight:
            raise SystemExit(f"smoke: {name} is not watertight")
        sizes[name] = len(data)
    return sizes


def import_worker() -> None:
    """Import what a Celery worker process loads besides the pipeline (its app, tasks, pool, transport)."""
    for name in (
        "services.worker.celery_app",
        "services.worker.tasks",
        "celery.bin.celery",
        "celery.apps.worker",
        "celery.worker.consumer",
        "celery.concurrency.prefork",
        "kombu.transport.redis",
        "billiard.pool",
    ):
        importlib.import_module(name)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Import every stage, run the job, print what was checked (``--imports-only``: no job)."""
    t0 = time.monotonic()
    names = import_every_stage()
    import_worker()
    t1 = time.monotonic()
    if "--imports-only" in (sys.argv[1:] if argv is None else argv):
        print(f"smoke: {len(names)} pipeline modules and the worker import ({t1 - t0:.1f} s)")
        return 0
    with tempfile.TemporaryDirectory(prefix="marsprint-smoke-") as tmp:
        sizes = run_small_job(Path(tmp))
    t2 = time.monotonic()
    print(f"smoke: {len(names)} pipeline modules import ({t1 - t0:.1f} s)")
    print(f"smoke: demo scene reconstructed, watertight in every format {sizes} ({t2 - t1:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
