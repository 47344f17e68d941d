"""Exact point-to-mesh distance without a ray-tracing library.

Owns :func:`point_mesh_distance`: the Euclidean distance from each query point to the nearest
point of a triangle mesh, exact (to float64 rounding), for the repair deviation metric.  A leaf:
numpy and scipy only (Open3D's Embree scene gave the same figures but cost ~0.5 s of import on
the CLI's default path).

* A height-grid solid (the solid route's output, recognised by
  :func:`~services.worker.pipeline.geometry.heightfield.heightfield_grid`) is searched cell by
  cell: the triangles of the cell under a point first, then rings of cells while a ring's
  horizontal distance is below the best distance found, since 3-D distance is never less than
  horizontal distance.  Walls and base are planar and axis-aligned: a point whose projection
  onto a wall falls inside it is at its plane distance; otherwise the wall's nearest point is on
  its boundary, which lies on the top's border, the base or a corner edge, all measured anyway.
* A masked height-grid solid (walls along any outline,
  :func:`~services.worker.pipeline.geometry.heightfield.masked_grid`): a point over the
  footprint is first measured to the top triangle under it (and to its cell's other triangle
  when the diagonal is nearer than that), any other point to the nearest kept cell; that
  bound then names every cell that could hold a nearer face (those within it horizontally,
  since 3-D distance is never less than horizontal distance), whose top triangles, and walls
  on their sides, are measured exactly.  A wall stands on a side of its kept cell, so no wall
  nearer than the bound is missed, and a wall's bottom edge is the base's outline, which
  covers the base outside the footprint; under the footprint the base is at |z|.
* Any other mesh: every triangle is cut (longest-edge bisection) into pieces whose centroid lies
  within ``r`` of all their points, and a k-d tree holds the pieces' centroids.  A piece whose
  centroid is at distance ≥ ``D`` from a point is at distance ≥ ``D − r`` from it; with ``d`` the
  exact distance to the parent triangles of the ``k`` nearest pieces, ``d ≤ D_k − r`` proves no
  unvisited piece is nearer, else the point retries with more pieces.  A piece's parent is never
  farther than the piece, so the minimum over parents is the minimum over the mesh.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial import cKDTree

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.heightfield import HeightGrid, MaskedGrid, heightfield_grid, masked_grid
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray

__all__ = ["point_mesh_distance", "point_triangle_distance"]

#: Nearest pieces tried per point before the bound is checked: enough that on a regular grid
#: the bound holds for nearly every point, few enough to keep the exact solve cheap.
_K = 16

_Floats = npt.NDArray[np.floating[Any]]

#: Points and corners are measured this many at a time: a slice's temporaries stay in cache.
_CHUNK = 8192

#: Most (point, cell) pairs one pass of the masked-grid search forms (~100 bytes each: ~0.1 GB).
_MAX_PAIRS = 1_000_000


def point_mesh_distance(
    points: FloatArray, vertices: FloatArray, faces: IntArray, *, masked: MaskedGrid | None = None
) -> FloatArray:
    """Distance from each point to the nearest point of a triangle mesh.

    Parameters
    ----------
    points : (p, 3) float64
    vertices : (n, 3) float64, same unit as ``points``
    faces : (m, 3) int64, m ≥ 1
    masked : MaskedGrid, optional
        The mesh's masked height grid when the caller built the mesh from one (its
        :func:`~services.worker.pipeline.geometry.heightfield.masked_layout` faces and vertices
        at its nodes, as :func:`~services.worker.pipeline.geometry.heightfield.masked_grid`
        would recognise): the layout is then not recognised again.

    Returns
    -------
    distance : (p,) float64
        Exact Euclidean distance to the mesh surface (unsigned), same unit.
    """
    check_shape(points, ("p", 3), "points")
    check_shape(vertices, ("n", 3), "vertices")
    check_shape(faces, ("m", 3), "faces")
    points = np.asarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0)
    vertices, faces = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    if masked is None:
        grid = heightfield_grid(vertices, faces)
        if grid is not None:
            return _height_grid_distance(points, grid)
        masked = masked_grid(vertices, faces)
    if masked is not None:
        return _masked_grid_distance(points, masked, vertices, faces)
    return _pieces_distance(points, vertices[faces])


def _pieces_distance(points: FloatArray, tri: FloatArray) -> FloatArray:
    """Exact distance from points to a triangle soup (m, 3, 3), by bisected pieces in a k-d tree."""
    pieces, parent = _bisect_to_radius(tri)
    centroid = pieces.mean(axis=1)
    radius = float(np.linalg.norm(pieces - centroid[:, None, :], axis=2).max())
    tree = cKDTree(centroid)
    dist = np.full(points.shape[0], np.inf)
    todo = np.arange(points.shape[0])
    k = _K
    while todo.size:
        # Points whose bound failed retry with 4× the pieces, until the bound holds or every
        # piece was tried.
        k = min(k, centroid.shape[0])
        reach, nearest = tree.query(points[todo], k=k)
        reach, nearest = reach.reshape(todo.size, k), nearest.reshape(todo.size, k)
        exact = point_triangle_distance(np.repeat(points[todo], k, axis=0), tri[parent[nearest].ravel()])
        dist[todo] = np.minimum(dist[todo], exact.reshape(todo.size, k).min(axis=1))
        if k == centroid.shape[0]:
            break
        todo = todo[dist[todo] > reach[:, -1] - radius]
        k *= 4
    return dist


def _height_grid_distance(points: FloatArray, grid: HeightGrid) -> FloatArray:
    """Exact distance from points to a height-grid solid (top, four walls, base at z = 0)."""
    h, cell = grid.heights, grid.cell
    ny, nx = h.shape
    width, depth = (nx - 1) * cell, (ny - 1) * cell
    px, py, pz = points[:, 0], points[:, 1], points[:, 2]
    # Base rectangle and the four vertical corner edges.
    out_x = np.maximum(np.maximum(-px, px - width), 0.0)
    out_y = np.maximum(np.maximum(-py, py - depth), 0.0)
    best: FloatArray = np.sqrt(out_x**2 + out_y**2 + pz**2)
    for cx, cy, hc in ((0.0, 0.0, h[0, 0]), (width, 0.0, h[0, -1]), (0.0, depth, h[-1, 0]), (width, depth, h[-1, -1])):
        dz = pz - np.clip(pz, 0.0, hc)
        best = np.minimum(best, np.sqrt((px - cx) ** 2 + (py - cy) ** 2 + dz**2))
    # Walls, where the point's projection falls inside them (else their boundary is measured).
    ys, xs = np.arange(ny) * cell, np.arange(nx) * cell
    along_y = (py >= 0) & (py <= depth) & (pz >= 0)
    along_x = (px >= 0) & (px <= width) & (pz >= 0)
    for inside, gap in (
        (along_y & (pz <= np.interp(py, ys, h[:, 0])), np.abs(px)),
        (along_y & (pz <= np.interp(py, ys, h[:, -1])), np.abs(px - width)),
        (along_x & (pz <= np.interp(px, xs, h[0, :])), np.abs(py)),
        (along_x & (pz <= np.interp(px, xs, h[-1, :])), np.abs(py - depth)),
    ):
        best = np.where(inside, np.minimum(best, gap), best)
    # Top: the cell under the clamped point, then rings of cells while they could be nearer.
    ci = np.clip(np.floor(py / cell), 0, ny - 2).astype(np.int64)
    cj = np.clip(np.floor(px / cell), 0, nx - 2).astype(np.int64)
    best = np.minimum(best, _cell_distance(np.ascontiguousarray(points.T), ci, cj, h, cell))
    # Every cell of ring r is at least (r − 1) cells plus the point's distance to its own
    # cell's border away horizontally (0 for a point outside the grid): a point nearer to its
    # surface than that skips the ring (most do, already at ring 1).
    fx, fy = px - cj * cell, py - ci * cell
    margin = np.maximum(np.minimum(np.minimum(fx, cell - fx), np.minimum(fy, cell - fy)), 0.0)
    todo = np.arange(points.shape[0])
    for ring in range(1, max(ny, nx)):
        todo = todo[best[todo] > (ring - 1) * cell + margin[todo]]
        if not todo.size:
            break
        for di in range(-ring, ring + 1):
            for dj in range(-ring, ring + 1):
                if max(abs(di), abs(dj)) != ring:
                    continue
                i, j = ci[todo] + di, cj[todo] + dj
                p = points[todo]
                gap_x = np.maximum(np.maximum(j * cell - p[:, 0], p[:, 0] - (j + 1) * cell), 0.0)
                gap_y = np.maximum(np.maximum(i * cell - p[:, 1], p[:, 1] - (i + 1) * cell), 0.0)
                near = (i >= 0) & (i <= ny - 2) & (j >= 0) & (j <= nx - 2) & (np.hypot(gap_x, gap_y) < best[todo])
                if near.any():
                    sel = todo[near]
                    best[sel] = np.minimum(best[sel], _cell_distance(points[sel].T, i[near], j[near], h, cell))
    return best


def _masked_grid_distance(points: FloatArray, grid: MaskedGrid, vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Exact distance from points to a masked height-grid solid (top over kept cells, walls, base)."""
    cell, h, kept = grid.cell, grid.heights, grid.cells
    ny, nx = h.shape
    p = np.ascontiguousarray(points.T)  # (3, n): one contiguous row per coordinate
    fx, fy = p[0] / cell, p[1] / cell
    ci = np.clip(np.floor(fy), 0, ny - 2).astype(np.int64)
    cj = np.clip(np.floor(fx), 0, nx - 2).astype(np.int64)
    inside = (p[0] >= 0) & (p[1] >= 0) & (p[0] <= (nx - 1) * cell) & (p[1] <= (ny - 1) * cell)
    over = inside & kept[ci, cj]
    # A first bound: over the footprint, the top triangle under the point, then its cell's other
    # triangle only if that one is horizontally nearer than the bound (its gap is the distance to
    # the cell's diagonal); elsewhere both triangles of the nearest kept cell.
    best = np.empty(p.shape[1])
    done_i, done_j = ci.copy(), cj.copy()
    on = np.flatnonzero(over)
    u, w = fx[on] - cj[on], fy[on] - ci[on]
    lower = u >= w  # under the first triangle (v00, v01, v11)
    best[on] = _cell_triangle_distance(p[:, on], ci[on], cj[on], lower, h, cell)
    sibling = np.flatnonzero(best[on] > np.abs(u - w) * (cell / np.sqrt(2.0)))
    if sibling.size:
        at = on[sibling]
        other = _cell_triangle_distance(p[:, at], ci[at], cj[at], ~lower[sibling], h, cell)
        best[at] = np.minimum(best[at], other)
    off = np.flatnonzero(~over)
    if off.size:
        _, (near_i, near_j) = ndimage.distance_transform_edt(~kept, return_indices=True)
        done_i[off], done_j[off] = near_i[ci[off], cj[off]], near_j[ci[off], cj[off]]
        best[off] = _cell_distance(p[:, off], done_i[off], done_j[off], h, cell)
    # The base, over the kept cells, at |z| below a point inside the footprint; its outline (the
    # walls' bottom edges) is measured with the walls.
    best[on] = np.minimum(best[on], np.abs(p[2, on]))
    n_edges, start = grid.layout.bottom_nodes.size, grid.layout.n_top_faces
    wall_faces = faces[start : start + n_edges], faces[start + n_edges : start + 2 * n_edges]
    walls = _wall_index(grid, vertices, wall_faces[0])
    # Every face nearer than the bound lies over a kept cell within the bound horizontally (a
    # wall stands on a side of its kept cell): those cells are in the bound's square of cells.
    # A point over the footprint whose square lies inside its own cell is done (no wall nor
    # other cell is that near).
    reach = best / cell
    spill = (np.floor(fy - reach) != np.floor(fy + reach)) | (np.floor(fx - reach) != np.floor(fx + reach))
    todo = np.flatnonzero(spill | ~over)
    has_wall = _has_wall(walls)
    for sel in _batches(todo, reach[todo], ny, nx):
        owner, i, j = _cells_in_reach(fx[sel], fy[sel], reach[sel], ny, nx)
        owner = sel[owner]
        keep = kept[i, j]
        owner, i, j = owner[keep], i[keep], j[keep]
        gap = _gap_to_box(p[0, owner], p[1, owner], j * cell, (j + 1) * cell, i * cell, (i + 1) * cell)
        top = np.flatnonzero((gap < best[owner]) & ((i != done_i[owner]) | (j != done_j[owner])))
        if top.size:
            _near_triangles_distance(p, best, owner[top], i[top], j[top], gap[top], h, cell)
        side = has_wall[i, j] & (gap < best[owner])
        _walls_distance(p, best, owner[side], i[side], j[side], walls, wall_faces, vertices, cell)
    return best


