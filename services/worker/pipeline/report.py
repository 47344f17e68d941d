"""The job's metrics report: measure every stage's output and assemble the typed ``MetricsReport``.

``run.reconstruct`` hands the stage outputs to :func:`measure` (the ``metrics`` stage) and
``dem_job.print_dem_job`` its DEM and print to :func:`measure_dem`; then :func:`assemble`
adds the artifact list and resources and validates the whole report against
``shared.report.MetricsReport``; :func:`write` stores it as ``metrics.json``.  Provenance text
for file headers (:func:`provenance_lines`) and the preview title live here too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.worker.pipeline.jsonio import to_jsonable, write_json
from services.worker.pipeline.metrics import completion as completion_metrics
from services.worker.pipeline.metrics import printability as printability_metrics
from services.worker.pipeline.metrics import stereo as stereo_metrics
from services.worker.pipeline.params import MetricsParams
from shared.report import REPORT_SCHEMA_VERSION, MetricsReport
from shared.schemas import Calibration, JobOptions

if TYPE_CHECKING:
    from services.worker.pipeline.camera import CameraModel
    from services.worker.pipeline.completion import CompletionResult
    from services.worker.pipeline.geometry.dem import Dem
    from services.worker.pipeline.printable import PrintableResult
    from services.worker.pipeline.rectify import RectifiedPair
    from services.worker.pipeline.run import RunInput
    from services.worker.pipeline.stereo import StereoMatch
    from services.worker.pipeline.types import Mesh

NASA_CREDIT = "Image credit: NASA/JPL-Caltech. Raw rover images are not calibrated science products."
INFERRED_NOTE = (
    "Regions flagged 'inferred' (blue-grey in OBJ/PLY) were filled in by the completion method and are "
    "approximations, not measurements; walls and base are print structure."
)
ASSUMED_CALIBRATION_NOTE = (
    "No calibration was given: the study's fixed pinhole camera was assumed, so sizes and depths are "
    "relative, not metric."
)
APPROXIMATE_REASON = "nominal camera model used: the record carries no camera model"


@dataclass(frozen=True)
class GroundTruth:
    """Known geometry for validation (synthetic scenes, Middlebury).

    Attributes
    ----------
    disparity : (H, W) float32 or None
        Left-view disparity in pixels at the input resolution, NaN where unknown.
    surface_vertices : (n, 3) float64 or None
        True surface in the left camera frame, metres.
    surface_faces : (m, 3) int64 or None
        Faces of the true surface.
    """

    disparity: np.ndarray | None = None
    surface_vertices: np.ndarray | None = None
    surface_faces: np.ndarray | None = None


@dataclass(frozen=True)
class StageOutputs:
    """What the stages produced, as the metrics need it.

    Attributes
    ----------
    grey_left, grey_right : (h, w) float32
        The pair at the working size, grey levels in [0, 1].
    work_calib : Calibration
        Calibration at (w, h).
    calibration_assumed : bool
        No calibration was given.
    match : StereoMatch
        Disparity (h, w) float32 pixels and learned-run information.
    depth_range : (float, float)
        Depths kept, metres.
    completed : CompletionResult
    printed : PrintableResult
    rectified : (RectifiedPair, (CameraModel, CameraModel)) or None
        For raw frames: the rectification and the models it used.
    depth_cut : dict or None
        Raw frames cut by the print tolerance: ``depth_cut.metric_depth_cut``'s figures.
    """

    grey_left: np.ndarray
    grey_right: np.ndarray
    work_calib: Calibration
    calibration_assumed: bool
    match: StereoMatch
    depth_range: tuple[float, float]
    completed: CompletionResult
    printed: PrintableResult
    rectified: tuple[RectifiedPair, tuple[CameraModel, CameraModel]] | None = None
    depth_cut: dict[str, Any] | None = None


def measure(
    job: RunInput, options: JobOptions, params: MetricsParams, out: StageOutputs, input_size: tuple[int, int]
) -> dict[str, Any]:
    """Every report section but ``artifacts`` and ``resources``, as JSON-ready values.

    Parameters
    ----------
    job : RunInput
        The (rectified) input: provenance, ground truth, scene.
    options : JobOptions
        The options the job ran with (raw frames: with their depth range).
    params : MetricsParams
        Sampling protocol of the fidelity metrics.
    out : StageOutputs
    input_size : (int, int)
        (width, height) of the pair as given to matching's input stage.
    """
    from services.worker.pipeline.printable import apply_transform

    w0, h0 = input_size
    h, w = out.grey_left.shape
    mesh, printed = out.completed.mesh, out.printed
    sections: dict[str, Any] = {
        "schema_version": REPORT_SCHEMA_VERSION,
        "options": options.model_dump(mode="json"),
        "input": {
            "width": int(w0),
            "height": int(h0),
            "work_width": int(w),
            "work_height": int(h),
            "calibration": out.work_calib.model_dump(mode="json"),
            "calibration_assumed": out.calibration_assumed,
        },
        "stereo": {
            "method": options.stereo.value,
            **({"learned": out.match.learned_info} if out.match.learned_info else {}),
            **stereo_metrics.stereo_proxy_metrics(
                out.grey_left, out.grey_right, out.match.disparity, out.work_calib, out.depth_range
            ),
        },
        "cloud": {"visible_points": int(out.completed.visible_points.shape[0])},
        "completion": {
            "method": options.completion.resolved().value,
            **completion_metrics.completion_metrics(
                mesh.vertices,
                mesh.faces,
                out.completed.visible_points,
                samples=params.samples,
                tau_fraction=params.tau_fraction,
                seed=params.seed,
            ),
            **completion_metrics.topology_metrics(mesh.vertices, mesh.faces, one_piece=out.completed.one_piece),
            "inferred_vertex_fraction": mesh.inferred_fraction,
        },
        "printable": {
            "print_mode": options.print_mode.value,
            **printability_metrics.printability_metrics(printed.mesh, printed.report),
            "repair_deviation": printability_metrics.repair_deviation(
                apply_transform(printed.transform, mesh.vertices[mesh.observed]), printed.mesh, grid=printed.grid
            ),
            **_footprint_figures(printed.report),
        },
        "notes": [INFERRED_NOTE] + ([ASSUMED_CALIBRATION_NOTE] if out.calibration_assumed else []),
    }
    sections["printable"]["measured_fraction"] = 1.0 - sections["printable"]["inferred_fraction"]
    if job.source is not None:
        sections["source"] = job.source
        sections["credit"] = NASA_CREDIT
    if out.rectified is not None:
        sections.update(_rectification(*out.rectified))
        sections["depth_cut"] = _depth_cut(out.depth_cut, out.depth_range, printed.transform)
    if job.ground_truth is not None:
        sections["ground_truth"] = _ground_truth(job.ground_truth, out.match.disparity, mesh, w0, params)
    if job.scene is not None:
        sections["scene"] = job.scene
    return sections


#: Footprint facts of the printable stage's report copied into the report's printable section.
_FOOTPRINT_KEYS = ("footprint", "cells", "measured_node_fraction", "grid_shape", "cell_mm", "filled_fraction",
                   "pieces", "piece_shares", "plinth_cells")  # fmt: skip

#: Measured DEM cells compared with the print for its repair deviation (a fixed stride above it).
_DEVIATION_SAMPLES = 20_000


def _footprint_figures(report: dict[str, Any]) -> dict[str, Any]:
    return {k: report[k] for k in _FOOTPRINT_KEYS if k in report}


def measure_dem(
    dem: Dem, options: JobOptions, printed: PrintableResult, source: dict[str, Any] | None
) -> dict[str, Any]:
    """Measure a DEM print: the report's ``options``, ``dem``, ``printable`` (+ provenance) sections.

    Parameters
    ----------
    dem : Dem
        The DEM printed (metres).
    options : JobOptions
    printed : PrintableResult
        ``print_dem``'s result: ``mesh.sigma`` in print mm, ``transform`` DEM metres → print mm.
    source : dict or None
        Provenance for the report.

    Returns
    -------
    dict
        ``printable`` adds to the single-pair figures ``measured_fraction`` (area of the top that
        is measured), ``sigma_top_mm`` / ``sigma_top_cm`` (``mean``, ``p95`` of the top's height
        sigma at print scale and in real centimetres) and the footprint's facts; ``dem`` describes
        the grid (shape, cell, frame, measured and data fractions, sigma and sample counts).
    """
    from services.worker.pipeline.printable import apply_transform

    mesh = printed.mesh
    figures = printability_metrics.printability_metrics(mesh, printed.report)
    e, n = dem.cell_centres()
    ee, nn = np.meshgrid(e, n)
    keep = dem.measured & np.isfinite(dem.height)
    points = np.column_stack([ee[keep], nn[keep], dem.height[keep]])
    if points.shape[0] > _DEVIATION_SAMPLES:
        points = points[:: -(-points.shape[0] // _DEVIATION_SAMPLES)]
    mapped = apply_transform(printed.transform, points)
    z_scale = float(printed.transform[2, 2])  # print mm per real metre of height
    n_top = int(printed.report.get("top_vertices", mesh.n_vertices))
    sigma_mm = np.asarray(mesh.sigma if mesh.sigma is not None else np.full(mesh.n_vertices, np.nan))[:n_top]
    sigma_mm = sigma_mm[np.isfinite(sigma_mm)]
    sections: dict[str, Any] = {
        "schema_version": REPORT_SCHEMA_VERSION,
        "options": options.model_dump(mode="json"),
        "dem": _dem_figures(dem),
        "printable": {
            "print_mode": "solid",
            **figures,
            "measured_fraction": 1.0 - figures["inferred_fraction"],
            "repair_deviation": printability_metrics.repair_deviation(
                _on_footprint(mapped, printed), mesh, grid=printed.grid
            ),
            "sigma_top_mm": _spread(sigma_mm),
            "sigma_top_cm": _spread(sigma_mm / z_scale * 100.0),
            **_footprint_figures(printed.report),
            "dem_cell_m": printed.report.get("dem_cell_m", dem.cell_m),
        },
        "notes": [INFERRED_NOTE],
    }
    if source is not None:
        sections["source"] = source
        if source.get("mission"):
            sections["credit"] = NASA_CREDIT
    return sections


def _on_footprint(mapped: np.ndarray, printed: PrintableResult) -> np.ndarray:
    """Keep the mapped points that lie over the print's top (outside it nothing was printed to move)."""
    cell = float(printed.report["cell_mm"])
    top = printed.mesh.vertices[: int(printed.report["top_vertices"])]
    shape = printed.report["grid_shape"]
    node = np.zeros(shape, dtype=bool)
    node[np.rint(top[:, 1] / cell).astype(int), np.rint(top[:, 0] / cell).astype(int)] = True
    ij = np.rint(mapped[:, :2] / cell).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < shape[1]) & (ij[:, 1] < shape[0])
    inside[inside] = node[ij[inside, 1], ij[inside, 0]]
    return np.asarray(mapped[inside])


