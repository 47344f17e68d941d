"""DEM files: ``dem.tif`` written and GeoTIFF DEMs read (rasterio), and the σ colour ramp of the print.

Owns :func:`write_dem_artifacts` (a DEM print's files), :func:`write_dem_geotiff` (four float32
bands: height m, sigma m, sample count, measured flag; nodata outside the data; the frame named
in the file's tags and, where it is a CRS, as its CRS), :func:`read_dem_geotiff` (the checks
behind :func:`services.worker.prepare.load_dem`: what is not a DEM is refused with a
typed error), :func:`sigma_colors` and :func:`sigma_summary` (the printable mesh's per-vertex σ
as colours and as 3MF / OBJ metadata).  rasterio is imported
on first use: only DEM jobs need GDAL.

A GeoTIFF's rows run north to south; a :class:`~services.worker.pipeline.geometry.dem.Dem`'s
rows run northward from ``origin`` (the centre of its south-west cell), so rows are flipped on
the way in and out.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from services.worker.pipeline.geometry.dem import Dem
from services.worker.pipeline.types import FloatArray, Mesh
from shared.errors import DemBandsError, DemError, DemGeoreferenceError, DemNoDataError, DemTooLargeError

if TYPE_CHECKING:
    from services.worker.pipeline.export import PrintableFiles

__all__ = [
    "DEM_FILES",
    "NO_SIGMA_RGB",
    "RAMP_LEGEND",
    "read_dem_geotiff",
    "sigma_colors",
    "sigma_summary",
    "write_dem_artifacts",
    "write_dem_geotiff",
]

#: Nodata value of ``dem.tif`` (every band): the SRTM convention, far below any Mars height.
NODATA = -32768.0
#: Band descriptions of ``dem.tif``, in band order.
BANDS = ("height_m", "sigma_m", "sample_count", "measured")
#: Tag naming the grid's frame (e.g. ``rover(site=17,drive=1064)``), also for frames that are no CRS.
FRAME_TAG = "MARSPRINT_FRAME"
#: σ (print mm) at the top of the colour ramp: twice a 0.5 mm print tolerance, so the ramp's
#: middle is the tolerance itself.
RAMP_MAX_MM = 1.0
#: Ramp stops (σ / RAMP_MAX_MM → sRGB), a viridis-like dark-blue → green → yellow.
_RAMP = np.array(
    [[0.0, 68, 1, 84], [0.25, 59, 82, 139], [0.5, 33, 145, 140], [0.75, 94, 201, 98], [1.0, 253, 231, 37]]
)
#: Vertices without a σ (walls, base): neutral stone, as in the preview.
NO_SIGMA_RGB = (150, 146, 140)
RAMP_LEGEND = (
    f"uncertainty colours: height sigma 0 mm (dark blue) to >= {RAMP_MAX_MM:g} mm (yellow) at print scale; "
    f"grey = no estimate (walls, base)"
)


#: Files a DEM print writes besides the printable formats and the preview.
DEM_FILES = ("dem.tif", "uncertainty.ply", "uncertainty.obj")


def write_dem_artifacts(out_dir: Path, dem: Dem, printable: PrintableFiles) -> list[str]:
    """Write a DEM print's files into ``out_dir``: ``dem.tif``, the printable formats, the σ meshes.

    Parameters
    ----------
    out_dir : Path
    dem : Dem
        The DEM printed (``dem.tif``: height, sigma, sample count, measured flag).
    printable : PrintableFiles
        Its mesh the printable solid, millimetres, with per-vertex ``sigma`` (print mm); the σ
        summary is added to its header and metadata.

    Returns
    -------
    list of str
        Names written: ``dem.tif``, ``printable.<ext>``, ``uncertainty.ply`` and ``uncertainty.obj``
        (the solid coloured by its height σ, :func:`sigma_colors`).
    """
    from services.worker.pipeline.export import write_obj, write_ply_mesh, write_printable_files

    write_dem_geotiff(out_dir / "dem.tif", dem)
    printed = printable.mesh
    summary = sigma_summary(printed)
    lines = [*printable.header, "sigma: " + ", ".join(f"{k}={v}" for k, v in summary.items())]
    summarised = replace(printable, header=lines, metadata={**printable.metadata, **summary})
    written = ["dem.tif", *write_printable_files(out_dir, summarised)]
    ramp = sigma_colors(printed.sigma)
    write_ply_mesh(out_dir / "uncertainty.ply", printed, colors=ramp)
    write_obj(out_dir / "uncertainty.obj", printed, header_lines=[*lines, RAMP_LEGEND], colors=ramp)
    return [*written, "uncertainty.ply", "uncertainty.obj"]


def write_dem_geotiff(path: Path, dem: Dem) -> None:
    """Write ``dem`` as a tiled, deflate-compressed float32 GeoTIFF.

    Parameters
    ----------
    path : Path
    dem : Dem
        Bands written: height (m), sigma (m), sample count, measured (1/0); :data:`NODATA` where
        the height is NaN.  The transform puts cell centres at the DEM's (e, n); the frame is in
        the :data:`FRAME_TAG` tag and, when it parses as a CRS, is the file's CRS.
    """
    import rasterio
    from rasterio.transform import Affine

    h, w = dem.shape
    data = np.isfinite(dem.height)
    bands = np.stack(
        [
            np.where(data, dem.height, NODATA),
            np.where(data & np.isfinite(dem.sigma), dem.sigma, NODATA),
            np.where(data, dem.count, NODATA),
            np.where(data, dem.measured, NODATA),
        ]
    ).astype(np.float32)[:, ::-1]  # north-up rows
    west = float(dem.origin[0]) - dem.cell_m / 2
    north = float(dem.origin[1]) + (h - 0.5) * dem.cell_m
    profile: dict[str, Any] = {
        "driver": "GTiff", "width": w, "height": h, "count": len(BANDS), "dtype": "float32",
        "nodata": NODATA, "transform": Affine(dem.cell_m, 0.0, west, 0.0, -dem.cell_m, north),
        "compress": "deflate", "tiled": w >= 256 and h >= 256,
    }  # fmt: skip
    crs = _crs(dem.frame)
    if crs is not None:
        profile["crs"] = crs
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(bands)
        for i, name in enumerate(BANDS, start=1):
            dst.set_band_description(i, name)
        dst.update_tags(**{FRAME_TAG: dem.frame, "AREA_OR_POINT": "Area", "UNITS": "metre"})


def _crs(frame: str) -> Any:
    """Return the frame as a CRS when it is one (an uploaded DEM's), else a local metric CRS named after it."""
    from rasterio.crs import CRS
    from rasterio.errors import CRSError

    if frame.upper().startswith(("EPSG:", "ESRI:", "IAU_", "+PROJ")) or "[" in frame:
        try:
            return CRS.from_user_input(frame)
        except (CRSError, ValueError, TypeError):
            pass
    name = frame.replace('"', "'")
    try:
        return CRS.from_wkt(f'LOCAL_CS["{name}",LOCAL_DATUM["marsprint",0],UNIT["metre",1]]')
    except (CRSError, ValueError):
        return None


def read_dem_geotiff(path: Path, *, max_pixels: int) -> Dem:
    """Read a GeoTIFF DEM, refusing what is not one.

    Parameters
    ----------
    path : Path
    max_pixels : int
        Largest accepted width × height, checked from the header before any cell is read.

    Returns
    -------
    Dem
        One-band files: every valid cell measured, sigma NaN, count 0.  ``dem.tif`` files (band
        descriptions :data:`BANDS`): all four grids as written.  ``frame``: the :data:`FRAME_TAG`
        tag, else the CRS's text.

    Raises
    ------
    DemError
        Not a readable GeoTIFF (another format, truncated, corrupt) or a non-numeric band.
    DemTooLargeError
        More than ``max_pixels`` cells.
    DemBandsError
        Several bands that are not a ``dem.tif``'s.
    DemGeoreferenceError
        No transform (pixel coordinates), a rotated grid, non-square cells, or a geographic CRS
        (degrees are not a metric scale).
    DemNoDataError
        Every cell nodata or non-finite.
    """
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioError

    name = Path(path).name
    try:
        with warnings.catch_warnings():
            # A file without georeferencing is refused below, with its own code.
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            src = rasterio.open(path)
    except (RasterioError, OSError) as exc:
        raise DemError(f"{name}: not a readable GeoTIFF ({exc})", file=name) from None
    with src:
        if src.driver != "GTiff":
            raise DemError(f"{name}: a {src.driver} raster, not a GeoTIFF", file=name, driver=src.driver)
        w, h = int(src.width), int(src.height)
        if w * h > max_pixels:
            raise DemTooLargeError(
                f"{name}: {w}x{h} = {w * h} cells exceeds the limit of {max_pixels}",
                file=name, width=w, height=h, max_pixels=max_pixels,
            )  # fmt: skip
        descriptions = tuple(src.descriptions)
        ours = descriptions[: len(BANDS)] == BANDS
        if src.count != 1 and not ours:
            raise DemBandsError(
                f"{name}: {src.count} bands ({', '.join(str(d) for d in descriptions)}); a DEM has one height band",
                file=name, bands=src.count,
            )  # fmt: skip
        if any(not np.issubdtype(np.dtype(d), np.number) or np.issubdtype(np.dtype(d), np.complexfloating)
               for d in src.dtypes):  # fmt: skip
            raise DemError(f"{name}: band type {src.dtypes[0]} is not a real number", file=name)
        cell, west, north = _georeference(src, name)
        try:
            arrays = src.read(list(range(1, (len(BANDS) if ours else 1) + 1)), masked=True)
        except (RasterioError, OSError) as exc:
            raise DemError(f"{name}: cannot read its cells ({exc})", file=name) from None
        tags = src.tags()
        frame = tags.get(FRAME_TAG) or (src.crs.to_string() if src.crs is not None else "unreferenced")
    grids = [np.ma.filled(a.astype(np.float64), np.nan)[::-1] for a in arrays]  # rows northward
    height = grids[0]
    data = np.isfinite(height)
    if not data.any():
        raise DemNoDataError(f"{name}: every cell is nodata", file=name)
    height = np.where(data, height, np.nan)
    if ours:
        sigma = np.where(data & np.isfinite(grids[1]), grids[1], np.nan)
        count = np.where(data & np.isfinite(grids[2]), grids[2], 0).astype(np.int32)
        measured = data & (np.nan_to_num(grids[3]) > 0.5)
    else:
        sigma = np.full(height.shape, np.nan)
        count = np.zeros(height.shape, dtype=np.int32)
        measured = data
    origin = np.array([west + cell / 2, north - (h - 0.5) * cell])
    return Dem(height, sigma, count, measured, origin, cell, frame)


def _georeference(src: Any, name: str) -> tuple[float, float, float]:
    """(cell size m, west edge, north edge) of a north-up grid with square metric cells."""
    t = src.transform
    if t.is_identity:
        raise DemGeoreferenceError(f"{name}: no georeferencing (pixel coordinates only): no cell size", file=name)
    if abs(t.b) > 1e-12 * abs(t.a) or abs(t.d) > 1e-12 * abs(t.e):
        raise DemGeoreferenceError(f"{name}: the grid is rotated; resample it north-up first", file=name)
    if t.e >= 0:
        raise DemGeoreferenceError(f"{name}: rows must run north to south (negative y pixel size)", file=name)
    if not np.isclose(abs(t.a), abs(t.e), rtol=1e-6):
        raise DemGeoreferenceError(
            f"{name}: cells are {abs(t.a):g} x {abs(t.e):g}, not square; resample to square cells", file=name
        )
    if src.crs is not None and src.crs.is_geographic:
        raise DemGeoreferenceError(
            f"{name}: cells are in degrees ({src.crs.to_string()}); project the DEM to metres first", file=name
        )
    factor = 1.0
    if src.crs is not None and src.crs.is_projected:
        factor = float(src.crs.linear_units_factor[1])
    cell = abs(t.a) * factor
    if not (np.isfinite(cell) and cell > 0):
        raise DemGeoreferenceError(f"{name}: cell size {cell} is not a positive length", file=name)
    return cell, float(t.c) * factor, float(t.f) * factor


def sigma_colors(sigma: FloatArray | None) -> np.ndarray:
    """(n, 3) uint8 colours of per-vertex σ (print mm) on the ramp 0 → :data:`RAMP_MAX_MM`; grey where NaN."""
    if sigma is None:
        raise ValueError("the mesh carries no sigma")
    s = np.asarray(sigma, dtype=np.float64)
    t = np.clip(np.nan_to_num(s, nan=0.0) / RAMP_MAX_MM, 0.0, 1.0)
    rgb = np.column_stack([np.interp(t, _RAMP[:, 0], _RAMP[:, k]) for k in (1, 2, 3)])
    rgb[~np.isfinite(s)] = NO_SIGMA_RGB
    return np.asarray(np.rint(rgb), dtype=np.uint8)


def sigma_summary(mesh: Mesh) -> dict[str, str]:
    """3MF / OBJ metadata of the top's σ: mean and 95th percentile in print mm, vertices with one."""
    s = np.asarray(mesh.sigma if mesh.sigma is not None else [], dtype=np.float64)
    s = s[np.isfinite(s)]
    if s.size == 0:
        return {"sigma_mm_mean": "none", "sigma_mm_p95": "none", "sigma_vertices": "0"}
    return {
        "sigma_mm_mean": f"{s.mean():.4f}",
        "sigma_mm_p95": f"{np.percentile(s, 95):.4f}",
        "sigma_vertices": str(int(s.size)),
    }