def _batches(points: IntArray, reach: FloatArray, ny: int, nx: int) -> list[IntArray]:
    """Split ``points`` so that no batch expands into more than about ``_MAX_PAIRS`` (point, cell) pairs."""
    side = np.minimum(2 * reach + 2, max(ny, nx))
    load = np.cumsum(side * side)
    if not load.size:
        return []
    return np.split(points, np.searchsorted(load, np.arange(_MAX_PAIRS, load[-1], _MAX_PAIRS)))


def _has_wall(walls: tuple[IntArray, IntArray]) -> BoolArray:
    """(ny − 1, nx − 1): cells with a wall on any side."""
    rows, cols = walls
    out: BoolArray = (rows[:-1] >= 0) | (rows[1:] >= 0) | (cols[:, :-1] >= 0) | (cols[:, 1:] >= 0)
    return out


def _cells_in_reach(fx: FloatArray, fy: FloatArray, reach: FloatArray, ny: int, nx: int) -> tuple[IntArray, ...]:
    """Every grid cell meeting the square of half-side ``reach`` (cells) round each point.

    Returns ``owner`` (index into the points), ``i``, ``j`` (cell row and column), one per pair.
    """
    i0 = np.clip(np.floor(fy - reach), 0, ny - 2).astype(np.int64)
    i1 = np.clip(np.floor(fy + reach), 0, ny - 2).astype(np.int64)
    j0 = np.clip(np.floor(fx - reach), 0, nx - 2).astype(np.int64)
    j1 = np.clip(np.floor(fx + reach), 0, nx - 2).astype(np.int64)
    rows, cols = i1 - i0 + 1, j1 - j0 + 1
    count = rows * cols
    owner = np.repeat(np.arange(fx.size), count)
    k = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    di, dj = np.divmod(k, cols[owner])
    return owner, i0[owner] + di, j0[owner] + dj


