"""The linearly implicit Euler step on the assembled constant stiffness, and the solver chosen by measured cost.

The reference trajectories are stepped here by hand from the formula of the step,
``(M + h^2 K) v+ = M v - h dV/dq(q) - (M + h^2 K)_fc v_c``, ``q+ = q + h v+``, with the
gradient from the material kernel (F, P, G^T P: the path the integrator used before),
the matrix assembled at q and a dense LAPACK solve.
"""
import numpy as np
import pytest
import scipy.sparse as sp

from smem_core.linalg import blas_threads
from smem_core.stages.integrator import State
from smem_core.testing import make_stage, small_system

PIN = {"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}
TWIST = {"type": "prescribed_rotation", "region": {"box": [[0.2 - 1e-9, -1, -1], [0.2 + 1e-9, 1, 1]]},
         "axis": [1.0, 0.0, 0.0], "center": [0.0, 0.05, 0.05], "angular_velocity": 2.0}
GRAVITY = {"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}
SPRING = {"type": "spring_to_point", "region": {"box": [[0.1 - 0.03, -1, -1], [0.1 + 0.03, 1, 1]]},
          "stiffness": 300.0, "offset": [0.0, 0.002, 0.0]}


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with blas_threads(1):
        yield


def _reference(system, h, steps):
    """States stepped by hand (see the module docs): kernel gradient, matrix at q, dense solve."""
    fd, cd = system.free_dofs, system.dofs_of(system.fixed)
    Q, V = system.initial_state_arrays(0.0)
    q, v = Q.reshape(-1).copy(), V.reshape(-1).copy()
    out = [q.copy()]
    for k in range(steps):
        system.begin_step(q, v, k * h, h)
        rhs = system.mass_apply(v) - h * system.potential_gradient(q)
        A = system.matrix_free(q, 1.0, h * h)
        A = A.toarray() if sp.issparse(A) else np.array(A)
        q1 = q.copy()
        v1 = np.zeros_like(v)
        if cd.size:
            Qc, _ = system.prescribed((k + 1) * h)
            vc = (Qc.reshape(-1) - q[cd]) / h
            u = np.zeros_like(v)
            u[cd] = vc
            rhs -= system.apply_full(q, u, 1.0, h * h)
            v1[cd] = vc
        v1[fd] = np.linalg.solve(A, rhs[fd])
        q1 = q + h * v1
        if cd.size:
            q1[cd] = Qc.reshape(-1)
        q, v = q1, v1
        out.append(q.copy())
    return out


def _integrate(system, params, steps):
    integ = make_stage("integrator", {"type": "linearly_implicit_euler", **params})
    integ.setup(system, steps)
    st = integ.initial_state(system)
    out = [st.q.reshape(-1).copy()]
    for _ in range(steps):
        st = integ.step(system, st)
        out.append(st.q.reshape(-1).copy())
    return out, integ.info(system)


def _assert_same_trajectory(a, b, q0, rtol):
    scale = max(np.abs(x - q0).max() for x in b)
    assert scale > 1e-5  # the model moved: the comparison is not of rest states
    for k, (x, y) in enumerate(zip(a, b)):
        assert np.abs(x - y).max() <= rtol * scale, (k, np.abs(x - y).max() / scale)


@pytest.mark.parametrize("conditions,terms", [([PIN], []), ([PIN, TWIST], [SPRING])],
                         ids=["pinned", "twisted_with_springs"])
def test_linear_step_on_the_assembled_stiffness_is_the_kernel_step_to_round_off(conditions, terms):
    mat = {"type": "linear", "youngs_modulus": 1e5, "poisson_ratio": 0.3}
    system = small_system(mat, conditions=conditions, loads=[GRAVITY], terms=terms)
    assert system.constant_hessian
    ref = _reference(small_system(mat, conditions=conditions, loads=[GRAVITY], terms=terms), 0.01, 12)
    calls = {"kernel": 0}
    evaluate = system.elastic.evaluate

    def counting(q, order=2):
        calls["kernel"] += 1
        return evaluate(q, order)

    system.elastic.evaluate = counting
    got, info = _integrate(system, {"dt": 0.01}, 12)
    _assert_same_trajectory(got, ref, system.q0.reshape(-1), 1e-10)
    # the material kernel ran only to assemble K once (and its rest force), never per step
    assert calls["kernel"] <= 2
    assert info["factorizations"] == 1


def test_linear_gradient_and_products_match_the_kernel_ones():
    system = small_system({"type": "linear", "youngs_modulus": 1e5}, conditions=[PIN, TWIST], loads=[GRAVITY],
                          terms=[SPRING])
    rng = np.random.default_rng(2)
    q = system.q0.reshape(-1) + 1e-3 * rng.standard_normal(system.n_dofs)
    x = rng.standard_normal(system.n_dofs)
    fd = system.free_dofs
    g = system.potential_gradient(q)[fd]
    np.testing.assert_allclose(system.linear_gradient_free(q), g, atol=1e-12 * np.abs(g).max())
    p = system.apply_full(q, x, 1.0, 1e-3)[fd]
    np.testing.assert_allclose(system.linear_apply_free(x, 1.0, 1e-3), p, atol=1e-12 * np.abs(p).max())


def test_linear_stiffness_is_refused_for_a_nonlinear_material():
    system = small_system(conditions=[PIN])
    with pytest.raises(ValueError, match="constant tangent"):
        system.linear_stiffness()


def test_neo_hookean_trajectory_is_unchanged_to_the_cg_tolerance():
    mat = {"type": "neohookean", "youngs_modulus": 2e4, "poisson_ratio": 0.3}
    system = small_system(mat, conditions=[PIN], loads=[GRAVITY])
    ref = _reference(small_system(mat, conditions=[PIN], loads=[GRAVITY]), 0.01, 12)
    got, info = _integrate(system, {"dt": 0.01}, 12)
    assert info["factorizations"] < 12  # the lagged solver reused a factorisation
    _assert_same_trajectory(got, ref, system.q0.reshape(-1), 1e-8)


def _banded_spd(n, bandwidth, seed):
    rng = np.random.default_rng(seed)
    diags = [rng.standard_normal(n - k) * 0.1 for k in range(1, bandwidth + 1)]
    B = sp.diags(diags, list(range(1, bandwidth + 1)), shape=(n, n))
    return sp.csr_matrix(B + B.T + sp.identity(n) * 2.0 * bandwidth)


def test_a_large_sparse_matrix_takes_the_sparse_path_and_a_small_full_one_the_dense():
    from smem_core.linalg import factorize_cheapest

    # 3,000 unknowns in a band of 5 (0.4 % stored): a sparse factorisation costs milliseconds, a dense one
    # a LAPACK Cholesky of the whole (about 9 GFLOP)
    A = _banded_spd(3000, 5, 0)
    b = np.ones(3000)
    asked = []

    def assemble(fmt):
        asked.append(fmt)
        return A if fmt == "sparse" else A.toarray()

    f, rec = factorize_cheapest(assemble, b, solves_per_factorization=30, spd=True)
    assert rec["chosen"] == "sparse" and f.kind in ("cholmod", "splu")
    assert rec["dense"]["cost_s"] > rec["sparse"]["cost_s"] and set(asked) == {"dense", "sparse"}
    np.testing.assert_allclose(A @ f.solve(b), b, atol=1e-10)
    # a full matrix is not tried sparsely (its fill is recorded as the reason)
    D = _banded_spd(200, 199, 1)
    f, rec = factorize_cheapest(lambda fmt: D if fmt == "sparse" else D.toarray(), None,
                                solves_per_factorization=30)
    assert rec["chosen"] == "dense" and "skipped" in rec["sparse"] and f.kind == "dense_cholesky"
    # with a right-hand side the dense matrix comes first, and one too full for the sparse trial (a band of
    # 199 on each side of 200 unknowns: all stored) is never assembled sparsely
    asked.clear()

    def assemble_full(fmt):
        asked.append(fmt)
        return D if fmt == "sparse" else D.toarray()

    f, rec = factorize_cheapest(assemble_full, np.ones(200), solves_per_factorization=30)
    assert asked == ["dense"] and rec["chosen"] == "dense" and rec["sparse"]["fill"] == 1.0
    np.testing.assert_allclose(D @ f.solve(np.ones(200)), np.ones(200), atol=1e-10)


@pytest.mark.parametrize("material", ["linear", "neohookean"])
def test_the_solver_choice_is_recorded_and_either_format_gives_the_same_trajectory(material):
    mat = {"type": material, "youngs_modulus": 2e4, "poisson_ratio": 0.3}
    runs = {}
    for fmt in ("measure", "dense", "sparse"):
        system = small_system(mat, conditions=[PIN], loads=[GRAVITY])
        runs[fmt] = _integrate(system, {"dt": 0.01, "factorization": fmt}, 8)
    choice = runs["measure"][1]["solver_choice"]
    assert choice["chosen"] in ("dense", "sparse")
    assert runs["measure"][1]["solver"] == choice[choice["chosen"]]["kind"]
    assert runs["dense"][1]["solver"] == "dense_cholesky" and "solver_choice" not in runs["dense"][1]
    assert runs["sparse"][1]["solver"] in ("cholmod", "splu")
    # the choice only changes the round-off (linear) or the CG error (neo-Hookean, tolerance 1e-10)
    rtol = 1e-10 if material == "linear" else 1e-8
    _assert_same_trajectory(runs["sparse"][0], runs["dense"][0], system.q0.reshape(-1), rtol)
    _assert_same_trajectory(runs["measure"][0], runs["dense"][0], system.q0.reshape(-1), rtol)
