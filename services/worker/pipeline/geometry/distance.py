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
  :func:`~services.worker.pipeline.geometry.heightfield.masked_grid`): the nearest top vertex
  bounds the distance, the kept cells are searched in rings as above, and only the points the
  base under the footprint is at |z|, and each point meets only the walls whose outline edge
  is within its bound (+ half a cell) horizontally, measured exactly; a wall's bottom edge is
  the base's outline, so that covers the base outside the footprint.
* Any other mesh: every triangle is cut (longest-edge bisection) into pieces whose centroid lies
  within ``r`` of all their points, and a k-d tree holds the pieces' centroids.  A piece whose
  centroid is at distance ≥ ``D`` from a point is at distance ≥ ``D − r`` from it; with ``d`` the
  exact distance to the parent triangles of the ``k`` nearest pieces, ``d ≤ D_k − r`` proves no
  unvisited piece is nearer, else the point retries with more pieces.  A piece's parent is never
  farther than the piece, so the minimum over parents is the minimum over the mesh.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from services.worker.pipeline.checks import check_shape
from services.worker.pipeline.geometry.heightfield import HeightGrid, MaskedGrid, heightfield_grid, masked_grid
from services.worker.pipeline.types import FloatArray, IntArray

__all__ = ["point_mesh_distance", "point_triangle_distance"]

#: Nearest pieces tried per point before the bound is checked: enough that on a regular grid
#: the bound holds for nearly every point, few enough to keep the exact solve cheap.
_K = 16