def _gap_to_box(x: FloatArray, y: FloatArray, x0: _Floats, x1: _Floats, y0: _Floats, y1: _Floats) -> FloatArray:
    """Horizontal distance from (x, y) to the axis-aligned box [x0, x1] × [y0, y1] (a segment when flat)."""
    gap_x = np.maximum(np.maximum(x0 - x, x - x1), 0.0)
    gap_y = np.maximum(np.maximum(y0 - y, y - y1), 0.0)
    out: FloatArray = np.hypot(gap_x, gap_y)
    return out


def _wall_index(grid: MaskedGrid, vertices: FloatArray, first: IntArray) -> tuple[IntArray, IntArray]:
    """Index the walls by cell edge: (ny, nx − 1) row-line and (ny − 1, nx) column-line tables.

    ``first`` holds each outline edge's first wall triangle (a, a_low, b), a and b on top; entries
    are outline-edge numbers (rows of ``first``), −1 where no wall stands.
    """
    ny, nx = grid.heights.shape
    n_edges = first.shape[0]
    a = np.rint(vertices[first[:, 0], :2] / grid.cell).astype(np.int64)
    b = np.rint(vertices[first[:, 2], :2] / grid.cell).astype(np.int64)
    along_row = a[:, 1] == b[:, 1]
    rows = np.full((ny, nx - 1), -1, dtype=np.int64)
    cols = np.full((ny - 1, nx), -1, dtype=np.int64)
    k = np.arange(n_edges)
    rows[a[along_row, 1], np.minimum(a[along_row, 0], b[along_row, 0])] = k[along_row]
    cols[np.minimum(a[~along_row, 1], b[~along_row, 1]), a[~along_row, 0]] = k[~along_row]
    return rows, cols


