"""``marsprint print-dem`` end to end on a generated GeoTIFF: real subprocess, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import rasterio
import trimesh
from rasterio.transform import Affine

from services.worker import prepare

ROOT = Path(__file__).resolve().parents[3]


def marsprint(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.worker.cli.main", *args],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip


def _crater_dtm(path: Path) -> Path:
    """A 1 m/px orbital-style DTM (Mars equidistant cylindrical) of a 40 m crater, nodata in a corner."""
    h, w = 160, 200
    e, n = np.meshgrid(np.arange(w) + 0.5, np.arange(h)[::-1] + 0.5)  # file rows run north to south
    r = np.hypot(e - 100.0, n - 80.0)
    z = -2500.0 - 6.0 * np.exp(-((r / 20.0) ** 2)) + 2.0 * np.exp(-(((r - 22.0) / 4.0) ** 2))
    z[:20, :30] = -32767.0
    with rasterio.open(
        path, "w", driver="GTiff", width=w, height=h, count=1, dtype="float32", nodata=-32767.0,
        crs="IAU_2015:49910", transform=Affine(1.0, 0.0, 5000.0, 0.0, -1.0, 9000.0),
    ) as dst:  # fmt: skip
        dst.write(z.astype(np.float32)[None])
    return path


def test_print_dem_cuts_the_region_and_writes_every_file(tmp_path: Path) -> None:
    dtm = _crater_dtm(tmp_path / "crater.tif")
    out = tmp_path / "out"
    # The file's coordinates: columns from e = 5000, rows from n = 9000 southward (160 m).
    res = marsprint("print-dem", str(dtm), "--region", "5060,5140,8890,8950", "--print-size-mm", "80", "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    report = json.loads((out / "metrics.json").read_text())
    printed = report["printable"]
    assert printed["watertight"] and printed["footprint"] == "region"
    # 80 m × 60 m at 80 mm: the cell centres inside the bounds, so within one cell (1 mm) of 80 × 60 mm.
    assert max(printed["bbox_mm"][:2]) == 80.0
    assert np.allclose(printed["bbox_mm"][:2], [80.0, 60.0], atol=1.05)
    assert printed["measured_fraction"] == 1.0
    assert report["dem"]["frame"] == "IAU_2015:49910" and report["dem"]["cell_m"] == 1.0
    assert report["options"]["region"] == {"e_min": 5060.0, "e_max": 5140.0, "n_min": 8890.0, "n_max": 8950.0}
    for name in ("printable.stl", "printable.obj", "printable.3mf", "dem.tif", "uncertainty.ply", "uncertainty.obj",
                 "preview.png", "metrics.json"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    stl = trimesh.load(out / "printable.stl")
    assert stl.is_watertight and stl.volume > 0
    # The crater (8 m deep rim to floor, 80 mm for 80 m): relief of about 8 mm over the 3 mm base.
    assert 9.0 < printed["bbox_mm"][2] < 12.0
    again = prepare.load_dem(out / "dem.tif", max_pixels=10**7)
    assert again.frame == "IAU_2015:49910" and again.cell_m == 1.0


def test_print_dem_refuses_a_region_outside_the_dtm_and_a_non_dem(tmp_path: Path) -> None:
    dtm = _crater_dtm(tmp_path / "crater.tif")
    res = marsprint("print-dem", str(dtm), "--region", "0,10,0,10", "-o", str(tmp_path / "out"))
    assert res.returncode == 2
    assert "[region_outside_data]" in res.stderr and "Traceback" not in res.stderr
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"II*\x00 definitely not a tiff")
    res = marsprint("print-dem", str(junk), "-o", str(tmp_path / "out2"))
    assert res.returncode == 2 and "[invalid_dem]" in res.stderr
    res = marsprint("print-dem", str(dtm), "--region", "1,2,3", "-o", str(tmp_path / "out3"))
    assert res.returncode == 2 and "--region" in res.stderr
