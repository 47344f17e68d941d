"""A DEM job end to end: the print, every file, the report's DEM and sigma figures, progress and cancel."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from services.worker import prepare
from services.worker.pipeline import dem_job
from services.worker.pipeline.export import load_mesh
from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.run import RunContext
from shared.errors import CancelledError, RegionOutsideDataError
from shared.schemas import JobOptions


def _fused_like_dem() -> Dem:
    """A wedge of measured ground (as one Navcam pair sees it), sigma growing with range, a filled hole."""
    h, w = 90, 120
    e, n = np.meshgrid((np.arange(w) - 60) * 0.05, np.arange(h) * 0.05 + 1.0)
    height = 0.1 * np.sin(1.3 * e) * np.cos(0.9 * n)
    wedge = np.abs(e) <= 0.4 * n
    measured = wedge.copy()
    measured[40:46, 55:65] = False  # an occlusion, filled by the fusion (inferred)
    sigma = np.where(wedge, 0.002 * n**2, np.nan)
    sigma[~measured & wedge] *= 3.0
    count = np.where(measured, 4, 0).astype(np.int32)
    return Dem(np.where(wedge, height, np.nan), sigma, count, measured, np.array([-3.0, 1.0]), 0.05,
               "rover(site=17,drive=1064)")  # fmt: skip


def test_a_dem_job_writes_the_print_its_files_and_a_report_with_sigma(tmp_path):
    stages = []
    ctx = RunContext(JobOptions(vertical_exaggeration=2.0), tmp_path, progress=lambda s, f: stages.append((s, f)))
    report = dem_job.print_dem_job(
        _fused_like_dem(), ctx, source={"mission": "m2020", "sol": 395},
        extra_sections={"mosaic": {"pairs": [], "frame": "rover(site=17,drive=1064)", "cell_m": 0.05,
                                   "dem_shape": [90, 120], "scale_mm_per_m": 20.0}},
    )  # fmt: skip
    assert [s for s, _ in stages] == ["printable", "export", "metrics", "preview", "done"]
    assert sorted(report.artifacts) == sorted(
        ["dem.tif", "printable.stl", "printable.obj", "printable.3mf", "uncertainty.ply", "uncertainty.obj",
         "preview.png"]
    )  # fmt: skip
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["mosaic"]["dem_shape"] == [90, 120] and written["credit"]
    assert "stereo" not in written and "completion" not in written
    printed = written["printable"]
    assert printed["watertight"] and printed["footprint"] == "measured"
    # The wedge is followed, the occlusion kept as inferred: about 60 of ~5 000 top nodes.
    assert 0.005 < 1 - printed["measured_fraction"] < 0.03
    # Top sigma in print mm = sigma in m × scale × exaggeration; in cm it is the real figure.
    z_scale = printed["cell_mm"] / 0.05 * 2.0
    assert printed["sigma_top_mm"]["mean"] == pytest.approx(printed["sigma_top_cm"]["mean"] / 100 * z_scale)
    dem_fig = written["dem"]
    assert dem_fig["frame"] == "rover(site=17,drive=1064)" and dem_fig["cell_m"] == 0.05
    assert printed["repair_deviation"]["max_mm"] < 1e-6  # the print's nodes are the DEM's cells
    stl = trimesh.load(tmp_path / "printable.stl")
    assert stl.is_watertight and stl.volume == pytest.approx(printed["volume_mm3"], rel=1e-4)
    # OBJ keeps observed / inferred colours; the uncertainty mesh is the same solid coloured by sigma.
    obj = load_mesh(tmp_path / "printable.obj")
    assert obj.meta["observed_from"] == "colors" and 0 < obj.inferred_fraction < 1
    unc = trimesh.load(tmp_path / "uncertainty.ply", process=False)
    assert len(unc.vertices) == printed["vertices"]
    assert "sigma" in (tmp_path / "uncertainty.ply").read_bytes()[:600].decode("ascii", "replace")
    model = __import__("zipfile").ZipFile(tmp_path / "printable.3mf").read("3D/3dmodel.model").decode()
    assert 'name="marsprint:sigma_mm_mean"' in model and 'name="marsprint:sigma_mm_p95"' in model
    back = prepare.load_dem(tmp_path / "dem.tif", max_pixels=10**6)
    assert back.measured.sum() == _fused_like_dem().measured.sum()


def test_the_sigma_figures_agree_between_print_and_real_units(tmp_path):
    dem = _fused_like_dem()
    report = dem_job.print_dem_job(dem, RunContext(JobOptions(footprint="bbox"), tmp_path))
    printed = report.printable.model_dump()
    z_scale = printed["cell_mm"] / dem.cell_m  # print mm per metre (no exaggeration, no decimation)
    assert printed["sigma_top_mm"]["mean"] == pytest.approx(printed["sigma_top_cm"]["mean"] / 100 * z_scale)
    finite = dem.sigma[np.isfinite(dem.sigma)]
    assert printed["sigma_top_cm"]["mean"] == pytest.approx(100 * finite.mean(), rel=1e-9)
    assert printed["sigma_top_cm"]["p95"] == pytest.approx(100 * np.percentile(finite, 95), rel=1e-9)


def test_a_region_outside_the_dem_fails_with_its_code_and_cancel_stops_the_job(tmp_path):
    dem = _fused_like_dem()
    options = JobOptions(footprint="region", region={"e_min": 50.0, "e_max": 60.0, "n_min": 0.0, "n_max": 5.0})
    with pytest.raises(RegionOutsideDataError):
        dem_job.print_dem_job(dem, RunContext(options, tmp_path / "a"))
    with pytest.raises(CancelledError):
        dem_job.print_dem_job(dem, RunContext(JobOptions(), tmp_path / "b", should_cancel=lambda: True))
    assert not (tmp_path / "b" / "metrics.json").exists()
