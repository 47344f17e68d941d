"""The residual fills behind ``terrain`` (see :mod:`.terrain` for the design and why).

This module owns how unknown inverse-depth residual is filled: the trend (a tension spline
solved sparsely, every observed cell fixed), the conservative slope-free fill, their blend with
distance to the data by the observed slope correlation length ``λ``, and the per-hole choice
between the trend and the strike-following fill by held-out rim error.

Every fill here (and :func:`~.anisotropic.anisotropic_fill`) solves one boundary-value problem
on the grid: it takes *values* ((R, C) float64, read on observed cells only), ``observed``
((R, C) bool, held fixed) and ``region`` ((R, C) bool, the unknown cells solved for), and
returns the values on observed cells, its solution on ``region`` and NaN elsewhere.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage, sparse

from services.worker.pipeline.completion.anisotropic import anisotropic_fill, strike_weights
from services.worker.pipeline.geometry.linsolve import solve_spd
from services.worker.pipeline.types import BoolArray, FloatArray, IntArray

__all__ = ["DistanceTransform", "blend_fills", "gradient_correlation_length", "inpaint_residual", "within_relief"]

#: ``scipy.ndimage.distance_transform_edt(~observed, return_indices=True)``: each cell's distance
#: (cells, (R, C) float64) to the nearest observed cell and that cell's (row, column) indices
#: (2, R, C); the fills and the fill region all read it, so it is computed once per depth map.
DistanceTransform = tuple[FloatArray, IntArray]


def distance_to_observed(observed: BoolArray) -> DistanceTransform:
    """Return the :data:`DistanceTransform` of ``~observed`` ((R, C) bool)."""
    distance, nearest = ndimage.distance_transform_edt(~observed, return_indices=True)
    return distance, nearest


def grid_laplacian(active: BoolArray, rows: BoolArray | None = None) -> sparse.csr_matrix:
    """Graph Laplacian of the 4-neighbour grid restricted to ``active`` cells.

    Parameters
    ----------
    active : (R, C) bool
    rows : (R, C) bool, optional
        Cells whose rows are wanted (a solve reads only the rows of its unknowns and their
        neighbours); the others are left empty.  All cells when omitted.

    Returns
    -------
    laplacian : (R·C, R·C) sparse float64, canonical CSR
        ``degree − adjacency`` (natural, Neumann-like boundaries at inactive cells and the
        image border); rows of inactive cells are empty.
    """
    height, width = active.shape
    n = height * width
    # Built straight in CSR order: each cell's entries are north (−C), west (−1), itself,
    # east (+1), south (+C); a neighbour enters when both cells are active, the diagonal (the
    # degree) when it is > 0.
    grid = np.zeros((height, width, 5), dtype=bool)
    grid[1:, :, 0] = active[1:, :] & active[:-1, :]
    grid[:, 1:, 1] = active[:, 1:] & active[:, :-1]
    grid[:, :-1, 3] = grid[:, 1:, 1]
    grid[:-1, :, 4] = grid[1:, :, 0]
    cells = np.arange(n, dtype=np.int32) if rows is None else np.flatnonzero(rows.ravel()).astype(np.int32)
    link = grid.reshape(n, 5)[cells]
    degree = link.sum(axis=1)
    link[:, 2] = degree > 0
    columns = cells[:, None] + np.array([-width, -1, 0, 1, width], dtype=np.int32)
    values = np.full(link.shape, -1.0)
    values[:, 2] = degree
    indptr = np.zeros(n + 1, dtype=np.int32)
    indptr[cells + 1] = degree + link[:, 2]
    np.cumsum(indptr, out=indptr)
    return sparse.csr_matrix((values[link], columns[link], indptr), shape=(n, n))


def _with_neighbours(cells: BoolArray) -> BoolArray:
    """``cells`` and their 4-neighbours."""
    out = cells.copy()
    out[1:] |= cells[:-1]
    out[:-1] |= cells[1:]
    out[:, 1:] |= cells[:, :-1]
    out[:, :-1] |= cells[:, 1:]
    return out


def inpaint_residual(residual: FloatArray, observed: BoolArray, region: BoolArray, tension_cells: float) -> FloatArray:
    """Solve ``(L² + L/ℓ²) r = 0`` on ``region`` with observed cells as boundary values.

    Parameters
    ----------
    residual, observed, region : (R, C) float64, bool, bool
        The fills' boundary values, fixed cells and unknown cells (see the module docstring).
    tension_cells : float
        ℓ, grid cells: below it the fill bends like a thin plate, beyond it it relaxes flat.

    Returns
    -------
    filled : (R, C) float64
        ``residual`` on observed cells, the solution on ``region``, NaN elsewhere.
    """
    unknown = np.flatnonzero(region.ravel())
    known = np.flatnonzero(observed.ravel())
    out = np.full(residual.size, np.nan)
    out[known] = residual.ravel()[known]
    if unknown.size:
        # Only the unknowns' rows of L² + L/ℓ² are solved with, and they read L's rows of the
        # unknowns and their neighbours: those alone are built and multiplied.
        lap = grid_laplacian(observed | region, rows=_with_neighbours(region))
        head = lap[unknown]
        system = (head @ lap + head / tension_cells**2).tocsr()
        rhs = -(system[:, known] @ out[known])
        out[unknown] = solve_spd(system[:, unknown], rhs)
    return out.reshape(residual.shape)


def gradient_correlation_length(residual: FloatArray, observed: BoolArray, max_cells: float) -> float:
    """Distance over which the observed slope stays predictable: the gradient's correlation length.

    The residual's forward-difference gradient ``g`` is taken on observed cells; along each
    grid axis ``e`` its autocorrelation ``ρ_e(k) = Σ g(p)·g(p + k e) / Σ |g|²`` (over pairs both
    observed) is evaluated at doubling lags ``k = 1, 2, 4, …`` and ``λ_e`` is the lag where it
    falls to ``e^{-1/2}`` (a Gaussian correlation ``exp(−k²/2λ²)``, interpolated in
    ``(k², ln ρ)``).  The shorter axis wins: a scarp or a ridge crest running along one axis
    keeps its slope correlated along it, but a fill extrapolating across it must not trust the
    slope farther than it stays correlated across.

    Parameters
    ----------
    residual : (R, C) float64
        Values on observed cells (others ignored).
    observed : (R, C) bool
    max_cells : float
        Returned when the gradient stays correlated at every lag up to it (or there is no
        slope at all, e.g. a plane: then the trend and the conservative fill agree anyway).

    Returns
    -------
    length : float, grid cells
        In ``(0, max_cells]``.
    """
    r = np.where(observed, residual, 0.0)
    gx = np.where(observed[:, 1:] & observed[:, :-1], r[:, 1:] - r[:, :-1], np.nan)[:-1, :]
    gy = np.where(observed[1:, :] & observed[:-1, :], r[1:, :] - r[:-1, :], np.nan)[:, :-1]
    ok = np.isfinite(gx) & np.isfinite(gy)
    gx, gy = np.where(ok, gx, 0.0), np.where(ok, gy, 0.0)
    if not float((gx**2 + gy**2).sum()) > 0:
        return float(max_cells)
    threshold = np.exp(-0.5)
    lengths = []
    for axis in (0, 1):
        length = float(max_cells)
        prev_lag, prev_rho = 0.0, 1.0
        lag = 1
        while lag <= min(max_cells, ok.shape[axis] - 1):
            head = [slice(None), slice(None)]
            tail = [slice(None), slice(None)]
            head[axis], tail[axis] = slice(None, -lag), slice(lag, None)
            a, b = tuple(head), tuple(tail)
            both = ok[a] & ok[b]
            num = float((gx[a] * gx[b] + gy[a] * gy[b])[both].sum())
            den = 0.5 * float(((gx[a] ** 2 + gy[a] ** 2) + (gx[b] ** 2 + gy[b] ** 2))[both].sum())
            rho = num / den if den > 0 else 0.0
            if rho < threshold:
                if rho <= 0.0:
                    length = prev_lag + (prev_rho - threshold) / (prev_rho - rho) * (lag - prev_lag)
                else:
                    # A Gaussian is linear in (k², ln ρ): interpolate there between the two lags.
                    k0, k1, l0, l1 = prev_lag**2, float(lag) ** 2, np.log(prev_rho), np.log(rho)
                    length = float(np.sqrt(k0 + (l0 + 0.5) / (l0 - l1) * (k1 - k0)))
                break
            prev_lag, prev_rho = float(lag), rho
            lag *= 2
        lengths.append(min(length, float(max_cells)))
    return float(max(min(lengths), 1.0))


def within_relief(residual: FloatArray, observed_residual: FloatArray, observed: BoolArray) -> FloatArray:
    """Clip a filled residual to the range the observed residual spans (its 1st to 99th percentile).

    Parameters
    ----------
    residual : (R, C) float64, 1/metres
        Fill minus the plane.
    observed_residual : (R, C) float64, 1/metres
        Data minus the plane (read on ``observed`` cells only).
    observed : (R, C) bool

    Returns
    -------
    clipped : (R, C) float64
        ``residual`` within the observed relief's range; unchanged where nothing is observed.
    """
    if not observed.any():
        return residual
    low, high = np.percentile(observed_residual[observed], [1.0, 99.0])
    return np.clip(residual, low, high)


def conservative_fill(
    w: FloatArray,
    observed: BoolArray,
    region: BoolArray,
    length_cells: float,
    *,
    transform: DistanceTransform | None = None,
) -> FloatArray:
    """Continue the data without carrying any slope: the nearest observed value, smoothed.

    Minimises ``Σ |∇f|² + Σ (f − N)² / (λ·d)`` over ``region`` with observed cells held fixed,
    ``N`` the value of the nearest observed cell and ``d`` the distance to it.  ``N`` keeps what
    varies *along* the rim (a tilt along an edge band) and carries nothing *across* it (no
    overshoot).  What is carried a distance ``d`` through terrain that decorrelates every ``λ``
    is smoothed over ``sqrt(λ·d)`` (the spread of a ``d/λ``-step random walk of step ``λ``):
    seams where the nearest cell jumps vanish, ripples are not copied as streaks.

    Parameters
    ----------
    w, observed, region : (R, C) float64, bool, bool
        The fills' boundary values, fixed cells and unknown cells (see the module docstring).
    length_cells : float
        λ, grid cells.
    transform : DistanceTransform, optional
        Of ``observed``, when the caller has it.

    Returns
    -------
    filled : (R, C) float64
        ``w`` on observed cells, the solution on ``region``, NaN elsewhere.
    """
    distance, (ii, jj) = transform or distance_to_observed(observed)
    nearest = np.where(observed, w, 0.0)[ii, jj]
    lap = grid_laplacian(observed | region, rows=region)
    unknown = np.flatnonzero(region.ravel())
    known = np.flatnonzero(observed.ravel())
    out = np.full(w.size, np.nan)
    out[known] = w.ravel()[known]
    if unknown.size:
        screen = 1.0 / (max(length_cells, 1.0) * np.maximum(distance.ravel()[unknown], 1.0))
        head = lap[unknown]
        system = head[:, unknown] + sparse.diags(screen)
        rhs = screen * nearest.ravel()[unknown] - head[:, known] @ out[known]
        out[unknown] = solve_spd(system, rhs)
    return out.reshape(w.shape)


def interpolated_cells(
    observed: BoolArray, region: BoolArray, *, transform: DistanceTransform | None = None
) -> BoolArray:
    """Unknown cells held by data on the far side too: an interpolation, not an extrapolation.

    From each cell a ray is cast *away* from its nearest observed cell; the cell is
    interpolated when the ray meets an observed cell before it leaves the grid (a hole, a
    shadow strip between two observed sides), extrapolated when it runs out of the image (an
    edge band, the open end of a strip).

    Parameters
    ----------
    observed : (R, C) bool
    region : (R, C) bool
        Unknown cells to classify.
    transform : DistanceTransform, optional
        Of ``observed``, when the caller has it.

    Returns
    -------
    interpolated : (R, C) bool
        True on the interpolated cells of ``region``.
    """
    rows, cols = observed.shape
    _, (ii, jj) = transform or distance_to_observed(observed)
    rr, cc = np.nonzero(region)
    dr, dc = (rr - ii[rr, cc]).astype(np.float64), (cc - jj[rr, cc]).astype(np.float64)
    norm = np.hypot(dr, dc)
    norm[norm == 0] = 1.0
    dr, dc = dr / norm, dc / norm
    pr, pc = rr.astype(np.float64), cc.astype(np.float64)
    hit = np.zeros(rr.size, dtype=bool)
    alive = np.arange(rr.size)
    # A unit step from a cell inside lands at most two cells outside (rint rounds half to even),
    # so one lookup in the grid padded by 2 answers "observed" (1) or "outside" (2) at once, and
    # the live rays' state is kept compact rather than scattered back each step.
    state = np.full((rows + 4, cols + 4), 2, dtype=np.int8)
    state[2:-2, 2:-2] = observed
    flat_state, stride = state.ravel(), cols + 4
    for _ in range(int(np.ceil(np.hypot(rows, cols)))):
        if alive.size == 0:
            break
        pr += dr
        pc += dc
        seen = flat_state[(np.rint(pr).astype(np.int64) + 2) * stride + np.rint(pc).astype(np.int64) + 2]
        met = seen == 1
        hit[alive[met]] = True
        going = seen == 0
        if not going.all():
            alive, pr, pc, dr, dc = alive[going], pr[going], pc[going], dr[going], dc[going]
    out = np.zeros(observed.shape, dtype=bool)
    out[rr[hit], cc[hit]] = True
    return out


def blend_fills(
    w: FloatArray,
    plane: FloatArray,
    observed: BoolArray,
    region: BoolArray,
    tension_cells: float,
    *,
    plane_is_ground: bool = False,
    transform: DistanceTransform | None = None,
) -> tuple[FloatArray, FloatArray, float]:
    """Fill inverse depth: the trend where data hold it on both sides, the conservative fill far out.

    ``λ`` (the observed relief's slope correlation length, capped at ``tension_cells``) sets
    both how far the trend carries a slope (its tension length) and how fast an extrapolation
    falls back from it: the trend's weight is 1 on interpolated cells (see
    :func:`interpolated_cells`) and ``ρ = exp(−d²/2λ²)`` on extrapolated ones, smoothed over
    ``λ`` so the two kinds of cell meet without a seam; the conservative fill takes the rest.

    Parameters
    ----------
    w : (R, C) float64, 1/metres
        Inverse depth on observed cells (others ignored).
    plane : (R, C) float64, 1/metres
        The robust inverse-depth plane (the trend fill's prior).
    observed : (R, C) bool
    region : (R, C) bool
        Unknown cells to fill.
    tension_cells : float
        The cap on ``λ``: the thin plate's reach where the data give no shorter one.
    plane_is_ground : bool
        The plane is the ground seen obliquely: the conservative fill stays within the observed
        relief about it (see :func:`within_relief`) instead of holding the last range.
    transform : DistanceTransform, optional
        Of ``observed``, when the caller has it.

    Returns
    -------
    filled : (R, C) float64, 1/metres
        Observed values kept; ``weight·trend + (1 − weight)·conservative`` on ``region``; NaN
        elsewhere.
    rho : (R, C) float64
        ``exp(−d²/2λ²)``, the correlation with the nearest data (``d``, cells, to the nearest
        observed cell; 1 on observed cells): what the uncertainty grows with.
    length : float, grid cells
        λ.
    """
    length = gradient_correlation_length(w - plane, observed, tension_cells)
    trend = plane + inpaint_residual(w - plane, observed, region, length)
    transform = transform or distance_to_observed(observed)
    rho = np.exp(-0.5 * (transform[0] / length) ** 2)
    weight = np.where(interpolated_cells(observed, region, transform=transform), 1.0, rho)
    # Smoothed over λ among the unknown cells only (a normalised convolution), so interpolated
    # and extrapolated cells meet without a seam while the observed cells' weight of 1 does not
    # leak into an edge band: there the trend's weight stays ρ, its reach λ, not ~1.5 λ.
    inside = region.astype(np.float64)
    smoothed = ndimage.gaussian_filter(np.where(region, weight, 0.0), length, mode="nearest")
    support = ndimage.gaussian_filter(inside, length, mode="nearest")
    weight = np.where(region, np.maximum(smoothed / np.maximum(support, 1e-12), rho), 1.0)
    filled = trend
    if (region & (weight < 1.0 - 1e-9)).any():
        conservative = conservative_fill(w, observed, region, length, transform=transform)
        if plane_is_ground:
            # Held at one range beyond an oblique view's far edge, the fill would stand up as a
            # wall; over ground it stays within the relief the data show about it.
            conservative = plane + within_relief(conservative - plane, w - plane, observed)
        filled = np.where(region, weight * trend + (1.0 - weight) * conservative, trend)
    share, strike = strike_share(w, plane, observed, region, length)
    if strike is not None:
        filled = np.where(share < 0.5, strike, filled)
    return filled, rho, length


def strike_share(
    w: FloatArray, plane: FloatArray, observed: BoolArray, region: BoolArray, length: float
) -> tuple[FloatArray, FloatArray | None]:
    """Per enclosed hole, the trend or the strike-following fill, whichever predicts held-out data better.

    Around every unknown region enclosed by observations (a hole; regions open to the image
    border are extrapolations, already blended into the conservative fill with distance) a
    rim of observed cells ``λ`` wide is hidden; the rim (with the hole) is predicted from the
    cells left by the trend and by the strike-following fill
    (:func:`~.anisotropic.anisotropic_fill`, on the residual to the plane), and each one's
    mean squared error on its hole's rim is measured against the hidden data.  The hole takes
    the predictor with the smaller error (cross-validated model selection): the thin plate
    where the relief is curved (the common case, unchanged), the strike-following fill where
    a straight scarp or ridge crosses the hole and the thin plate would bend it into an
    overshoot.  No constant: the rim width is λ.

    Parameters
    ----------
    w : (R, C) float64, 1/metres
        Inverse depth on observed cells (others ignored).
    plane : (R, C) float64, 1/metres
    observed : (R, C) bool
    region : (R, C) bool
    length : float, grid cells
        λ.

    Returns
    -------
    share : (R, C) float64
        The trend's share, 1 or 0 per connected region (1 off the enclosed holes, and on all of
        them where hiding the rims would leave less than a quarter of the data).
    strike : (R, C) float64 or None
        The strike-following fill from all the data (plane + residual fill), None when every
        share is 1.
    """
    share = np.ones(region.shape)
    labels, count = ndimage.label(region)
    open_labels = np.unique(np.r_[labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    labels = np.where(np.isin(labels, open_labels), 0, labels)
    _, compact = np.unique(labels, return_inverse=True)
    labels = compact.reshape(labels.shape) if labels.any() else labels
    count = int(labels.max())
    if count == 0:
        return share, None
    distance, (ii, jj) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    owner = labels[ii, jj]
    rim = observed & (distance <= max(length, 1.0))
    kept = observed & ~rim
    # The predictors need data left to stand on: at least a quarter of the observations.
    if not rim.any() or kept.sum() < max(3, observed.sum() // 4):
        return share, None
    residual = w - plane
    weights = strike_weights(residual, observed, np.where(rim, owner, 0), count)
    holes = labels > 0
    hidden = holes | rim
    trend = plane + inpaint_residual(residual, kept, hidden, length)
    strike = plane + anisotropic_fill(residual, kept, hidden, owner, weights)
    err_trend = np.bincount(owner[rim], weights=((trend - w) ** 2)[rim], minlength=count + 1)
    err_strike = np.bincount(owner[rim], weights=((strike - w) ** 2)[rim], minlength=count + 1)
    per_label = np.where(err_strike < err_trend, 0.0, 1.0)
    per_label[0] = 1.0
    share = np.where(labels > 0, per_label[labels], 1.0)
    if not (share < 1.0 - 1e-9).any():
        return share, None
    return share, plane + anisotropic_fill(residual, observed, holes, owner, weights)
