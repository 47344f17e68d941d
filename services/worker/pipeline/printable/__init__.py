"""Stage 5: turn a completed terrain mesh into a watertight solid in print millimetres.

Two routes share one ground frame and one verdict:

* ``solid`` (the default) resamples the surface into a regular height grid over the ground plane
  and closes it with four walls and a flat base, built directly by index arithmetic, so the result
  is a single manifold by construction.
* ``voxel`` is the study's route (repair, voxelise at longest side / 220, fill, marching cubes,
  largest component), with a vectorised rasteriser in place of trimesh's subdivision voxeliser.

The print frame is x = right and y = forward as seen from the rover, z = up, base at z = 0,
millimetres.  The study's camera frame (x right, y up, z forward) is left-handed, so the
camera → print transform is a rotation composed with a reflection (``det < 0``): the print is the
terrain with its true handedness.

Both routes end in :func:`check_printable` (two faces per edge *and* a valid manifold) and raise
:class:`~shared.errors.NotPrintableError` rather than return a broken print.

This package owns :func:`make_printable`, the stage's entry point (option checks, route
choice), and :func:`print_dem`, the same for a fused or uploaded DEM.  Modules: ``frame`` (the
ground frame), ``solid`` and ``voxel`` (the two routes), ``footprint`` (which cells the print
covers), ``masked`` (a grid printed over its footprint, walls along the outline), ``dem`` (a DEM
to such a grid), ``verdict`` (the result type and the watertight/volume requirement).
"""

from __future__ import annotations

from enum import Enum
from typing import TypeVar

import numpy as np

from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.geometry.transform import apply_transform
from services.worker.pipeline.geometry.verdict import check_printable
from services.worker.pipeline.params import PrintParams
from services.worker.pipeline.printable.dem import dem_route
from services.worker.pipeline.printable.frame import Surface, ground_frame
from services.worker.pipeline.printable.solid import heightfield_solid, solid_route
from services.worker.pipeline.printable.verdict import PrintableResult, require_printable
from services.worker.pipeline.printable.voxel import voxel_route, voxelize_surface
from services.worker.pipeline.types import FloatArray, IntArray, Mesh
from shared.errors import DegenerateGeometryError, InputError
from shared.schemas import Footprint, PrintMode, Region

__all__ = [
    "PrintableResult",
    "apply_transform",
    "check_printable",
    "ground_frame",
    "heightfield_solid",
    "make_printable",
    "print_dem",
    "voxelize_surface",
]


def make_printable(
    mesh: Mesh,
    mode: PrintMode | str,
    params: PrintParams,
    *,
    up: FloatArray | None = None,
    print_size_mm: float | None = None,
    base_thickness_mm: float | None = None,
    vertical_exaggeration: float | None = None,
    voxel_resolution: int | None = None,
    footprint: Footprint | str | None = None,
    region: Region | None = None,
) -> PrintableResult:
    """Build a watertight, positive-volume print from a completion mesh.

    Parameters
    ----------
    mesh : Mesh
        Completion mesh in camera-frame metres (x right, y up, z forward; camera at the origin).
        May be an open sheet, have holes, or be many fragments.
    mode : PrintMode
        ``solid`` (height grid + walls + flat base) or ``voxel`` (the study's route).
    params : PrintParams
        Knobs; the keyword overrides below (a user's job options) take precedence.
    up : (3,) float64, optional
        Up direction in camera coordinates (e.g. the rover frame's −z from a camera model).
        Estimated by a robust plane fit when omitted.
    print_size_mm : float, optional
        Longest horizontal side of the print, mm.
    base_thickness_mm : float, optional
        Solid route: base thickness below the lowest surface point, mm.  The voxel route makes
        no base (the study's shell), and records ``base_thickness_mm: None`` in the report.
    vertical_exaggeration : float, optional
        Factor applied to heights.
    voxel_resolution : int, optional
        Voxel route: cells along the longest bbox side.
    footprint : Footprint, optional
        Solid route: which ground the print covers (``params.footprint`` when omitted); the
        voxel route always keeps the whole surface.
    region : Region, optional
        ``region`` footprint: bounds in ground-frame metres (x right, y forward from the rover,
        origin at the ground's robust centroid).

    Returns
    -------
    PrintableResult

    Raises
    ------
    DegenerateGeometryError
        No faces, non-finite vertices, or no horizontal extent.
    InputError
        A non-positive size, thickness, exaggeration or resolution, or an ``up`` pointing away
        from the camera.
    NotPrintableError
        The built solid failed the watertight / volume check.
    """
    mode = _choice(PrintMode, mode, "print mode", "mode")
    size, base, exaggeration = _scales(params, print_size_mm, base_thickness_mm, vertical_exaggeration)
    resolution = params.voxel_resolution if voxel_resolution is None else int(voxel_resolution)
    if resolution < 8:
        raise InputError(f"voxel_resolution must be at least 8, got {resolution}", voxel_resolution=resolution)
    shape = _footprint(params.footprint if footprint is None else footprint, region)
    vertices, faces = _checked_surface(mesh)
    surface = Surface(vertices, faces, mesh.observed, ground_frame(vertices, faces, params, up=up))
    if mode is PrintMode.solid:
        result = solid_route(surface, params, size, base, exaggeration, footprint=shape, region=_bounds(region))
    else:
        result = voxel_route(surface, params, size, exaggeration, resolution)
    return require_printable(result, mode)


