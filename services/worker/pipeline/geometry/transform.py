"""Affine maps between frames (camera metres, ground metres, print millimetres).

Owns the homogeneous ``(4, 4)`` convention (column vectors, ``p' = A·p + t``) that the
printable routes build and the metrics and the report apply.  A leaf: numpy only.
"""

from __future__ import annotations

import numpy as np

from services.worker.pipeline.types import FloatArray

__all__ = ["affine", "apply_transform"]


def affine(linear: FloatArray, offset: FloatArray) -> FloatArray:
    """Build the ``(4, 4)`` homogeneous transform ``p ↦ linear · p + offset``.

    Parameters
    ----------
    linear : (3, 3) float64
    offset : (3,) float64

    Returns
    -------
    transform : (4, 4) float64
    """
    out = np.eye(4)
    out[:3, :3] = linear
    out[:3, 3] = offset
    return out


def apply_transform(transform: FloatArray, points: FloatArray) -> FloatArray:
    """Map ``(n, 3)`` points through a ``(4, 4)`` affine transform (e.g. camera metres → print mm)."""
    # A contiguous copy of the 3 × 3 transpose: the product goes to BLAS (same bits), where the
    # strided view fell back to numpy's loop at 3× the time.
    linear_t = np.ascontiguousarray(transform[:3, :3].T)
    out: FloatArray = points @ linear_t + transform[:3, 3]
    return out
