"""The stencil assembler of the elastic stiffness on the control points and on the fits' coefficients,
against the Hessian written out from its definition ``K = sum_i D_i^T A_i D_i``; its groups of points by
stencil against the stencils read from the dense operator; the weighted Gram product against its sum."""
import numpy as np
import pytest
import scipy.sparse as sp

from smem_core.dynamics import assembly
from smem_core.dynamics.assembly import StencilAssembler, _groups, weighted_gram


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


def _stencils_by_definition(D, k, columns):
    """Per point the sorted positions in ``columns`` of D's columns that any of its rows stores non-zero,
    ordered by D's column (from the dense matrix)."""
    dense = D.toarray()
    blocks = dense.shape[0] // k
    order = np.argsort(columns)
    out = []
    for i in range(k):
        hit = np.any(dense[[b * k + i for b in range(blocks)]] != 0, axis=0)
        out.append(np.array([j for j in order if hit[columns[j]]], dtype=np.int64))
    return out


def _check_groups(groups, D, k, columns):
    """The groups of :func:`_groups` against the definition: each point with a stencil in exactly one group,
    whose cols are its stencil, points ascending, groups by first point, g its dense rows."""
    want = _stencils_by_definition(D, k, columns)
    dense = D.toarray()
    blocks = dense.shape[0] // k
    seen = []
    for pts, cols, g in groups:
        assert np.all(np.diff(pts) > 0)
        assert g.shape == (pts.size, blocks, cols.size)
        for a, i in enumerate(pts):
            np.testing.assert_array_equal(cols, want[i])
            for b in range(blocks):
                np.testing.assert_array_equal(g[a, b], dense[b * k + i, columns[cols]])
        seen.extend(pts.tolist())
    assert sorted(seen) == [i for i in range(k) if want[i].size]
    firsts = [int(p[0]) for p, _, _ in groups]
    assert firsts == sorted(firsts)


def test_points_are_grouped_by_their_stencil():
    # 5 points, 3 row blocks, 4 columns: points 0 and 2 read columns {1, 3} (from different rows), 1 and 4
    # read {0} (4 stores an explicit zero in column 2), 3 reads nothing
    k = 5
    D = np.zeros((3 * k, 4))
    D[0, 1], D[2 * k, 3] = 2.0, 3.0
    D[2, 1], D[k + 2, 3], D[2 * k + 2, 1] = 4.0, 5.0, 6.0
    D[k + 1, 0], D[4, 0] = 7.0, 8.0
    r, c = np.nonzero(D)
    Ds = sp.csr_matrix((np.append(D[r, c], 0.0), (np.append(r, k + 4), np.append(c, 2))), shape=D.shape)
    assert Ds.nnz == r.size + 1  # stored, but zero
    groups = _groups(Ds, k, np.arange(4), 4)
    assert [(p.tolist(), c.tolist()) for p, c, _ in groups] == [([0, 2], [1, 3]), ([1, 4], [0])]
    np.testing.assert_array_equal(groups[0][2][1], [[4.0, 0.0], [0.0, 5.0], [6.0, 0.0]])  # point 2: [d, col]
    # columns a subset, not sorted: local indices into it, in the order of D's columns
    groups = _groups(Ds, k, np.array([3, 1]), 4)
    assert [(p.tolist(), c.tolist()) for p, c, _ in groups] == [([0, 2], [1, 0])]


@pytest.mark.parametrize("blocks", [1, 3])
def test_groups_follow_the_definition_on_shared_random_stencils(blocks):
    rng = np.random.default_rng(4)
    k, width = 120, 30
    shapes = [np.sort(rng.choice(width, rng.integers(1, 8), replace=False)) for _ in range(9)]
    D = np.zeros((blocks * k, width))
    for i in range(k):
        stencil = shapes[rng.integers(len(shapes))] if i % 7 else np.zeros(0, dtype=int)
        for b in range(blocks):
            keep = stencil if b == 0 else stencil[rng.random(stencil.size) < 0.6]  # rows store subsets
            D[b * k + i, keep] = rng.standard_normal(keep.size)
    D = sp.csr_matrix(D)
    for columns in (np.arange(width), rng.permutation(width)[:20]):
        _check_groups(_groups(D, k, columns, width), D, k, columns)


def test_a_key_shared_by_different_stencils_is_caught(monkeypatch):
    # with every column labelled 0 (the first labels drawn), all stencils of one size share a key: the check
    # must split them by drawing new labels
    real = np.random.default_rng
    drawn = []

    def rng(seed=None):
        drawn.append(seed)
        if seed == 0:
            class Zeros:
                def integers(self, low, high, size, dtype):
                    return np.zeros(size, dtype=dtype)
            return Zeros()
        return real(seed)

    monkeypatch.setattr(assembly.np.random, "default_rng", rng)
    k = 4
    D = sp.csr_matrix(np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0]]))
    groups = _groups(D, k, np.arange(3), 3)
    monkeypatch.undo()
    assert drawn[:2] == [0, 1]
    _check_groups(groups, D, k, np.arange(3))
    assert len(groups) == 3


@pytest.mark.parametrize("chunk, limit", [(3, 6000), (1000, 6000), (3, 2)])
def test_weighted_gram_is_the_product_of_its_definition(monkeypatch, chunk, limit):
    monkeypatch.setattr(assembly, "GRAM_CHUNK_ROWS", chunk)
    monkeypatch.setattr(assembly, "SPARSE_DENSE_BLOCK_LIMIT", limit)
    rng = np.random.default_rng(5)
    D = np.zeros((20, 9))
    for i in range(20):
        D[i, rng.choice(6, 2, replace=False)] = rng.standard_normal(2)  # columns 6-8 never read
    w = rng.random(20)
    H = weighted_gram(sp.csr_matrix(D), w)
    want = sum(w[i] * np.outer(D[i], D[i]) for i in range(20))
    np.testing.assert_allclose(H.toarray(), want, atol=1e-14 * np.abs(want).max())
    assert H.nnz == np.count_nonzero(want)  # entries no row couples are not stored