def _walls_distance(
    p: FloatArray,
    best: FloatArray,
    owner: IntArray,
    i: IntArray,
    j: IntArray,
    walls: tuple[IntArray, IntArray],
    wall_faces: tuple[IntArray, IntArray],
    vertices: FloatArray,
    cell: float,
) -> None:
    """Lower ``best`` (in place) by the walls on the sides of kept cells (i, j) horizontally nearer than it.

    ``owner`` indexes the points ``p`` (3, n) paired with each cell; ``wall_faces`` are each
    outline edge's two wall triangles (vertex indices), numbered as in ``walls``.
    """
    rows, cols = walls
    x0, x1, y0, y1 = j * cell, (j + 1) * cell, i * cell, (i + 1) * cell
    px, py, bound = p[0, owner], p[1, owner], best[owner]
    who, edge = [], []
    for side, gap in (
        (rows[i, j], _gap_to_box(px, py, x0, x1, y0, y0)),  # south side
        (rows[i + 1, j], _gap_to_box(px, py, x0, x1, y1, y1)),  # north side
        (cols[i, j], _gap_to_box(px, py, x0, x0, y0, y1)),  # west side
        (cols[i, j + 1], _gap_to_box(px, py, x1, x1, y0, y1)),  # east side
    ):
        near = (side >= 0) & (gap < bound)
        who.append(owner[near])
        edge.append(side[near])
    at, k = np.concatenate(who), np.concatenate(edge)
    if not at.size:
        return
    q = p[:, at]
    d = np.minimum(_faces_distance(q, vertices, wall_faces[0][k]), _faces_distance(q, vertices, wall_faces[1][k]))
    np.minimum.at(best, at, d)


