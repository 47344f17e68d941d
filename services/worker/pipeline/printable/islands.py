"""Several measured pieces in one print: which pieces to keep, and the plinth that joins them.

Owns :func:`kept_pieces` (the 8-connected pieces of a mask that are large enough, each with its
holes filled) and :func:`bridge_pieces` (straight strips of cells along the shortest links of
the pieces' minimum spanning tree, so the pieces and strips form one 4-connected piece).  The
strips are printed at base level: a plinth, neither measured nor inferred terrain.

Two fused pairs that do not overlap (the sol-395 Perseverance pairs: wedges 35° apart) leave a
DEM of disjoint measured pieces; keeping only the largest prints one pair, a bounding box
prints mostly invented fill between them.  The plinth keeps every piece as measured terrain in
one watertight solid and invents no terrain.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from services.worker.pipeline.printable.morphology import fill_holes
from services.worker.pipeline.types import BoolArray, IntArray

__all__ = ["bridge_pieces", "kept_pieces"]

_EIGHT = np.ones((3, 3), dtype=bool)


def kept_pieces(mask: BoolArray, min_share: float) -> list[BoolArray]:
    """Return the 8-connected pieces of ``mask`` whose area is ≥ ``min_share`` × the largest's, holes filled.

    Parameters
    ----------
    mask : (ny, nx) bool
    min_share : float
        In (0, 1]; 1 keeps the largest piece only (ties: the first in label order).

    Returns
    -------
    list of (ny, nx) bool
        Largest first; empty when ``mask`` is empty.
    """
    labels, n = ndimage.label(mask, structure=_EIGHT)
    if n == 0:
        return []
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    order = np.argsort(-sizes[1:], kind="stable") + 1
    largest = int(sizes[order[0]])
    keep = [int(k) for k in order if sizes[k] >= min_share * largest] or [int(order[0])]
    return [fill_holes(labels == k) for k in keep]


def bridge_pieces(pieces: list[BoolArray], width: float) -> BoolArray:
    """Return the cells of straight strips joining the pieces along their minimum spanning tree.

    Each tree edge links the closest pair of cells of two pieces (Euclidean, in cells); its strip
    is every cell whose centre lies within ``width / 2`` of that segment.

    Parameters
    ----------
    pieces : list of (ny, nx) bool
        Disjoint pieces (at least one).
    width : float
        Strip width in cells (≥ 2 keeps a strip 4-connected along a diagonal).

    Returns
    -------
    (ny, nx) bool
        The strips' cells (pieces' cells included where a strip overlaps them); all False for
        one piece.
    """
    shape = pieces[0].shape
    strips = np.zeros(shape, dtype=bool)
    k = len(pieces)
    if k < 2:
        return strips
    # Nearest cell of piece a to every cell of the grid, then the closest pair to each other piece.
    dist = np.full((k, k), np.inf)
    ends: dict[tuple[int, int], tuple[IntArray, IntArray]] = {}
    for a in range(k):
        d, idx = ndimage.distance_transform_edt(~pieces[a], return_indices=True)
        for b in range(k):
            if b == a:
                continue
            cand = np.flatnonzero(pieces[b].ravel())
            best = cand[int(np.argmin(d.ravel()[cand]))]
            if d.ravel()[best] < dist[a, b]:
                pb = np.array(np.unravel_index(best, shape))
                pa = np.array([idx[0].ravel()[best], idx[1].ravel()[best]])
                dist[a, b] = dist[b, a] = float(d.ravel()[best])
                ends[(a, b)] = ends[(b, a)] = (pa, pb)
    # Prim's tree over the pieces: k is a handful, an O(k²) loop is enough.
    in_tree = [0]
    ii, jj = np.mgrid[0 : shape[0], 0 : shape[1]]
    while len(in_tree) < k:
        rest = [b for b in range(k) if b not in in_tree]
        a, b = min(((a, b) for a in in_tree for b in rest), key=lambda ab: dist[ab])
        pa, pb = ends[(a, b)]
        strips |= _segment_cells(ii, jj, pa.astype(np.float64), pb.astype(np.float64), width / 2.0)
        in_tree.append(b)
    return strips


def _segment_cells(ii: IntArray, jj: IntArray, p: np.ndarray, q: np.ndarray, radius: float) -> BoolArray:
    """Cells whose (row, col) centre lies within ``radius`` of the segment p–q."""
    d = q - p
    length2 = float(d @ d)
    t = np.zeros(ii.shape) if length2 == 0 else np.clip(((ii - p[0]) * d[0] + (jj - p[1]) * d[1]) / length2, 0, 1)
    return np.asarray(np.hypot(ii - (p[0] + t * d[0]), jj - (p[1] + t * d[1])) <= radius, dtype=bool)
