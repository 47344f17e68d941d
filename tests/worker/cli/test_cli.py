"""The ``marsprint`` command line as a user runs it: real subprocesses, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from services.worker.pipeline import synth

ROOT = Path(__file__).resolve().parents[3]


def marsprint(*args: str, cwd: Path | None = None, modules_to: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run the command line; with ``modules_to``, write the names of every module it loaded there."""
    entry = ["-m", "services.worker.cli.main"]
    if modules_to is not None:
        entry = ["-c", (
            "import atexit, json, runpy, sys; "
            f"atexit.register(lambda: open({str(modules_to)!r}, 'w').write(json.dumps(sorted(sys.modules)))); "
            "runpy.run_module('services.worker.cli.main', run_name='__main__')"
        )]  # fmt: skip
    return subprocess.run(
        [sys.executable, *entry, *args],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        timeout=600,
    )


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("scene")
    synth.write_scene(synth.make_scene(3), out)
    return out


def test_help_lists_every_command() -> None:
    res = marsprint("--help")
    assert res.returncode == 0
    for cmd in ("demo", "reconstruct", "mosaic", "disparity", "complete", "synth"):
        assert cmd in res.stdout
        sub = marsprint(cmd, "--help")
        assert sub.returncode == 0, sub.stderr
        assert "usage:" in sub.stdout


def test_unknown_command_names_every_command() -> None:
    # A run registers only the command it names; anything else gets the full parser's error.
    res = marsprint("reconstrut", "--left", "x.png")
    assert res.returncode == 2
    assert "invalid choice: 'reconstrut'" in res.stderr
    for cmd in ("demo", "reconstruct", "mosaic", "print-dem", "fetch", "rectify"):
        assert f"'{cmd}'" in res.stderr


@pytest.mark.slow
def test_reconstruct_writes_watertight_print(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = marsprint(
        "reconstruct",
        "--left", str(scene_dir / "left.png"),
        "--right", str(scene_dir / "right.png"),
        "--calibration", str(scene_dir / "calib.json"),
        "-o", str(out),
        modules_to=tmp_path / "modules.json",
    )
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    # The default (classical) path loads neither torch nor Open3D, nor other commands' modules.
    loaded = set(json.loads((tmp_path / "modules.json").read_text()))
    assert "services.worker.cli.reconstruct" in loaded
    assert not loaded & {"torch", "open3d", "services.worker.cli.mosaic", "shared.schemas.service"}
    for name in (
        "disparity.npy", "disparity.png", "depth.npy", "visible_points.ply", "completed.ply",
        "printable.stl", "printable.obj", "printable.3mf", "metrics.json", "preview.png",
    ):
        assert (out / name).is_file(), name
    mesh = trimesh.load(out / "printable.stl")
    assert mesh.is_watertight
    assert mesh.volume > 0
    # Longest horizontal side is the default print size (120 mm).
    extent = mesh.bounds[1] - mesh.bounds[0]
    assert max(extent[:2]) == pytest.approx(120.0, rel=0.01)
    report = json.loads((out / "metrics.json").read_text())
    for section in ("stereo", "completion", "printable", "resources", "input"):
        assert section in report
    assert report["printable"]["watertight"] is True
    assert 0.0 <= report["printable"]["inferred_fraction"] <= 1.0
    assert set(report["resources"]["stages"]) >= {"stereo", "completion", "printable"}
    # Progress lines reach stderr.
    assert "%]" in res.stderr


def _write_pair(tmp: Path, left: np.ndarray, right: np.ndarray) -> tuple[Path, Path]:
    lp, rp = tmp / "l.png", tmp / "r.png"
    Image.fromarray(left).save(lp)
    Image.fromarray(right).save(rp)
    return lp, rp


def _calib(tmp: Path, **over: object) -> Path:
    data: dict[str, object] = {"fx": 300.0, "fy": 300.0, "cx": 80.0, "cy": 60.0, "baseline_m": 0.2,
                               "width": 160, "height": 120}
    data.update(over)
    for k in [k for k, v in data.items() if v is None]:
        del data[k]
    p = tmp / "calib.json"
    p.write_text(json.dumps(data))
    return p


def _expect_clean_error(res: subprocess.CompletedProcess[str], code: str) -> None:
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    assert f"[{code}]" in res.stderr, res.stderr


def test_unequal_sizes_is_a_clear_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    lp, rp = _write_pair(tmp_path, rng.integers(0, 255, (120, 160), np.uint8),
                         rng.integers(0, 255, (100, 160), np.uint8))
    res = marsprint("reconstruct", "--left", str(lp), "--right", str(rp), "--calibration", str(_calib(tmp_path)),
                    "-o", str(tmp_path / "o"))
    _expect_clean_error(res, "image_size_mismatch")


def test_corrupt_file_is_a_clear_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    lp, rp = _write_pair(tmp_path, rng.integers(0, 255, (120, 160), np.uint8),
                         rng.integers(0, 255, (120, 160), np.uint8))
    lp.write_bytes(lp.read_bytes()[:60])
    res = marsprint("reconstruct", "--left", str(lp), "--right", str(rp), "--calibration", str(_calib(tmp_path)),
                    "-o", str(tmp_path / "o"))
    _expect_clean_error(res, "invalid_image")
    assert "left" in res.stderr


def test_zero_texture_pair_is_a_clear_error(tmp_path: Path) -> None:
    flat = np.full((120, 160), 128, np.uint8)
    lp, rp = _write_pair(tmp_path, flat, flat)
    res = marsprint("reconstruct", "--left", str(lp), "--right", str(rp), "--calibration", str(_calib(tmp_path)),
                    "-o", str(tmp_path / "o"))
    _expect_clean_error(res, "no_texture")


@pytest.mark.parametrize(
    ("override", "word"),
    [({"baseline_m": -0.2}, "baseline_m"), ({"fx": None}, "fx"), ({"cy": float("nan")}, "cy")],
)
def test_bad_calibration_names_the_key(tmp_path: Path, override: dict[str, object], word: str) -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (120, 160), np.uint8)
    lp, rp = _write_pair(tmp_path, img, img)
    calib = _calib(tmp_path, **override)
    if word == "cy":  # json.dumps writes NaN, which is what a careless client sends
        assert "NaN" in calib.read_text()
    res = marsprint("reconstruct", "--left", str(lp), "--right", str(rp), "--calibration", str(calib),
                    "-o", str(tmp_path / "o"))
    _expect_clean_error(res, "invalid_calibration")
    assert word in res.stderr