def _spread(values: np.ndarray) -> dict[str, float | None]:
    if values.size == 0:
        return {"mean": None, "p95": None}
    return {"mean": float(values.mean()), "p95": float(np.percentile(values, 95))}


def _dem_figures(dem: Dem) -> dict[str, Any]:
    data = np.isfinite(dem.height)
    sigma = dem.sigma[data & np.isfinite(dem.sigma)]
    h, w = dem.shape
    return {
        "shape": [h, w],
        "cell_m": float(dem.cell_m),
        "origin_m": [float(v) for v in dem.origin],
        "frame": dem.frame,
        "data_fraction": float(data.mean()),
        "measured_fraction": float((dem.measured & data).sum() / max(int(data.sum()), 1)),
        "sigma_m": _spread(sigma),
        "samples": int(np.asarray(dem.count, dtype=np.int64).sum()),
    }


def assemble(sections: dict[str, Any], artifacts: list[str], resources: dict[str, Any]) -> MetricsReport:
    """Validate the measured sections plus ``artifacts`` and ``resources`` as a :class:`MetricsReport`."""
    whole = {**sections, "artifacts": sorted(artifacts), "resources": resources}
    return MetricsReport.model_validate(to_jsonable(whole))


def write(path: Path, report: MetricsReport) -> None:
    """Write the report as ``metrics.json`` (sections that do not apply are left out)."""
    write_json(path, report.to_json())


