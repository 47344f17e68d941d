"""Digital elevation models and the points fused into them: the containers of multi-view terrain.

Owns :class:`Dem` (a height grid with per-cell uncertainty, sample count and measured flag, in a
named horizontal frame) and :class:`FramePoints` (one stereo pair's points carried into such a
frame, each with its range uncertainty), plus the axis change from the JPL rover/site frames
(x north/forward, y east/right, z down) to the grid's east/north/up axes.  Numpy only, so the
stages, the metrics and the worker layer (which passes points between Celery tasks as ``.npz``
files) all share it.

Axes everywhere here: ``e`` (east, or right of the rover), ``n`` (north, or forward), ``u``
(up), metres, right-handed; a DEM's column j is at ``e = origin[0] + j * cell_m`` and its row i
at ``n = origin[1] + i * cell_m`` (rows go northward).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.checks import check_shape
from shared.errors import InputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: JPL frame (x north/forward, y east/right, z down) to (e, n, u): a proper rotation (det +1),
#: so a print made in (e, n, u) is not mirrored.
JPL_TO_ENU: FloatArray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def jpl_to_enu(points: FloatArray) -> FloatArray:
    """Return (N, 3) float64 points of a JPL rover/site frame in (e, n, u) axes, metres."""
    pts = np.asarray(points, dtype=np.float64)
    check_shape(pts, ("N", 3), "points")
    return pts @ JPL_TO_ENU.T


@dataclass(frozen=True)
class Dem:
    """A height grid on the ground plane of ``frame``.

    Attributes
    ----------
    height : (H, W) float64
        Height (u) in metres; NaN where the grid holds nothing (outside the data).
    sigma : (H, W) float64
        One-sigma height uncertainty in metres; NaN where ``height`` is NaN.  Inferred cells
        carry a sigma that grows with their distance from measurement.
    count : (H, W) int32
        Number of measured samples fused into each cell (0 for inferred or empty cells).
    measured : (H, W) bool
        The cell's height comes from measurement (enough samples, sigma within tolerance);
        False for inferred fill and empty cells.
    origin : (2,) float64
        (e, n) of the centre of cell [0, 0], metres.
    cell_m : float
        Cell size, metres (square cells).
    frame : str
        What the coordinates are in, e.g. ``"rover(site=17,drive=1064)"``, ``"site(17)"``,
        ``"camera"`` (an uploaded pair's robust ground frame) or a GeoTIFF's CRS text.
    """

    height: FloatArray
    sigma: FloatArray
    count: npt.NDArray[np.int32]
    measured: BoolArray
    origin: FloatArray
    cell_m: float
    frame: str = "camera"

    def __post_init__(self) -> None:
        """Check that every grid has the height grid's shape and the cell size is positive."""
        check_shape(np.asarray(self.height), ("H", "W"), "dem.height")
        shape = tuple(int(s) for s in np.asarray(self.height).shape)
        for name in ("sigma", "count", "measured"):
            check_shape(np.asarray(getattr(self, name)), shape, f"dem.{name}")
        check_shape(np.asarray(self.origin), (2,), "dem.origin")
        if not (np.isfinite(self.cell_m) and self.cell_m > 0):
            raise InputError(f"DEM cell size must be a positive number of metres, got {self.cell_m}")

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the grids."""
        return (int(self.height.shape[0]), int(self.height.shape[1]))

    def cell_centres(self) -> tuple[FloatArray, FloatArray]:
        """Return (W,) east and (H,) north coordinates of the cell centres, metres."""
        h, w = self.shape
        return (
            self.origin[0] + self.cell_m * np.arange(w, dtype=np.float64),
            self.origin[1] + self.cell_m * np.arange(h, dtype=np.float64),
        )


@dataclass(frozen=True)
class FramePoints:
    """One stereo pair's measured points in a common frame, with their uncertainty.

    Attributes
    ----------
    pair_id : str
        Stable name of the pair within its job (e.g. its spacecraft clock or upload index).
    points : (N, 3) float64
        Points in (e, n, u) axes of ``frame``, metres.
    sigma : (N,) float64
        One-sigma range uncertainty along the viewing ray, metres (sigma_z = z^2 sigma_d / (f B)).
    colors : (N, 3) uint8
        Image grey or colour at each point.
    camera_center : (3,) float64
        The left camera's centre in the same axes, metres (the viewing rays start there).
    frame : str
        See :attr:`Dem.frame`; pairs are fused only when their frames are equal.
    info : dict
        JSON-serialisable per-pair facts (provenance, stereo metrics, rectification residuals).
    """

    pair_id: str
    points: FloatArray
    sigma: FloatArray
    colors: npt.NDArray[np.uint8]
    camera_center: FloatArray
    frame: str
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Check the arrays' shapes agree."""
        check_shape(np.asarray(self.points), ("N", 3), "points")
        n = int(np.asarray(self.points).shape[0])
        check_shape(np.asarray(self.sigma), (n,), "sigma")
        check_shape(np.asarray(self.colors), (n, 3), "colors")
        check_shape(np.asarray(self.camera_center), (3,), "camera_center")

    def save(self, path: Path) -> None:
        """Write the points to ``path`` as a compressed ``.npz`` (info as JSON inside)."""
        np.savez_compressed(
            path,
            points=np.asarray(self.points, dtype=np.float64),
            sigma=np.asarray(self.sigma, dtype=np.float64),
            colors=np.asarray(self.colors, dtype=np.uint8),
            camera_center=np.asarray(self.camera_center, dtype=np.float64),
            meta=np.array(json.dumps({"pair_id": self.pair_id, "frame": self.frame, "info": self.info})),
        )

    @classmethod
    def load(cls, path: Path) -> FramePoints:
        """Read points written by :meth:`save`; ``InputError`` when the file is not such a file."""
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                return cls(
                    pair_id=str(meta["pair_id"]),
                    points=data["points"].astype(np.float64),
                    sigma=data["sigma"].astype(np.float64),
                    colors=data["colors"].astype(np.uint8),
                    camera_center=data["camera_center"].astype(np.float64),
                    frame=str(meta["frame"]),
                    info=dict(meta.get("info") or {}),
                )
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"{Path(path).name} is not a saved point set: {exc}") from exc