def _near_triangles_distance(
    p: FloatArray, best: FloatArray, at: IntArray, i: IntArray, j: IntArray, gap: FloatArray, h: FloatArray, cell: float
) -> None:
    """Lower ``best`` (in place) by the top triangles of cells (i, j) that could be nearer than it.

    ``at`` indexes the points ``p`` (3, n) paired with each cell, ``gap`` is the point's
    horizontal distance to the cell.  A triangle lies in its cell on one side of the diagonal, so
    its horizontal distance is at least the larger of ``gap`` and the distance to that side; one
    farther than the bound (by a margin far above rounding) cannot lower it and is not measured.
    """
    u, w = p[0, at] / cell - j, p[1, at] / cell - i  # in cells, from the cell's corner
    across = (w - u) * (cell / np.sqrt(2.0))  # > 0: on the second triangle's side of the diagonal
    bound = best[at] + 1e-9 * cell
    first = np.flatnonzero(np.maximum(gap, across) < bound)  # (v00, v01, v11): u ≥ w
    second = np.flatnonzero(np.maximum(gap, -across) < bound)  # (v00, v11, v10): u ≤ w
    pair, is_first = np.concatenate([first, second]), np.arange(first.size + second.size) < first.size
    d = _cell_triangle_distance(p[:, at[pair]], i[pair], j[pair], is_first, h, cell)
    np.minimum.at(best, at[pair], d)


