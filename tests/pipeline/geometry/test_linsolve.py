"""Sparse positive-definite solves: a membrane on a grid with a fixed rim, and a singular system."""

from __future__ import annotations

import warnings

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg

from services.worker.pipeline.geometry.linsolve import solve_spd


def _membrane(n: int, screen: float) -> sparse.csr_matrix:
    """The 5-point Laplacian of an n×n grid held at zero outside, plus ``screen`` on the diagonal."""
    line = sparse.diags([-np.ones(n - 1), 2.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    eye = sparse.identity(n)
    return (sparse.kron(line, eye) + sparse.kron(eye, line) + screen * sparse.identity(n * n)).tocsr()


def test_feature_solves_a_grid_membrane_as_the_general_lu_does():
    rng = np.random.default_rng(3)
    matrix = _membrane(40, 1e-3)
    rhs = rng.normal(size=matrix.shape[0])
    x = solve_spd(matrix, rhs)
    assert x.shape == rhs.shape and x.dtype == np.float64
    assert np.abs(matrix @ x - rhs).max() < 1e-10 * np.abs(rhs).max()
    reference = sparse_linalg.spsolve(matrix.tocsc(), rhs)
    assert np.abs(x - reference).max() < 1e-10 * np.abs(reference).max()


def test_feature_a_separable_membrane_reproduces_its_eigenvector():
    # sin(π i k / (n + 1)) per axis is an eigenvector of the 1-D second difference.
    n = 30
    k = np.arange(1, n + 1)
    mode = np.outer(np.sin(np.pi * k / (n + 1)), np.sin(2 * np.pi * k / (n + 1))).ravel()
    eigenvalue = (2 - 2 * np.cos(np.pi / (n + 1))) + (2 - 2 * np.cos(2 * np.pi / (n + 1)))
    x = solve_spd(_membrane(n, 0.0), eigenvalue * mode)
    assert np.abs(x - mode).max() < 1e-10


def test_exception_a_singular_system_is_reported_as_spsolve_reports_it():
    # A floating pair of nodes (a Laplacian block with no fixed value) has no unique solution.
    matrix = sparse.csr_matrix(np.array([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 2.0]]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        x = solve_spd(matrix, np.ones(3))
    assert np.isnan(x).all()
    assert any("singular" in str(w.message) for w in caught)
