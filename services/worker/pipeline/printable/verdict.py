"""What a printable route returns, and the stage's verdict on it.

Owns :class:`PrintableResult` and :func:`require_printable` (a route's solid must be
watertight with a positive volume, else :class:`~shared.errors.NotPrintableError`).  The
mesh check itself, :func:`~services.worker.pipeline.geometry.verdict.check_printable`
(two faces per edge *and* manifold3d), lives in the geometry leaf because the printability metrics
use it too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.worker.pipeline.geometry.heightfield import MaskedGrid
from services.worker.pipeline.types import FloatArray, Mesh
from shared.errors import NotPrintableError
from shared.schemas import PrintMode

__all__ = ["PrintableResult", "require_printable"]


@dataclass(frozen=True)
class PrintableResult:
    """A printable solid and how it was made.

    Attributes
    ----------
    mesh : Mesh
        Watertight solid in millimetres, print frame (z up, base at z = 0); ``observed`` carried
        over from the nearest source vertex (walls and base are structure: ``False``).
    report : dict
        :func:`check_printable` verdict plus route details (grid, pitch, filled fraction, timings).
    transform : (4, 4) float64
        Affine map from camera-frame metres to print millimetres (homogeneous, column vectors).
    grid : MaskedGrid, optional
        The masked height grid ``mesh`` was laid out from (print millimetres), when the route
        built one: the repair deviation measures against it instead of recognising it again.
    """

    mesh: Mesh
    report: dict[str, Any] = field(default_factory=dict)
    transform: FloatArray = field(default_factory=lambda: np.eye(4))
    grid: MaskedGrid | None = None


def require_printable(result: PrintableResult, mode: PrintMode) -> PrintableResult:
    """Return ``result`` when its solid is watertight with a positive volume.

    Parameters
    ----------
    result : PrintableResult
        A route's output; its ``report`` holds the :func:`check_printable` keys.
    mode : PrintMode
        The route that built it (named in the error).

    Raises
    ------
    NotPrintableError
        The solid is not watertight or its volume is not positive.
    """
    report = result.report
    if not report["watertight"] or report["volume_mm3"] <= 0:
        raise NotPrintableError(
            f"{mode.value} route produced a solid that is not printable "
            f"(watertight={report['watertight']}, volume={report['volume_mm3']:.3g} mm³)",
            route=mode.value,
            report=report,
        )
    return result
