"""Binary morphology on node and cell masks, the footprint's: discs, depths, hole filling.

Owns :func:`disc`, :func:`dilate`, :func:`erode`, :func:`interior` and :func:`fill_holes`, each
the same mask as scipy.ndimage gives, bit for bit (``binary_dilation`` / ``binary_erosion``
with a :func:`disc` structure, a thresholded ``distance_transform_edt``, ``binary_fill_holes``),
at a fraction of the cost on a footprint grid (~300 × 320 nodes): the dilations and erosions
are OpenCV's (a disc-shaped kernel over the mask as 0/1 bytes, vectorised, where ndimage
visits every structure element at every node in turn, or for the distances runs a feature
transform), and a filled mask is one labelling of the background.
"""

from __future__ import annotations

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
    return _filter(mask, disc(radius), border, dilation=True)


def erode(mask: BoolArray, radius: int, *, border: bool = False) -> BoolArray:
    """``ndimage.binary_erosion(mask, disc(radius), border_value=border)``, bit for bit.

    Parameters and shapes as :func:`dilate`; returns the nodes whose whole disc lies in ``mask``.
    """
    return _filter(mask, disc(radius), border, dilation=False)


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
    r = np.arange(-int(radius), int(radius) + 1)
    return _filter(mask, r[:, None] ** 2 + r[None, :] ** 2 <= radius * radius, False, dilation=False)


def _filter(mask: BoolArray, kernel: BoolArray, border: bool, *, dilation: bool) -> BoolArray:
    """OpenCV's dilation (max) or erosion (min) of ``mask`` over a symmetric ``kernel``, ``border`` beyond the array."""
    import cv2

    grid = np.ascontiguousarray(mask, dtype=bool)
    if grid.size == 0:
        return grid.copy()
    op = cv2.dilate if dilation else cv2.erode
    out = op(grid.view(np.uint8), kernel.astype(np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=int(border))
    result: BoolArray = np.asarray(out).view(bool)
    return result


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