def _cell_distance(p: FloatArray, i: IntArray, j: IntArray, h: FloatArray, cell: float) -> FloatArray:
    """Distance from each point (3, q) to the two top triangles of grid cell (i, j) (as heightfield_layout)."""
    both = np.concatenate([np.ones(i.size, dtype=bool), np.zeros(i.size, dtype=bool)])
    d = _cell_triangle_distance(np.concatenate([p, p], axis=1), np.r_[i, i], np.r_[j, j], both, h, cell)
    out: FloatArray = np.minimum(d[: i.size], d[i.size :])
    return out


def _cell_triangle_distance(
    p: FloatArray, i: IntArray, j: IntArray, first: BoolArray, h: FloatArray, cell: float
) -> FloatArray:
    """Distance from each point (3, q) to one top triangle of cell (i, j).

    The triangle is (v00, v01, v11) where ``first``, else (v00, v11, v10), as heightfield_layout.
    """
    bi, cj = i + ~first, j + first  # b = v01 or v11, c = v11 or v10
    a = np.stack([j * cell, i * cell, h[i, j]])
    b = np.stack([(j + 1) * cell, bi * cell, h[bi, j + 1]])
    c = np.stack([cj * cell, (i + 1) * cell, h[i + 1, cj]])
    return _distance_soa(p, a, b, c)