def _rectification(pair: RectifiedPair, models: tuple[CameraModel, CameraModel]) -> dict[str, Any]:
    rotation = pair.rotation_cam_to_rover
    approximate = bool(pair.info.get("approximate", False))
    out: dict[str, Any] = {
        "rectification": {
            "residuals": pair.residuals,
            "calibration": pair.calib.model_dump(mode="json"),
            "rotation_cam_to_rover": None if rotation is None else np.asarray(rotation).tolist(),
            "left_model": models[0].to_dict(),
            "right_model": models[1].to_dict(),
            **{k: v for k, v in pair.info.items() if k != "approximate"},
        },
        "approximate_camera_model": approximate,
    }
    if approximate:
        out["approximate_reason"] = APPROXIMATE_REASON
    return out


def _depth_cut(cut: dict[str, Any] | None, depth_range: tuple[float, float], transform: np.ndarray) -> dict[str, Any]:
    """Return the report's ``depth_cut``: the print tolerance's cut, or the user's depth range, of metric pairs."""
    if cut is None:
        return {"by": "depth_range", "depth_min_m": depth_range[0], "depth_max_m": depth_range[1]}
    # Print mm per real metre along the print's x axis (the top's scale; z may be exaggerated).
    scale = float(np.linalg.norm(np.asarray(transform)[0, :3]))
    return {
        "by": "print_tolerance",
        "depth_min_m": depth_range[0],
        **cut,
        "print_scale_mm_per_m": scale,
        "max_sigma_print_mm": cut["max_sigma_m"] * scale,
    }


