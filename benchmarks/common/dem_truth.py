"""A print's top surface against a true DEM: height errors, measured share, roughness, sigma honesty.

Owns :class:`PrintTop` (the printed top on a horizontal grid, metres, with the cells it covers,
which of them were measured and their sigma), :func:`top_metrics` (the figures the mosaic
benchmark reports, all over the top within a radius of the rover), :func:`resample` (a DEM
read at arbitrary ground points) and :func:`mesh_top` (a mesh rasterised to a :class:`PrintTop`,
for today's single-pair print).  Numpy only, so tests can feed analytic grids.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.geometry.raster import rasterize_top

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

__all__ = ["PrintTop", "laplacian_rms", "mesh_top", "printed_top", "resample", "top_metrics"]


@dataclass(frozen=True)
class PrintTop:
    """A print's top surface on a regular grid, in the DEM's (e, n, u) metres.

    Attributes
    ----------
    height : (H, W) float64
        Top height, metres (NaN off the print).
    inside : (H, W) bool
        Cells the print's top covers.
    measured : (H, W) bool
        Covered cells whose height was measured (not inferred).
    sigma : (H, W) float64
        One-sigma height uncertainty, metres (NaN where unknown).
    origin : (2,) float64
        (e, n) of cell [0, 0]'s centre; rows go north, columns east.
    cell_m : float
    """

    height: FloatArray
    inside: BoolArray
    measured: BoolArray
    sigma: FloatArray
    origin: FloatArray
    cell_m: float

    @classmethod
    def from_dem(cls, dem: Dem, inside: BoolArray | None = None) -> PrintTop:
        """The top of a print made from ``dem`` over ``inside`` (default: every cell with a height)."""
        cover = (
            np.isfinite(dem.height) if inside is None else (np.asarray(inside, dtype=bool) & np.isfinite(dem.height))
        )
        return cls(dem.height, cover, cover & dem.measured, dem.sigma, np.asarray(dem.origin, float), dem.cell_m)

    def centres(self) -> tuple[FloatArray, FloatArray]:
        """(H, W) east and north of every cell centre."""
        h, w = self.height.shape
        e = self.origin[0] + self.cell_m * np.arange(w)
        n = self.origin[1] + self.cell_m * np.arange(h)
        ee, nn = np.meshgrid(e, n)
        return ee, nn


def resample(dem: Dem, e: FloatArray, n: FloatArray) -> FloatArray:
    """Bilinear heights of ``dem`` at ground points (any shape); NaN off the grid or next to a NaN cell."""
    fj = (np.asarray(e, float) - dem.origin[0]) / dem.cell_m
    fi = (np.asarray(n, float) - dem.origin[1]) / dem.cell_m
    h, w = dem.shape
    ok = (fj >= 0) & (fi >= 0) & (fj <= w - 1) & (fi <= h - 1)
    j = np.clip(np.floor(np.where(ok, fj, 0)).astype(int), 0, w - 2)
    i = np.clip(np.floor(np.where(ok, fi, 0)).astype(int), 0, h - 2)
    tj, ti = np.where(ok, fj, 0) - j, np.where(ok, fi, 0) - i
    z = dem.height
    out = (z[i, j] * (1 - tj) + z[i, j + 1] * tj) * (1 - ti) + (z[i + 1, j] * (1 - tj) + z[i + 1, j + 1] * tj) * ti
    return np.where(ok, out, np.nan)


def laplacian_rms(height: FloatArray, mask: BoolArray) -> tuple[float, int]:
    """RMS of the 5-point discrete Laplacian over cells whose whole stencil lies in ``mask``.

    Returns
    -------
    rms : float
        In the height's unit per cell² (NaN when no stencil fits).
    n : int
        Stencils used.
    """
    m = mask & np.isfinite(height)
    core = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    z = np.where(m, height, 0.0)
    lap = z[:-2, 1:-1] + z[2:, 1:-1] + z[1:-1, :-2] + z[1:-1, 2:] - 4.0 * z[1:-1, 1:-1]
    vals = lap[core]
    return (float(np.sqrt(np.mean(vals**2))) if vals.size else float("nan")), int(vals.size)


def top_metrics(
    top: PrintTop, truth: Dem, *, radius_m: float = 10.0, centre: tuple[float, float] = (0.0, 0.0)
) -> dict[str, Any]:
    """Compare a print's top with the truth over its cells within ``radius_m`` of ``centre``.

    Parameters
    ----------
    top : PrintTop
        The print's top (heights in the truth's frame).
    truth : Dem
        The true DEM (read bilinearly at the top's cell centres, so both share one grid).
    radius_m : float
        Only cells this close to ``centre`` (e, n metres; the rover) count.

    Returns
    -------
    dict
        ``cells`` (top cells within the radius), ``measured_fraction``, ``error_median_m`` and
        ``error_p95_m`` (absolute height error over those cells), ``error_median_measured_m``,
        ``roughness_ratio`` (Laplacian RMS of the top over the truth's on the same stencils),
        ``within_2sigma`` (share of measured cells with a finite sigma whose error ≤ 2 sigma),
        ``bias_m`` (median signed error).
    """
    ee, nn = top.centres()
    near = np.hypot(ee - centre[0], nn - centre[1]) <= radius_m
    truth_h = resample(truth, ee, nn)
    cells = top.inside & near & np.isfinite(truth_h) & np.isfinite(top.height)
    out: dict[str, Any] = {"cells": int(cells.sum()), "cell_m": top.cell_m, "radius_m": radius_m}
    if not cells.any():
        return out
    err = top.height - truth_h
    abs_err = np.abs(err[cells])
    measured = cells & top.measured
    rough_top, n_top = laplacian_rms(top.height, cells)
    rough_true, _ = laplacian_rms(truth_h, cells)
    with_sigma = measured & np.isfinite(top.sigma) & (top.sigma > 0)
    out.update(
        measured_fraction=float(measured.sum() / cells.sum()),
        error_median_m=float(np.median(abs_err)),
        error_p95_m=float(np.percentile(abs_err, 95)),
        error_median_measured_m=float(np.median(np.abs(err[measured]))) if measured.any() else None,
        error_p95_measured_m=float(np.percentile(np.abs(err[measured]), 95)) if measured.any() else None,
        bias_m=float(np.median(err[cells])),
        roughness_top=rough_top,
        roughness_truth=rough_true,
        roughness_ratio=float(rough_top / rough_true) if rough_true > 0 else None,
        roughness_stencils=n_top,
        within_2sigma=float(np.mean(np.abs(err[with_sigma]) <= 2.0 * top.sigma[with_sigma]))
        if with_sigma.any()
        else None,
        sigma_median_m=float(np.median(top.sigma[with_sigma])) if with_sigma.any() else None,
    )
    return out


def printed_top(mesh: Any, transform: FloatArray, cell_m: float) -> PrintTop:
    """The top of a printable solid, mapped back from print millimetres to the ground's metres.

    Parameters
    ----------
    mesh : Mesh
        The watertight print (millimetres; ``observed`` and, for DEM prints, ``sigma`` in mm).
    transform : (4, 4) float64
        Ground metres → print millimetres (a scale per axis and a shift: ``PrintableResult.transform``).
    cell_m : float
        Grid cell, metres (the DEM cell the print was made on).
    """
    inverse = np.linalg.inv(np.asarray(transform, float))
    vertices = np.asarray(mesh.vertices, float) @ inverse[:3, :3].T + inverse[:3, 3]
    sigma = None
    if getattr(mesh, "sigma", None) is not None:
        sigma = np.asarray(mesh.sigma, float) / float(transform[2, 2])  # print mm of height → metres
    lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    return mesh_top(vertices, mesh.faces, mesh.observed, cell_m, (lo[0], lo[1], hi[0], hi[1]), sigma)


def mesh_top(
    vertices: FloatArray,
    faces: npt.NDArray[np.int64],
    observed: BoolArray,
    cell_m: float,
    bounds: tuple[float, float, float, float],
    sigma: FloatArray | None = None,
) -> PrintTop:
    """Rasterise a height-field mesh's top onto a grid (the top of today's single-pair print).

    Parameters
    ----------
    vertices : (n, 3) float64
        (e, n, u) metres.
    faces : (m, 3) int64
    observed : (n,) bool
        Per-vertex measured flag; a cell takes its nearest top corner's.
    cell_m : float
    bounds : (e_min, n_min, e_max, n_max)
        Grid extent, metres.
    sigma : (n,) float64, optional
        Per-vertex height sigma, metres (interpolated into the cells; NaN where absent).
    """
    e0, n0, e1, n1 = bounds
    shape = (int(np.ceil((n1 - n0) / cell_m)) + 1, int(np.ceil((e1 - e0) / cell_m)) + 1)
    origin = np.array([e0, n0])
    height, face, weights = rasterize_top(np.asarray(vertices, float), np.asarray(faces), origin, cell_m, shape)
    inside = face >= 0
    measured = np.zeros(shape, dtype=bool)
    # A cell takes the flag of its nearest corner (the largest barycentric weight): the share of
    # measured cells then equals the share of measured top vertices on a node-aligned grid.
    nearest = np.argmax(np.nan_to_num(weights[inside], nan=-1.0), axis=1)
    corners = np.asarray(faces)[face[inside]]
    measured[inside] = np.asarray(observed)[corners[np.arange(corners.shape[0]), nearest]]
    cell_sigma = np.full(shape, np.nan)
    if sigma is not None:
        corners = np.asarray(sigma, float)[np.asarray(faces)[face[inside]]]  # (k, 3)
        cell_sigma[inside] = np.sum(corners * weights[inside], axis=1)
    return PrintTop(height, inside, measured, cell_sigma, origin, float(cell_m))