def _faces_distance(p: FloatArray, vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Distance from each point (3, q) to its own mesh face (q, 3) of ``vertices`` (n, 3)."""
    corners = vertices.T
    a, b, c = (np.ascontiguousarray(corners[:, faces[:, k]]) for k in range(3))
    return _distance_soa(p, a, b, c)


def _bisect_to_radius(tri: FloatArray) -> tuple[FloatArray, IntArray]:
    """Cut triangles at their longest edge until each piece is no wider than the median triangle.

    Returns the pieces (q, 3, 3) and each piece's parent triangle index (q,).  Large triangles
    (a solid's base fan and walls) would otherwise force a large culling radius on every point.
    """
    parent = np.arange(tri.shape[0])
    edge = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)  # edge j: corner j → j+1
    limit = max(float(np.median(edge.max(axis=1))), 1e-12)
    done_tri, done_parent = [], []
    while tri.shape[0]:
        edge = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)
        longest = edge.argmax(axis=1)
        big = edge[np.arange(tri.shape[0]), longest] > limit
        done_tri.append(tri[~big])
        done_parent.append(parent[~big])
        tri, parent, longest = tri[big], parent[big], longest[big]
        if not tri.shape[0]:
            break
        rows = np.arange(tri.shape[0])
        a = tri[rows, longest]
        b = tri[rows, (longest + 1) % 3]
        c = tri[rows, (longest + 2) % 3]
        mid = (a + b) / 2
        tri = np.concatenate([np.stack([a, mid, c], axis=1), np.stack([mid, b, c], axis=1)])
        parent = np.concatenate([parent, parent])
    return np.concatenate(done_tri), np.concatenate(done_parent)


def point_triangle_distance(p: FloatArray, tri: FloatArray) -> FloatArray:
    """Distance from each point to its own triangle, exactly (closest point by Voronoi region).

    Parameters
    ----------
    p : (q, 3) float64
    tri : (q, 3, 3) float64
        Corners a, b, c of the triangle paired with each point.

    Returns
    -------
    distance : (q,) float64
    """
    corners = np.ascontiguousarray(np.moveaxis(np.asarray(tri, dtype=np.float64), 0, -1))  # (corner, coord, q)
    return _distance_soa(np.ascontiguousarray(np.asarray(p, dtype=np.float64).T), *corners)


def _distance_soa(p: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """:func:`point_triangle_distance` of points and corners given as (3, q) coordinate rows.

    Each row should be contiguous.  Worked in slices of ``_CHUNK`` columns: the ~60 temporaries
    of a slice stay in cache (twice as fast as whole arrays, three times as fast as (q, 3) rows).
    """
    out = np.empty(p.shape[1])
    for s in range(0, p.shape[1], _CHUNK):
        part = slice(s, s + _CHUNK)
        out[part] = _chunk_distance(p[:, part], a[:, part], b[:, part], c[:, part])
    return out


def _chunk_distance(p: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    # Ericson's closest point on a triangle (Real-Time Collision Detection, 5.1.5), one row per
    # coordinate: d1..d6 are ab·ap, ac·ap, ab·bp, ac·bp, ab·cp, ac·cp, the last four from the
    # first two and the triangle's own products (bp = ap − ab, cp = ap − ac).
    ab, ac, ap = b - a, c - a, p - a
    d1 = ab[0] * ap[0] + ab[1] * ap[1] + ab[2] * ap[2]
    d2 = ac[0] * ap[0] + ac[1] * ap[1] + ac[2] * ap[2]
    ab_ab = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    ab_ac = ab[0] * ac[0] + ab[1] * ac[1] + ab[2] * ac[2]
    ac_ac = ac[0] * ac[0] + ac[1] * ac[1] + ac[2] * ac[2]
    d3, d4 = d1 - ab_ab, d2 - ab_ac
    d5, d6 = d1 - ab_ac, d2 - ac_ac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        # The closest point is a + v·ab + w·ac: interior first, then Ericson's region tests in
        # reverse order, so the first that holds wins (each region sets (v, w) on its own rows).
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        e43, e56 = d4 - d3, d5 - d6
        r = np.flatnonzero((va <= 0) & (e43 >= 0) & (e56 >= 0))  # edge bc
        t = e43[r] / (e43[r] + e56[r])
        v[r], w[r] = 1.0 - t, t
        r = np.flatnonzero((vb <= 0) & (d2 >= 0) & (d6 <= 0))  # edge ac
        v[r], w[r] = 0.0, d2[r] / (d2[r] - d6[r])
        r = np.flatnonzero((d6 >= 0) & (d5 <= d6))  # corner c
        v[r], w[r] = 0.0, 1.0
        r = np.flatnonzero((vc <= 0) & (d1 >= 0) & (d3 <= 0))  # edge ab
        v[r], w[r] = d1[r] / (d1[r] - d3[r]), 0.0
    r = np.flatnonzero((d3 >= 0) & (d4 <= d3))  # corner b
    v[r], w[r] = 1.0, 0.0
    r = np.flatnonzero((d1 <= 0) & (d2 <= 0))  # corner a
    v[r], w[r] = 0.0, 0.0
    closest = a + ab * v + ac * w
    # Degenerate (zero-area) triangles: their edges are segments, so the nearest edge point.
    n0 = ab[1] * ac[2] - ab[2] * ac[1]
    n1 = ab[2] * ac[0] - ab[0] * ac[2]
    n2 = ab[0] * ac[1] - ab[1] * ac[0]
    scale = np.maximum(ab_ab, ac_ac)
    degenerate = (n0 * n0 + n1 * n1 + n2 * n2 <= 1e-24 * scale * scale) | ~np.isfinite(closest).all(axis=0)
    if degenerate.any():
        tri = np.stack([a, b, c])[:, :, degenerate].transpose(2, 0, 1)
        closest[:, degenerate] = _nearest_on_edges(p[:, degenerate].T, tri).T
    gap = p - closest
    out: FloatArray = np.sqrt(gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2])
    return out


def _nearest_on_edges(p: FloatArray, tri: FloatArray) -> FloatArray:
    best = np.full(p.shape, np.nan)
    best_d = np.full(p.shape[0], np.inf)
    for j in range(3):
        s, e = tri[:, j], tri[:, (j + 1) % 3]
        se = e - s
        length2 = np.einsum("ij,ij->i", se, se)
        t = np.clip(np.einsum("ij,ij->i", p - s, se) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
        q = s + se * t[:, None]
        d = np.linalg.norm(p - q, axis=1)
        better = d < best_d
        best[better], best_d[better] = q[better], d[better]
    return best