def point_mesh_distance(points: FloatArray, vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Distance from each point to the nearest point of a triangle mesh.

    Parameters
    ----------
    points : (p, 3) float64
    vertices : (n, 3) float64, same unit as ``points``
    faces : (m, 3) int64, m ≥ 1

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
    best = np.minimum(best, _cell_distance(points, ci, cj, h, cell))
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
                    best[sel] = np.minimum(best[sel], _cell_distance(points[sel], i[near], j[near], h, cell))
    return best


def _masked_grid_distance(points: FloatArray, grid: MaskedGrid, vertices: FloatArray, faces: IntArray) -> FloatArray:
    """Exact distance from points to a masked height-grid solid (top over kept cells, walls, base)."""
    layout, cell, h, kept = grid.layout, grid.cell, grid.heights, grid.cells
    n_top = layout.top_nodes.size
    # Any vertex is on the mesh: the nearest top vertex bounds the distance (and the ring search).
    best, _ = cKDTree(vertices[:n_top]).query(points)
    best = np.asarray(best, dtype=np.float64)
    ny, nx = h.shape
    ci = np.clip(np.floor(points[:, 1] / cell), 0, ny - 2).astype(np.int64)
    cj = np.clip(np.floor(points[:, 0] / cell), 0, nx - 2).astype(np.int64)
    todo = np.arange(points.shape[0])
    for ring in range(0, max(ny, nx)):
        # Every cell of this ring is at least (ring − 1) cells away horizontally.
        todo = todo[best[todo] > max(ring - 1, 0) * cell]
        if not todo.size:
            break
        for di in range(-ring, ring + 1):
            for dj in range(-ring, ring + 1):
                if max(abs(di), abs(dj)) != ring:
                    continue
                i, j = ci[todo] + di, cj[todo] + dj
                p = points[todo]
                inside = (i >= 0) & (i <= ny - 2) & (j >= 0) & (j <= nx - 2)
                inside[inside] = kept[i[inside], j[inside]]
                gap_x = np.maximum(np.maximum(j * cell - p[:, 0], p[:, 0] - (j + 1) * cell), 0.0)
                gap_y = np.maximum(np.maximum(i * cell - p[:, 1], p[:, 1] - (i + 1) * cell), 0.0)
                near = inside & (np.hypot(gap_x, gap_y) < best[todo])
                if near.any():
                    sel = todo[near]
                    best[sel] = np.minimum(best[sel], _cell_distance(points[sel], i[near], j[near], h, cell))
    # The base, over the kept cells, at |z| below a point inside the footprint; its outline (the
    # walls' bottom edges) is measured with the walls.
    px, py = points[:, 0], points[:, 1]
    over = (px >= 0) & (py >= 0) & (px <= (nx - 1) * cell) & (py <= (ny - 1) * cell)
    over[over] = kept[ci[over], cj[over]]
    best = np.where(over, np.minimum(best, np.abs(points[:, 2])), best)
    # Walls (their bottom edges bound the base outside the footprint): a wall stands on one outline
    # edge, every point of which is within half a cell of the edge's midpoint, so only walls whose
    # midpoint is within bound + half a cell horizontally are measured, exactly, per point.
    n_edges = layout.bottom_nodes.size
    start = layout.n_top_faces
    first, second = faces[start : start + n_edges], faces[start + n_edges : start + 2 * n_edges]
    mid = (vertices[first[:, 0], :2] + vertices[first[:, 2], :2]) / 2  # (a, a_low, b): a and b on top
    # First the points with any outline node within bound + half a cell (most points have none).
    node, _ = cKDTree(vertices[first[:, 0], :2]).query(points[:, :2])
    close = np.flatnonzero(np.asarray(node) - cell / 2 < best)
    lists = cKDTree(mid).query_ball_point(points[close, :2], r=best[close] + cell / 2)
    counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    if counts.sum():
        owner = np.repeat(close, counts)
        edge = np.fromiter((e for x in lists for e in x), dtype=np.int64, count=int(counts.sum()))
        p = points[owner]
        d = np.minimum(
            point_triangle_distance(p, vertices[first[edge]]), point_triangle_distance(p, vertices[second[edge]])
        )
        np.minimum.at(best, owner, d)
    return best


def _cell_distance(points: FloatArray, i: IntArray, j: IntArray, h: FloatArray, cell: float) -> FloatArray:
    """Distance from each point to the two top triangles of grid cell (i, j) (as heightfield_layout)."""

    def node(di: int, dj: int) -> FloatArray:
        return np.column_stack([(j + dj) * cell, (i + di) * cell, h[i + di, j + dj]])

    v00, v01, v10, v11 = node(0, 0), node(0, 1), node(1, 0), node(1, 1)
    first = point_triangle_distance(points, np.stack([v00, v01, v11], axis=1))
    second = point_triangle_distance(points, np.stack([v00, v11, v10], axis=1))
    out: FloatArray = np.minimum(first, second)
    return out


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
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    # Ericson's d3..d6 (ab·bp, ac·bp, ab·cp, ac·cp) from d1, d2 and the triangle's own products:
    # bp = ap − ab and cp = ap − ac, so no per-point corner differences are formed.
    ab_ab = np.einsum("ij,ij->i", ab, ab)
    ab_ac = np.einsum("ij,ij->i", ab, ac)
    ac_ac = np.einsum("ij,ij->i", ac, ac)
    d3, d4 = d1 - ab_ab, d2 - ab_ac
    d5, d6 = d1 - ab_ac, d2 - ac_ac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        # The closest point is a + v·ab + w·ac: interior first, then Ericson's region tests in
        # reverse order, so the first that holds wins (scalar (v, w) per region, one point at the end).
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        region = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)  # edge bc
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        v, w = np.where(region, 1.0 - t, v), np.where(region, t, w)
        region = (vb <= 0) & (d2 >= 0) & (d6 <= 0)  # edge ac
        t = d2 / (d2 - d6)
        v, w = np.where(region, 0.0, v), np.where(region, t, w)
        region = (d6 >= 0) & (d5 <= d6)  # corner c
        v, w = np.where(region, 0.0, v), np.where(region, 1.0, w)
        region = (vc <= 0) & (d1 >= 0) & (d3 <= 0)  # edge ab
        t = d1 / (d1 - d3)
        v, w = np.where(region, t, v), np.where(region, 0.0, w)
    region = (d3 >= 0) & (d4 <= d3)  # corner b
    v, w = np.where(region, 1.0, v), np.where(region, 0.0, w)
    region = (d1 <= 0) & (d2 <= 0)  # corner a
    v, w = np.where(region, 0.0, v), np.where(region, 0.0, w)
    closest = a + ab * v[:, None] + ac * w[:, None]
    # Degenerate (zero-area) triangles: their edges are segments, so the nearest edge point.
    normal = np.cross(ab, ac)
    scale = np.maximum(ab_ab, ac_ac)
    degenerate = (np.einsum("ij,ij->i", normal, normal) <= 1e-24 * scale * scale) | ~np.isfinite(closest).all(axis=1)
    if degenerate.any():
        closest[degenerate] = _nearest_on_edges(p[degenerate], tri[degenerate])
    out: FloatArray = np.linalg.norm(p - closest, axis=1)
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
