"""The stencil assembler of the elastic stiffness on the control points and on the fits' coefficients,
against the Hessian written out from its definition ``K = sum_i D_i^T A_i D_i``."""
import numpy as np
import pytest
import scipy.sparse as sp

from smem_core.dynamics.assembly import StencilAssembler


def _operators(k, n_z, N, coefficients_per_point, points_per_coefficient, seed):
    """Random G (3k, n_z) with a few coefficients per point (shared by its three rows), Pi (n_z, N) with a few
    control points per coefficient, and symmetric tangents A (k, 9, 9)."""
    rng = np.random.default_rng(seed)
    G = np.zeros((3 * k, n_z))
    for i in range(k):
        cols = rng.choice(n_z, coefficients_per_point, replace=False)
        for d in range(3):
            G[d * k + i, cols] = rng.standard_normal(cols.size)
    Pi = np.zeros((n_z, N))
    for a in range(n_z):
        Pi[a, rng.choice(N, points_per_coefficient, replace=False)] = rng.standard_normal(points_per_coefficient)
    B = rng.standard_normal((k, 9, 9))
    return sp.csr_matrix(G), sp.csr_matrix(Pi), B + B.transpose(0, 2, 1)


def _reference(G, Pi, A, free):
    """(3n, 3n) ``K[(j, c), (l, e)] = sum_i sum_{d, f} D[d k + i, j] A_i[3c + d, 3e + f] D[f k + i, l]`` with
    ``D = G Pi`` restricted to the free control points (dense, written out)."""
    k = A.shape[0]
    D = (G @ Pi).toarray()[:, free].reshape(3, k, -1)  # [d, i, j]
    K = np.einsum("dij,icdef,fil->jcle", D, A.reshape(k, 3, 3, 3, 3), D)
    return K.reshape(3 * free.size, 3 * free.size)


@pytest.mark.parametrize("route", ["coefficients", "control_points"])
def test_both_routes_assemble_the_hessian_of_the_definition(route):
    G, Pi, A = _operators(k=40, n_z=30, N=50, coefficients_per_point=6, points_per_coefficient=4, seed=1)
    free = np.setdiff1d(np.arange(50), [3, 17, 44])
    asm = StencilAssembler(G, free, Pi) if route == "coefficients" else StencilAssembler(sp.csr_matrix(G @ Pi), free)
    K = _reference(G, Pi, A, free)
    np.testing.assert_allclose(asm.assemble(A), K, atol=1e-12 * np.abs(K).max())
    Ks = asm.assemble_sparse(A)
    np.testing.assert_allclose(Ks.toarray(), K, atol=1e-12 * np.abs(K).max())
    assert Ks.nnz == np.count_nonzero(K)  # the structural zeros stay exact zeros on either route


def test_the_cheaper_route_is_taken():
    # 2 coefficients per point, each read from 10 control points: a point's control-point stencil is up to
    # 20 wide, its coefficient stencil 2 (the products go as the square): the coefficients
    G, Pi, A = _operators(k=300, n_z=40, N=60, coefficients_per_point=2, points_per_coefficient=10, seed=2)
    free = np.arange(60)
    asked = []
    asm = StencilAssembler.cheaper(G, Pi, free, lambda: asked.append(1) or sp.csr_matrix(G @ Pi))
    assert asm.Pi_free is not None and not asked
    # 12 coefficients per point, each of one control point among 5: at most 5 control points per point
    G, Pi, A = _operators(k=30, n_z=20, N=5, coefficients_per_point=12, points_per_coefficient=1, seed=3)
    asm = StencilAssembler.cheaper(G, Pi, np.arange(5), lambda: sp.csr_matrix(G @ Pi))
    assert asm.Pi_free is None
    K = _reference(G, Pi, A, np.arange(5))
    np.testing.assert_allclose(asm.assemble(A), K, atol=1e-12 * np.abs(K).max())
