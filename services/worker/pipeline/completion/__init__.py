"""Stages 3–4: from disparity to a completed surface — depth, the visible cloud, and completion.

Owns the job's depth step (:func:`depth_from_disparity`, with back-projection and cloud
clean-up, from :mod:`~services.worker.pipeline.completion.cloud`) and surface completion, the
study's four methods and ours (``terrain``).  ``complete_surface`` is the one entry point of
completion: it builds the cleaned visible cloud, runs the chosen method and flags each vertex
observed (within τ of a visible point) or inferred.  Methods live one per module: ``pointset``
(alpha, Poisson, hybrid; open3d), ``diffusion`` (the study's grid fill), ``terrain`` (ours).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.completion.cloud import (
    backproject,
    clean_cloud,
    depth_from_disparity,
    pixel_rays,
    visible_cloud,
    voxel_downsample,
)
from services.worker.pipeline.completion.diffusion import diffusion_mesh
from services.worker.pipeline.completion.pointset import alpha_mesh, hybrid_mesh, poisson_mesh
from services.worker.pipeline.completion.terrain import terrain_mesh
from services.worker.pipeline.params import CloudParams, CompletionParams
from services.worker.pipeline.types import BoolArray, Float32Array, FloatArray, Mesh
from shared.errors import DegenerateGeometryError, NoValidDepthError
from shared.schemas import Calibration, CompletionMethod

__all__ = [
    "CompletionResult",
    "backproject",
    "clean_cloud",
    "complete_surface",
    "depth_from_disparity",
    "observed_flags",
    "pixel_rays",
    "visible_cloud",
    "voxel_downsample",
]


@dataclass(frozen=True)
class CompletionResult:
    """What completion hands to the printable stage and the metrics.

    Attributes
    ----------
    mesh : Mesh
        Completed surface, camera-frame metres, with per-vertex observed flags.
    visible_points : (M, 3) float64, metres
        The cleaned visible cloud the flags (and fidelity metrics) refer to.
    timings : dict
        Seconds per step (``cloud``, ``mesh``, ``flags``).
    info : dict
        Method name and method-specific counts.
    sigma : (n,) float64, metres, or None
        Per-vertex 1-σ depth uncertainty along the vertex's ray, aligned with
        ``mesh.observed`` (0 on observed cells, growing with the distance from the data);
        ``terrain`` only — the study's methods carry no uncertainty model (None).
    one_piece : bool
        The faces are known to form one edge-connected piece (``terrain`` keeps only its
        largest), so the topology metrics need not label them again.
    """

    mesh: Mesh
    visible_points: FloatArray
    timings: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    sigma: FloatArray | None = None
    one_piece: bool = False


def observed_flags(vertices: FloatArray, visible_points: FloatArray, tau_fraction: float) -> BoolArray:
    """Flag vertices within τ of a visible point.

    Parameters
    ----------
    vertices : (n, 3) float64, metres
    visible_points : (M, 3) float64, metres
    tau_fraction : float
        τ as a fraction of the visible cloud's bbox diagonal.

    Returns
    -------
    observed : (n,) bool
    """
    low = visible_points.min(axis=0)
    diagonal = float(np.linalg.norm(visible_points.max(axis=0) - low))
    if vertices.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    tau = tau_fraction * diagonal
    observed = _sharing_a_cell(vertices, visible_points, low, tau)
    rest = np.flatnonzero(~observed)
    # Queried on every core (as the cloud's outlier test): each vertex's answer is its own.
    dist, _ = cKDTree(visible_points).query(vertices[rest], distance_upper_bound=tau, workers=-1)
    observed[rest] = np.isfinite(dist)
    return observed


#: Most cells :func:`_sharing_a_cell` allocates (one byte each); τ is a fraction of the cloud's
#: own diagonal, so the default 1 % needs (√3 / 0.01)³ ≈ 5.2 M.
_MAX_CELLS = 1 << 23


def _sharing_a_cell(vertices: FloatArray, points: FloatArray, low: FloatArray, tau: float) -> BoolArray:
    """Vertices that share a cube of diagonal just under τ with a point: surely within τ of it.

    A k-d tree query per vertex costs ~0.3 µs; most vertices of a completed surface lie among the
    visible points, and a cube lookup settles most of them (~80 % on the synthetic default job);
    the rest are queried.

    Parameters
    ----------
    vertices : (n, 3) float64, metres
    points : (M, 3) float64, metres
    low : (3,) float64
        ``points.min(axis=0)``.
    tau : float, metres

    Returns
    -------
    sure : (n,) bool
        True only where a point lies within ``τ · (1 − 1e-9)`` (a margin far above rounding);
        False says nothing (all False when the cube grid would be too large).
    """
    side = tau / np.sqrt(3.0) * (1.0 - 1e-9)
    if not side > 0:
        return np.zeros(vertices.shape[0], dtype=bool)
    cells = np.floor((points - low) / side).astype(np.int64)
    span = cells.max(axis=0) + 1
    if float(np.prod(span.astype(np.float64))) > _MAX_CELLS:
        return np.zeros(vertices.shape[0], dtype=bool)
    occupied = np.zeros(int(np.prod(span)), dtype=bool)
    occupied[(cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]] = True
    # The vertices' cells column by column (the same arithmetic as on the (n, 3) block).
    inside = np.ones(vertices.shape[0], dtype=bool)
    flat = np.zeros(vertices.shape[0], dtype=np.int64)
    for k in range(3):
        at = np.floor((vertices[:, k] - low[k]) / side)
        inside &= (at >= 0) & (at < span[k])  # NaN coordinates fail too
        flat = flat * span[k] + np.where(inside, at, 0.0).astype(np.int64)
    return np.asarray(inside & occupied[np.where(inside, flat, 0)], dtype=bool)


def complete_surface(
    depth: Float32Array,
    calib: Calibration,
    method: CompletionMethod,
    params: CompletionParams,
    cloud_params: CloudParams,
) -> CompletionResult:
    """Turn a depth map with holes into a completed surface mesh.

    Parameters
    ----------
    depth : (H, W) float32, metres
        NaN marks unknown depth.
    calib : Calibration
        Intrinsics of the depth map's pixel grid.
    method : CompletionMethod
        ``default`` resolves to ``terrain``.
    params : CompletionParams
    cloud_params : CloudParams
        Back-projection and clean-up of the visible cloud (and the depth range).

    Returns
    -------
    CompletionResult

    Raises
    ------
    NoValidDepthError
        The depth map has no valid pixel.
    DegenerateGeometryError
        Too few visible points, or the method produced no faces.
    """
    check_shape(depth, ("H", "W"), "depth")
    if not np.isfinite(depth).any():
        raise NoValidDepthError("depth map has no valid pixels", shape=tuple(depth.shape))
    resolved = method.resolved()
    timings: dict[str, float] = {}
    info: dict[str, Any] = {"method": resolved.value}

    start = time.perf_counter()
    points = visible_cloud(depth, calib, cloud_params)
    timings["cloud"] = time.perf_counter() - start

    start = time.perf_counter()
    sigma: FloatArray | None = None
    if resolved is CompletionMethod.alpha:
        vertices, faces = alpha_mesh(points, params)
    elif resolved is CompletionMethod.poisson:
        vertices, faces = poisson_mesh(points, params)
    elif resolved is CompletionMethod.hybrid:
        vertices, faces = hybrid_mesh(points, params)
    elif resolved is CompletionMethod.diffusion:
        vertices, faces = diffusion_mesh(depth, calib, params, cloud_params)
    else:
        vertices, faces, sigma, extra = terrain_mesh(depth, calib, params, cloud_params)
        info.update(extra)
    timings["mesh"] = time.perf_counter() - start
    if faces.shape[0] == 0:
        raise DegenerateGeometryError(
            f"completion '{resolved.value}' produced no faces", method=resolved.value, n_points=int(points.shape[0])
        )

    start = time.perf_counter()
    observed = observed_flags(vertices, points, params.observed_tau_fraction)
    timings["flags"] = time.perf_counter() - start
    mesh = Mesh(vertices=vertices, faces=faces, observed=observed, meta={"method": resolved.value})
    one_piece = resolved is CompletionMethod.terrain
    return CompletionResult(mesh, points, timings, info, sigma, one_piece=one_piece)