def print_dem(
    dem: Dem,
    params: PrintParams,
    *,
    footprint: Footprint | str | None = None,
    region: Region | None = None,
    print_size_mm: float | None = None,
    base_thickness_mm: float | None = None,
    vertical_exaggeration: float | None = None,
) -> PrintableResult:
    """Build a watertight print of a DEM (fused from many pairs, or an uploaded GeoTIFF).

    Parameters
    ----------
    dem : Dem
        Heights in metres on (e, n) cells, NaN outside the data, with sigma and measured flags.
    params : PrintParams
        Knobs; the keyword overrides below (a user's job options) take precedence.
    footprint : Footprint, optional
        Which cells the print covers (``params.footprint`` when omitted).
    region : Region, optional
        ``region`` footprint: (e, n) bounds in metres, in the DEM's frame.
    print_size_mm, base_thickness_mm, vertical_exaggeration : float, optional
        As :func:`make_printable`.

    Returns
    -------
    PrintableResult
        See :func:`~services.worker.pipeline.printable.dem.dem_route`; ``transform`` maps DEM
        (e, n, u) metres to print millimetres, ``mesh.sigma`` is the top's sigma in print mm.

    Raises
    ------
    InputError
        A non-positive size, thickness or exaggeration, or a region without footprint=region.
    RegionOutsideDataError
        The region does not overlap the DEM or holds no measured cell.
    DegenerateGeometryError
        The DEM holds too little data for a height grid.
    NotPrintableError
        The built solid failed the watertight / volume check.
    """
    if not isinstance(dem, Dem):
        raise InputError(f"print_dem needs a Dem, got {type(dem).__name__}")
    shape = _footprint(params.footprint if footprint is None else footprint, region)
    size, base, exaggeration = _scales(params, print_size_mm, base_thickness_mm, vertical_exaggeration)
    return dem_route(dem, params, shape, region, size, base, exaggeration)


def _footprint(value: Footprint | str, region: Region | None) -> Footprint:
    footprint = _choice(Footprint, value, "footprint", "footprint")
    if (footprint is Footprint.region) != (region is not None):
        raise InputError("a region is given with footprint=region, and only then", footprint=footprint.value)
    return footprint


_Option = TypeVar("_Option", bound=Enum)


def _choice(kind: type[_Option], value: object, label: str, field: str) -> _Option:
    """Return ``kind(value)``, or raise InputError naming the ``label`` and the values it takes (detail ``field``)."""
    try:
        return kind(value)
    except ValueError:
        raise InputError(
            f"unknown {label} {value!r}; expected one of {[m.value for m in kind]}", **{field: str(value)}
        ) from None


def _scales(
    params: PrintParams, size: float | None, base: float | None, exaggeration: float | None
) -> tuple[float, float, float]:
    """Return the print size and base thickness (mm) and the vertical exaggeration, each checked positive.

    Each is the job's value where given, else the knob's.
    """
    return (
        _positive("print_size_mm", params.print_size_mm if size is None else size),
        _positive("base_thickness_mm", params.base_thickness_mm if base is None else base),
        _positive("vertical_exaggeration", params.vertical_exaggeration if exaggeration is None else exaggeration),
    )


def _bounds(region: Region | None) -> tuple[float, float, float, float] | None:
    return None if region is None else (region.e_min, region.e_max, region.n_min, region.n_max)


def _positive(name: str, value: float) -> float:
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive finite number, got {value}", **{name: value})
    return float(value)


def _checked_surface(mesh: Mesh) -> tuple[FloatArray, IntArray]:
    if mesh.n_faces == 0:
        raise DegenerateGeometryError("completion mesh has no faces", vertices=mesh.n_vertices)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise DegenerateGeometryError(
            "face indices out of range",
            index_range=[int(faces.min()), int(faces.max())],
            vertices=int(vertices.shape[0]),
        )
    # All finite (the usual case) needs no look at which are used; else a vertex mask, not
    # np.unique: the same set without sorting 10⁵–10⁶ indices.
    if not np.isfinite(vertices).all():
        used = np.zeros(vertices.shape[0], dtype=bool)
        used[faces.ravel()] = True
        if not np.isfinite(vertices[used]).all():
            raise DegenerateGeometryError("completion mesh has non-finite vertices", faces=int(faces.shape[0]))
    return vertices, faces