def test_complete_all_nan_depth_is_a_clear_error(tmp_path: Path) -> None:
    depth = np.full((120, 160), np.nan, np.float32)
    np.save(tmp_path / "d.npy", depth)
    res = marsprint("complete", "--depth", str(tmp_path / "d.npy"), "--calibration", str(_calib(tmp_path)),
                    "--completion", "default", "-o", str(tmp_path / "o"))
    _expect_clean_error(res, "no_valid_depth")


@pytest.mark.parametrize("method", ["alpha", "poisson", "hybrid", "diffusion", "terrain", "default"])
def test_complete_every_method_on_depth_with_holes(scene_dir: Path, tmp_path: Path, method: str) -> None:
    depth = np.load(scene_dir / "depth_gt.npy")
    h, w = depth.shape
    depth = depth.copy()
    depth[h // 3 : h // 2, w // 3 : w // 2] = np.nan  # a hole to complete
    np.save(tmp_path / "d.npy", depth)
    out = tmp_path / "o"
    res = marsprint("complete", "--depth", str(tmp_path / "d.npy"), "--calibration", str(scene_dir / "calib.json"),
                    "--completion", method, "-o", str(out))
    assert res.returncode == 0, res.stderr
    mesh = trimesh.load(out / "completed.ply")
    assert len(mesh.faces) > 100
    report = json.loads((out / "metrics.json").read_text())
    assert report["completion"]["chamfer"] > 0


def test_raft_without_weights_is_a_clear_error(scene_dir: Path, tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "services.worker.cli.main", "reconstruct",
         "--left", str(scene_dir / "left.png"), "--right", str(scene_dir / "right.png"),
         "--calibration", str(scene_dir / "calib.json"), "--stereo", "raft", "-o", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
        env={k: v for k, v in __import__("os").environ.items() if k != "MARSPRINT_RAFT_WEIGHTS"},
    )
    _expect_clean_error(res, "raft_weights_missing")


@pytest.mark.slow
def test_raft_realtime_with_a_checkpoint_reports_iterations_and_time(tmp_path: Path) -> None:
    import torch

    from shared.schemas import STUDY_CALIBRATION
    from tests.pipeline.learned.helpers import random_checkpoint

    weights = tmp_path / "raft-realtime.pth"
    torch.save(random_checkpoint("realtime"), weights)
    scene = tmp_path / "scene"
    synth.write_scene(synth.make_scene(2, calib=STUDY_CALIBRATION.rescaled(320, 240)), scene)
    out = tmp_path / "out"
    res = marsprint(
        "reconstruct", "--left", str(scene / "left.png"), "--right", str(scene / "right.png"),
        "--calibration", str(scene / "calib.json"), "--stereo", "raft-realtime", "--raft-weights", str(weights),
        "--raft-iters", "3", "--formats", "stl", "-o", str(out),
    )
    # Random (seeded) weights give a meaningless but deterministic disparity; the job must still
    # run through, with the matcher's own figures in the report.
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "metrics.json").read_text())
    learned = report["stereo"]["learned"]
    assert learned["iterations"] == 3 and learned["seconds"] > 0 and learned["device"] == "cpu"
    assert learned["weights"] == weights.name


def test_imports_without_gc_pauses_the_collector_and_restores_its_state() -> None:
    import gc

    from services.worker.cli import imports_without_gc

    assert gc.isenabled()
    with pytest.raises(RuntimeError), imports_without_gc():
        assert not gc.isenabled()
        raise RuntimeError("an import failed")
    assert gc.isenabled()
    gc.disable()
    try:
        with imports_without_gc():
            assert not gc.isenabled()
        assert not gc.isenabled()  # a collector paused by the caller stays paused
    finally:
        gc.enable()
    frozen = gc.get_freeze_count()
    try:
        with imports_without_gc(freeze=True):
            held = [[] for _ in range(100)]
        assert gc.isenabled()
        assert gc.get_freeze_count() >= frozen + len(held)
    finally:
        gc.unfreeze()
