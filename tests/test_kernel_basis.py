"""The kernel basis of the fitting operator (smem_core.kinematics.coupling.kernel_basis), computed block by
block, against kernels known by hand: orthonormal, spanning exactly the null space, one tolerance for all
blocks (the singular values of a block-diagonal matrix are its blocks')."""
import numpy as np
import scipy.sparse as sp

from smem_core.kinematics.coupling import KERNEL_TOLERANCE, kernel_basis


def _projector(K):
    return K @ K.T


def _unit(n, *idx, signs=None):
    v = np.zeros(n)
    v[list(idx)] = signs if signs is not None else 1.0
    return v / np.linalg.norm(v)


def test_kernel_of_two_blocks_and_unread_columns():
    # columns 0, 1 read together by row 0 (kernel: 0 - 1), column 2 by row 1 alone, 3 and 4 by no row
    Pi = sp.csr_matrix(np.array([[1.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 2.0, 0.0, 0.0]]))
    K = kernel_basis(Pi)
    want = np.stack([_unit(5, 0, 1, signs=[1.0, -1.0]), _unit(5, 3), _unit(5, 4)], axis=1)
    assert K.shape == (5, 3)
    np.testing.assert_allclose(K.T @ K, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(_projector(K), _projector(want), atol=1e-14)
    # column 0 held: the kernel motions that leave it still are those of 3 and 4
    K = kernel_basis(Pi, np.array([0]))
    np.testing.assert_allclose(_projector(K), _projector(want[:, 1:]), atol=1e-14)
    assert np.all(K[0] == 0)
    # the same given as a mask, and every column held
    np.testing.assert_allclose(_projector(kernel_basis(Pi, np.arange(5) == 0)), _projector(want[:, 1:]), atol=1e-14)
    assert kernel_basis(Pi, np.arange(5)).shape == (5, 0)


def test_one_tolerance_for_all_blocks():
    # a block of singular value 1e6 and one of 1e-5 (below KERNEL_TOLERANCE * 1e6): the small block's column is
    # a kernel direction of the whole, as an SVD of the whole counts it; a block of 1e-3 is not
    assert 1e-5 < KERNEL_TOLERANCE * 1e6 < 1e-3
    Pi = sp.csr_matrix(np.diag([1e6, 1e-5, 1e-3]))
    np.testing.assert_allclose(_projector(kernel_basis(Pi)), _projector(_unit(3, 1)[:, None]), atol=1e-14)


def test_kernel_of_a_shuffled_block_matrix_is_its_null_space():
    rng = np.random.default_rng(7)
    blocks = [rng.standard_normal((3, 2)) @ rng.standard_normal((2, 5)), rng.standard_normal((2, 4)),
              rng.standard_normal((1, 1)) @ rng.standard_normal((1, 3))]
    P = sp.block_diag(blocks).toarray()
    P = P[rng.permutation(P.shape[0])][:, rng.permutation(P.shape[1])]
    K = kernel_basis(sp.csr_matrix(P))
    assert K.shape == (12, 12 - (2 + 2 + 1))  # N minus the rank
    np.testing.assert_allclose(K.T @ K, np.eye(K.shape[1]), atol=1e-12)
    np.testing.assert_allclose(P @ K, 0.0, atol=1e-12 * np.abs(P).max())
