"""Printability metrics: is the print a closed valid volume, how big, how much of it is inferred."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.worker.pipeline.geometry.distance import point_mesh_distance
from services.worker.pipeline.geometry.heightfield import MaskedGrid
from services.worker.pipeline.geometry.mesh import terrain_inferred_fraction
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.types import Mesh

__all__ = ["printability_metrics", "repair_deviation"]

#: Keys :func:`printability_metrics` takes from a :func:`check_printable` report.
_REPORT_KEYS = ("watertight", "volume_mm3", "bbox_mm", "components", "lcc", "winding_consistent", "euler_number")


def printability_metrics(printable: Mesh, report: dict[str, Any]) -> dict[str, Any]:
    """Collect the printability figures of a printable mesh.

    Parameters
    ----------
    printable : Mesh
        Printable mesh in millimetres (print frame, z up).
    report : dict
        The ``report`` of :func:`~services.worker.pipeline.geometry.verdict.check_printable` (or of
        ``make_printable``) for this mesh; when it lacks a check key the mesh is checked again.

    Returns
    -------
    metrics : dict
        ``watertight`` (bool), ``volume_mm3``, ``bbox_mm`` [x, y, z], ``components``,
        ``vertices``, ``faces``, ``inferred_fraction`` (area fraction of the terrain top
        surface), ``lcc`` (faces in the largest component / all), ``winding_consistent``,
        ``euler_number``.
    """
    if not all(key in report for key in _REPORT_KEYS):
        report = {**check_printable(printable.vertices, printable.faces), **report}
    return {
        "watertight": bool(report["watertight"]),
        "volume_mm3": float(report["volume_mm3"]),
        "bbox_mm": [float(v) for v in report["bbox_mm"]],
        "components": int(report["components"]),
        "vertices": printable.n_vertices,
        "faces": printable.n_faces,
        "inferred_fraction": terrain_inferred_fraction(printable),
        "lcc": float(report["lcc"]),
        "winding_consistent": bool(report["winding_consistent"]),
        "euler_number": int(report["euler_number"]),
    }


def repair_deviation(
    measured_mm: np.ndarray, printable: Mesh, *, grid: MaskedGrid | None = None
) -> dict[str, float | int]:
    """How far the printable solid moved the measured geometry (the study's blind spot).

    Voxel repair and solid building always yield a watertight result, which can hide that the
    print no longer follows what stereo measured.  This measures it: the exact distance from
    each measured (observed) vertex, mapped into the print frame, to the printable surface.

    Parameters
    ----------
    measured_mm : (n, 3) float64, millimetres
        Observed completion-mesh vertices after the camera → print transform.
    printable : Mesh
        The printable solid, millimetres.
    grid : MaskedGrid, optional
        ``printable``'s masked height grid, when the printable stage built one (see
        :func:`~services.worker.pipeline.geometry.distance.point_mesh_distance`).

    Returns
    -------
    dict
        ``mean_mm``, ``p95_mm``, ``max_mm``, ``within_0_5mm`` (fraction of measured vertices
        within half a nozzle width of the print surface) and ``n_measured``; zeros when
        nothing was measured.
    """
    if measured_mm.shape[0] == 0 or printable.n_faces == 0:
        return {"mean_mm": 0.0, "p95_mm": 0.0, "max_mm": 0.0, "within_0_5mm": 0.0, "n_measured": 0}
    dist = point_mesh_distance(measured_mm, printable.vertices, printable.faces, masked=grid)
    return {
        "mean_mm": float(dist.mean()),
        "p95_mm": float(np.percentile(dist, 95)),
        "max_mm": float(dist.max()),
        "within_0_5mm": float((dist <= 0.5).mean()),
        "n_measured": int(dist.size),
    }
