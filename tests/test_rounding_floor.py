"""The static and Newton solves at a matrix's rounding floor (``linalg.solve_at_rounding_floor``).

Expected values: mathematics. A positive semidefinite A = V diag(lam) V^T with some eigenvalues zero has a
solution of A x = b exactly when b has no part along their eigenvectors; the one the floor solve returns is
then the minimum-norm solution to within the shift (its components along the zero directions stay about zero).
"""
from __future__ import annotations

import numpy as np
import pytest

from smem_core.linalg import SingularMatrixError, factorize, solve_at_rounding_floor


def _semidefinite(n: int = 60, zeros: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    V, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = np.concatenate([np.zeros(zeros), np.geomspace(1.0, 1e6, n - zeros)])
    A = (V * lam) @ V.T
    return 0.5 * (A + A.T), V, lam


def test_a_consistent_right_hand_side_is_solved_and_the_floor_directions_stay_at_rest():
    A, V, lam = _semidefinite()
    with pytest.raises(SingularMatrixError):  # the plain Cholesky does not get through the round-off
        factorize(A, spd=True, method="dense")
    rng = np.random.default_rng(1)
    y = rng.standard_normal(lam.size)
    y[lam == 0] = 0.0
    b = V @ y  # in the range of A
    x = solve_at_rounding_floor(A, b)
    assert np.linalg.norm(A @ x - b) <= 1e-8 * np.linalg.norm(b)
    exact = V @ np.where(lam > 0, y / np.where(lam > 0, lam, 1.0), 0.0)  # the minimum-norm solution
    # A's own round-off (eps |A|) along the zero directions, divided by the shift (1e-13 |A|), bounds how far
    # x leaves the minimum-norm solution: about eps / 1e-13 = 2e-3 relative (3e-4 measured here)
    assert np.linalg.norm(x - exact) <= 1e-2 * np.linalg.norm(exact)
    assert np.abs(V[:, lam == 0].T @ x).max() <= 1e-2 * np.linalg.norm(exact)


def test_a_load_along_a_free_motion_is_still_refused():
    A, V, lam = _semidefinite()
    b = V[:, 0] + 0.1 * V[:, -1]  # drives a zero-stiffness direction: no solution exists
    with pytest.raises(SingularMatrixError, match="drives a motion it does not resist"):
        solve_at_rounding_floor(A, b)


def test_an_indefinite_matrix_is_still_refused():
    A = np.diag([1.0, 2.0, -1e-3, 4.0])
    with pytest.raises(SingularMatrixError, match="indefinite"):
        solve_at_rounding_floor(A, np.ones(4))
