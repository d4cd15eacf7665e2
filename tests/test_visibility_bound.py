"""The cheap proof that the blind-direction test has nothing to remove (smem_core.kinematics.visibility_bound)."""
import numpy as np
import scipy.linalg as sl
import scipy.sparse as sp

from smem_core.kinematics.visibility import _weighted_gram
from smem_core.kinematics.visibility_bound import block_range_basis, nothing_blind, smallest_quotient


def _block_diagonal(rng):
    """(7, 9) block-diagonal matrix of rank 4: a full (2, 3) block, a rank-1 (3, 4) block, a (2, 2) rank-1."""
    a = rng.standard_normal((2, 3))
    b = np.outer(rng.standard_normal(3), rng.standard_normal(4))
    c = np.outer([1.0, 2.0], [3.0, -1.0])
    return sl.block_diag(a, b, c)


def test_block_range_basis_spans_the_range_of_a_block_diagonal_matrix():
    rng = np.random.default_rng(0)
    A = _block_diagonal(rng)
    perm = rng.permutation(A.shape[0])  # the blocks need not be contiguous rows
    A = A[perm]
    U = block_range_basis(sp.csr_matrix(A), 1e-10)
    assert U.shape == (7, 4)
    np.testing.assert_allclose(U.T @ U, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(U @ U.T, A @ np.linalg.pinv(A), atol=1e-10)  # the orthogonal projector on range(A)


def test_block_range_basis_refuses_a_singular_value_near_the_threshold():
    A = np.diag([1.0, 1e-10])  # the second singular value sits on the range threshold
    assert block_range_basis(sp.csr_matrix(A), 1e-10) is None
    assert block_range_basis(sp.csr_matrix(np.diag([1.0, 1e-20])), 1e-10).shape == (2, 1)


def test_smallest_quotient_matches_the_generalised_eigenproblem():
    rng = np.random.default_rng(1)
    M = rng.standard_normal((5, 5))
    H = M @ M.T
    N = rng.standard_normal((5, 5))
    B = N @ N.T + np.eye(5)
    assert np.isclose(smallest_quotient(H, B), sl.eigh(H, B, eigvals_only=True)[0], rtol=1e-10)


def test_nothing_blind_finds_a_motion_no_point_sees():
    # Gamma sees the first two coefficients only: the third is blind (in range(Pi), zero at every point)
    Pi = sp.csr_matrix(np.eye(3))
    B = sp.csr_matrix(np.eye(3))
    groups = [(np.arange(3), np.arange(3))]
    seen = sp.csr_matrix(np.tile([[1.0, 2.0, 0.0], [0.5, -1.0, 0.0]], (50, 1)))
    kw = dict(tolerance=1e-12, range_tolerance=1e-10, gram=_weighted_gram)
    assert not nothing_blind(Pi, seen, np.ones(100), B, groups, **kw)
    every = sp.csr_matrix(np.tile(np.eye(3), (40, 1)))  # each coefficient seen at a third of the points
    assert nothing_blind(Pi, every, np.ones(120), B, groups, **kw)
    # the blind coefficient outside range(Pi): nothing in the fit to remove
    Pi2 = sp.csr_matrix(np.diag([1.0, 1.0, 0.0]))
    assert nothing_blind(Pi2, seen, np.ones(100), B, groups, **kw)
