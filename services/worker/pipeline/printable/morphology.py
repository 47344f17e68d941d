"""Binary morphology on node and cell masks, the footprint's: discs, depths, hole filling.

Owns :func:`disc`, :func:`dilate`, :func:`erode`, :func:`interior` and :func:`fill_holes`, each
the same mask as scipy.ndimage gives, bit for bit (``binary_dilation`` / ``binary_erosion``
with a :func:`disc` structure, a thresholded ``distance_transform_edt``, ``binary_fill_holes``),
at a fraction of the cost on a footprint grid (~300 × 320 nodes): ndimage visits every
structure element at every node (or, for the distances, runs a feature transform), while a
disc is a stack of centred rows, so a dilation is a few whole-array ORs of shifted views (rows
widened one step at a time, then the rows of the disc stacked), and a filled mask is one
labelling of the background.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from services.worker.pipeline.types import BoolArray

__all__ = ["dilate", "disc", "erode", "fill_holes", "interior"]


def disc(radius: int) -> BoolArray:
    """(2r + 1, 2r + 1) bool: the offsets (dy, dx) with dy² + dx² ≤ r² + r (a rounder disc than ≤ r²)."""
    r = np.arange(-radius, radius + 1)
    return np.asarray(r[:, None] ** 2 + r[None, :] ** 2 <= radius * radius + radius, dtype=bool)


def dilate(mask: BoolArray, radius: int, *, border: bool = False) -> BoolArray:
    """``ndimage.binary_dilation(mask, disc(radius), border_value=border)``, bit for bit.

    Parameters
    ----------
    mask : (ny, nx) bool
    radius : int
        ≥ 0.
    border : bool
        What the nodes beyond the array count as.

    Returns
    -------
    (ny, nx) bool
        The nodes within the disc of some node of ``mask`` (the disc is symmetric: its
        reflection, which a dilation uses, is itself).
    """
    return _sweep(mask, _half_widths(radius, radius * radius + radius), border, np.logical_or)


def erode(mask: BoolArray, radius: int, *, border: bool = False) -> BoolArray:
    """``ndimage.binary_erosion(mask, disc(radius), border_value=border)``, bit for bit.

    Parameters and shapes as :func:`dilate`; returns the nodes whose whole disc lies in ``mask``.
    """
    return _sweep(mask, _half_widths(radius, radius * radius + radius), border, np.logical_and)


def interior(mask: BoolArray, radius: int) -> BoolArray:
    """Return the nodes of ``mask`` farther than ``radius`` from every node outside it (and beyond the array).

    ``ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1] > radius``, bit for bit: an
    erosion by the offsets within ``radius`` (a node beyond the array within reach is as near as
    the padding's node where it crosses).

    Parameters
    ----------
    mask : (ny, nx) bool
    radius : int
        ≥ 0, in nodes.

    Returns
    -------
    (ny, nx) bool
    """
    return _sweep(mask, _half_widths(radius, radius * radius), False, np.logical_and)


def _half_widths(radius: int, limit: int) -> list[int]:
    """For each row dy = 0 .. radius of a disc, the largest dx with dx² + dy² ≤ ``limit``."""
    return [math.isqrt(limit - dy * dy) for dy in range(int(radius) + 1)]


def _sweep(mask: BoolArray, half: list[int], border: bool, combine: np.ufunc) -> BoolArray:
    """Combine ``mask`` over a disc's offsets (rows ``half`` wide): along rows, then across the rows."""
    ny, nx = mask.shape
    r = max(len(half) - 1, half[0])
    padded = np.pad(np.asarray(mask, dtype=bool), r, constant_values=border)
    # rows[w]: each node combined over dx in [-w, w], for all padded rows.
    rows = [padded[:, r : r + nx].copy()]
    for w in range(1, half[0] + 1):
        widened = combine(rows[-1], padded[:, r + w : r + w + nx])
        combine(widened, padded[:, r - w : r - w + nx], out=widened)
        rows.append(widened)
    out = rows[half[0]][r : r + ny].copy()
    for dy in range(1, len(half)):
        row = rows[half[dy]]
        combine(out, row[r + dy : r + dy + ny], out=out)
        combine(out, row[r - dy : r - dy + ny], out=out)
    return out


def fill_holes(mask: BoolArray) -> BoolArray:
    """``ndimage.binary_fill_holes(mask)``, bit for bit: background not 4-connected to the border is filled.

    Parameters
    ----------
    mask : (ny, nx) bool

    Returns
    -------
    (ny, nx) bool
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.size == 0:
        return mask.copy()
    labels, n = ndimage.label(~mask)  # 4-connected, as binary_fill_holes' default structure
    outside = np.zeros(n + 1, dtype=bool)
    for edge in (labels[0], labels[-1], labels[:, 0], labels[:, -1]):
        outside[edge] = True
    outside[0] = False  # label 0: the mask itself
    filled: BoolArray = ~outside[labels]
    return filled