def _ground_truth(
    gt: GroundTruth, disparity: np.ndarray, completed: Mesh, input_width: int, params: MetricsParams
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if gt.disparity is not None:
        d = disparity
        if d.shape != gt.disparity.shape:
            # Matching ran downscaled: compare at the input resolution, disparities rescaled.
            import cv2

            scale = input_width / d.shape[1]
            d = cv2.resize(d, gt.disparity.shape[::-1], interpolation=cv2.INTER_NEAREST) * scale
        out["disparity"] = stereo_metrics.middlebury_metrics(d, gt.disparity, thresholds=params.bad_thresholds)
    if gt.surface_vertices is not None and gt.surface_faces is not None:
        reference = completion_metrics.sample_mesh(
            gt.surface_vertices, gt.surface_faces, params.samples * 4, params.seed + 1
        )
        out["surface"] = completion_metrics.completion_metrics(
            completed.vertices,
            completed.faces,
            reference,
            samples=params.samples,
            tau_fraction=params.tau_fraction,
            seed=params.seed,
        )
    return out


def provenance_lines(source: dict[str, Any] | None, options: JobOptions) -> list[str]:
    """Header lines of the OBJ and 3MF files: units, configuration, colour legend, provenance."""
    lines = [
        "marsprint terrain model (units: millimetres)",
        f"stereo={options.stereo.value} completion={options.completion.resolved().value} "
        f"print_mode={options.print_mode.value} vertical_exaggeration={options.vertical_exaggeration}",
        "vertex colours: observed = measured by stereo; inferred = filled in (approximation)",
    ]
    if source is not None:
        lines += source_lines(source, credit=True)
    return lines


def source_lines(source: dict[str, Any], *, credit: bool) -> list[str]:
    """Return the provenance line of a file header (scalar source fields), then NASA's credit if ``credit``."""
    ids = ", ".join(f"{k}={v}" for k, v in source.items() if isinstance(v, (str, int, float)))
    return [f"source: {ids}", NASA_CREDIT] if credit else [f"source: {ids}"]


def file_metadata(header: list[str]) -> dict[str, str]:
    """3MF metadata from the header lines (with the NASA credit as copyright for rover frames)."""
    metadata = {"Title": "marsprint terrain model", "Description": " | ".join(header)}
    if NASA_CREDIT in header:
        metadata["Copyright"] = NASA_CREDIT
    return metadata


def preview_title(options: JobOptions, source: dict[str, Any] | None) -> str:
    """Title of preview.png: ``[sol N · ]stereo → completion → print_mode``."""
    where = ""
    if source is not None and "sol" in source:
        where = f"sol {source['sol']} · "
    return f"{where}{options.stereo.value} → {options.completion.resolved().value} → {options.print_mode.value}"
