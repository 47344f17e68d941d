"""Strike-following fill for ``terrain``: continue a scarp or a ridge straight across a hole.

A thin plate (the trend) bends a step that crosses a hole into an overshooting ramp, and an
isotropic harmonic fill averages it away.  Linear relief — a scarp, a ridge crest, a ripple
train — is constant along its strike, so it is continued by diffusing along the strike only:
the energy ``Σ ∇fᵀ D ∇f`` with ``D = e_s e_sᵀ + (μ₂/μ₁) e_g e_gᵀ``, where ``μ₁ ≥ μ₂`` and
``e_g``, ``e_s`` are the eigenvalues and eigenvectors of the observed gradient's structure
tensor on the region's rim.  ``μ₂/μ₁`` is measured: 1 for isotropic relief (a crater, rocks:
the fill is harmonic), near 0 for a straight scarp (the fill follows its strike).

``D`` is realised on the 8-neighbour grid as non-negative edge weights (axes and diagonals),
so the system stays a graph Laplacian (symmetric, diagonally dominant): a strike between two
lattice directions is followed by their mixture.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from services.worker.pipeline.geometry.linsolve import solve_spd
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray

__all__ = ["anisotropic_fill", "strike_weights"]

#: Grid steps of the four edge directions (rows, columns): down, right, down-right, down-left.
_DIRECTIONS = ((1, 0), (0, 1), (1, 1), (1, -1))
#: Relative weight kept on the axis edges so that every unknown cell stays connected to the data
#: (a pure diagonal strike would otherwise split the grid into two decoupled sub-lattices); at
#: 1e-6 it changes no fill measurably.
_CONNECT = 1e-6


def strike_weights(values: FloatArray, observed: BoolArray, rim_owner: IntArray, count: int) -> FloatArray:
    """Edge weights of each region's strike-following diffusion tensor, from its rim's gradients.

    Parameters
    ----------
    values : (R, C) float64
        Observed values (others ignored).
    observed : (R, C) bool
    rim_owner : (R, C) int64
        Region label ``1..count`` of the rim cells whose gradients describe that region; 0 elsewhere.
    count : int
        Number of regions.

    Returns
    -------
    weights : (count + 1, 4) float64
        Per label, the weights of the down, right, down-right and down-left edges
        (``D_rr − |D_rc|``, ``D_cc − |D_rc|``, ``2·max(D_rc, 0)``, ``2·max(−D_rc, 0)``, axis ones
        clipped at 0); label 0 and a region without rim gradients get the isotropic ``(1, 1, 0, 0)``.
    """
    g_r = np.full(values.shape, np.nan)
    g_c = np.full(values.shape, np.nan)
    g_r[1:-1] = np.where(observed[2:] & observed[:-2], 0.5 * (values[2:] - values[:-2]), np.nan)
    g_c[:, 1:-1] = np.where(observed[:, 2:] & observed[:, :-2], 0.5 * (values[:, 2:] - values[:, :-2]), np.nan)
    ok = np.isfinite(g_r) & np.isfinite(g_c) & (rim_owner > 0)
    label = rim_owner[ok]
    j_rr = np.bincount(label, weights=g_r[ok] ** 2, minlength=count + 1)
    j_cc = np.bincount(label, weights=g_c[ok] ** 2, minlength=count + 1)
    j_rc = np.bincount(label, weights=g_r[ok] * g_c[ok], minlength=count + 1)
    weights = np.tile(np.array([1.0, 1.0, 0.0, 0.0]), (count + 1, 1))
    for k in range(1, count + 1):
        mu, vec = np.linalg.eigh(np.array([[j_rr[k], j_rc[k]], [j_rc[k], j_cc[k]]]))  # ascending
        if not mu[1] > 0:
            continue
        strike, gradient = vec[:, 0], vec[:, 1]
        tensor = np.outer(strike, strike) + (max(mu[0], 0.0) / mu[1]) * np.outer(gradient, gradient)
        d_rr, d_cc, d_rc = tensor[0, 0], tensor[1, 1], tensor[0, 1]
        weights[k] = (max(d_rr - abs(d_rc), 0.0), max(d_cc - abs(d_rc), 0.0), 2 * max(d_rc, 0.0), 2 * max(-d_rc, 0.0))
    return weights


def anisotropic_fill(
    values: FloatArray, observed: BoolArray, region: BoolArray, owner: IntArray, weights: FloatArray
) -> FloatArray:
    """Minimise ``Σ ∇fᵀ D ∇f`` on ``region`` (observed cells held fixed), ``D`` per region.

    Parameters
    ----------
    values, observed, region : (R, C) float64, bool, bool
        Boundary values, fixed cells and unknown cells, as every fill of :mod:`.fills` takes them.
    owner : (R, C) int64
        Region label of every cell (the nearest region's for cells outside one): an edge takes
        the weights of the higher label of its two cells.
    weights : (count + 1, 4) float64
        From :func:`strike_weights`.

    Returns
    -------
    filled : (R, C) float64
        ``values`` on observed cells, the solution on ``region``, NaN elsewhere.
    """
    rows, cols = observed.shape
    active = observed | region
    flat = np.arange(rows * cols).reshape(rows, cols)
    heads, tails, edge_weights = [], [], []
    for column, (dr, dc) in enumerate(_DIRECTIONS):
        a = (slice(0, rows - dr), slice(max(0, -dc), cols - max(0, dc)))
        b = (slice(dr, rows), slice(max(0, dc), cols - max(0, -dc)))
        ok = active[a] & active[b]
        # A diagonal edge is √2 long: its difference quotient squared carries half the weight.
        scale = 0.5 if dr and dc else 1.0
        weight = weights[np.maximum(owner[a], owner[b]), column] * scale + (_CONNECT if column < 2 else 0.0)
        heads.append(flat[a][ok])
        tails.append(flat[b][ok])
        edge_weights.append(weight[ok])
    head, tail, weight = np.concatenate(heads), np.concatenate(tails), np.concatenate(edge_weights)
    n = rows * cols
    adjacency = sparse.coo_matrix((np.r_[weight, weight], (np.r_[head, tail], np.r_[tail, head])), shape=(n, n)).tocsr()
    laplacian = (sparse.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()
    unknown = np.flatnonzero(region.ravel())
    known = np.flatnonzero(observed.ravel())
    out = np.full(n, np.nan)
    out[known] = values.ravel()[known]
    if unknown.size:
        rhs = -(laplacian[unknown][:, known] @ out[known])
        out[unknown] = solve_spd(laplacian[unknown][:, unknown], rhs)
    return out.reshape(values.shape)
