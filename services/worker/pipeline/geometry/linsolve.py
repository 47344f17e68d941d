"""Sparse symmetric positive-definite solves: the fills' and the height grid's linear systems.

Owns :func:`solve_spd`.  Every fill in the pipeline (the thin-plate and membrane fills of the
completion, the strike-following fill, the printable top's harmonic fill) solves a graph
Laplacian with fixed boundary values, plus a non-negative diagonal: a symmetric positive-definite
matrix.  SuperLU factorises it in its symmetric mode (one minimum-degree ordering of ``A + Aᵀ``
used for rows and columns, the diagonal taken as pivot) in about half the time of its general
partial-pivoting LU, with the same fill-in; a positive-definite matrix needs no pivoting.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg

from services.worker.pipeline.types import FloatArray

__all__ = ["solve_spd"]


def solve_spd(matrix: sparse.spmatrix | sparse.sparray, rhs: FloatArray) -> FloatArray:
    """Solve ``matrix · x = rhs`` for a sparse symmetric positive-definite matrix.

    Parameters
    ----------
    matrix : (n, n) sparse float64
        Symmetric positive definite (any sparse format).
    rhs : (n,) float64

    Returns
    -------
    x : (n,) float64
        As :func:`scipy.sparse.linalg.spsolve` gives it, to rounding (~1e-14 relative).  A
        matrix that is singular after all (a fill region out of reach of every fixed value)
        goes through ``spsolve``'s pivoting LU instead, which reports it as that solve does.
    """
    csc = sparse.csc_matrix(matrix)
    try:
        factor = sparse_linalg.splu(
            csc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
    except RuntimeError:  # an exactly zero pivot: not positive definite
        return np.asarray(sparse_linalg.spsolve(csc, rhs, permc_spec="MMD_AT_PLUS_A"), dtype=np.float64)
    return np.asarray(factor.solve(np.asarray(rhs, dtype=np.float64)), dtype=np.float64)
