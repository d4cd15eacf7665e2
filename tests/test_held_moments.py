"""The held parts' term on the moments of the mismatch (``coupling.held: moments``).

Expected values: mathematics (an orthogonal projection keeps what lies in its space and removes what is
orthogonal to it; a weaker penalty of the same potential gives a smaller minimum energy, hence a smaller
plate force) and a measured property of the clamp (saturation from kappa_held = 1e4, against the
sample-wise term that keeps stiffening).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from smem_core.errors import SmemError
from smem_core.kinematics.coupling import held_moment_matrix, polynomial_basis

ROOT = Path(__file__).resolve().parents[1]


def _disk_points(n: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r, t = np.sqrt(rng.random(n)), 2 * np.pi * rng.random(n)
    return np.stack([r * np.cos(t), r * np.sin(t), np.zeros(n)], axis=1)


def _projector(B: np.ndarray) -> np.ndarray:
    return B @ np.linalg.pinv(B)


def test_the_polynomial_basis_spans_the_quadratics_of_a_flat_or_curved_part():
    flat = _disk_points()
    B = polynomial_basis(flat, 2)
    assert B.shape == (flat.shape[0], 6)  # 1, x, y, x^2, xy, y^2 on a plane
    assert B.T @ B == pytest.approx(np.eye(6), abs=1e-12)
    assert polynomial_basis(flat, 1).shape[1] == 3
    # weighted: orthonormal columns of the scaled rows, and U / sqrt(w) still spans the quadratics
    w = np.random.default_rng(2).uniform(0.5, 1.5, flat.shape[0])
    Uw = polynomial_basis(flat, 2, weights=w)
    assert Uw.T @ Uw == pytest.approx(np.eye(6), abs=1e-12)
    assert _projector(Uw / np.sqrt(w)[:, None]) == pytest.approx(_projector(B), abs=1e-9)
    curved = flat.copy()
    curved[:, 2] = curved[:, 0] ** 3 + 0.5 * curved[:, 1]  # not a quadric: all 10 quadratics independent
    assert polynomial_basis(curved, 2).shape[1] == 10


def test_the_polynomial_basis_is_the_same_for_the_part_moved_turned_and_scaled():
    X = _disk_points()
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    moved = 1e-3 * X @ R.T + np.array([1e3, -2e3, 5e2])
    assert _projector(polynomial_basis(moved, 2)) == pytest.approx(_projector(polynomial_basis(X, 2)), abs=1e-9)


def _one_held_part(areas: np.ndarray):
    # D = Sq - J is the identity: q is the mismatch at each sample itself
    S = areas.size
    Sq, J = sp.identity(S, format="csr"), sp.csr_matrix((S, S))
    return lambda X, gamma: held_moment_matrix(Sq, J, areas, X, np.zeros(S, np.int64), np.array([gamma]),
                                               np.array([True]), 2)


def test_the_held_term_keeps_the_quadratic_part_of_the_mismatch_and_nothing_else():
    X = _disk_points()
    areas = np.random.default_rng(1).uniform(0.5, 1.5, X.shape[0])
    E = _one_held_part(areas)(X, 3.0).toarray()
    x, y = X[:, 0], X[:, 1]
    quadratic = 1.0 - 2.0 * x + 0.5 * x * y + 3.0 * y ** 2
    # in the space: the projection is the identity, so the energy is the sample-wise one, gamma sum a q^2
    assert quadratic @ E @ quadratic == pytest.approx(3.0 * areas @ quadratic ** 2, rel=1e-10)
    # area-orthogonal to every quadratic: the term does not see it
    B = polynomial_basis(X, 2)
    cubic = x ** 3 - 2 * x * y ** 2
    w = B @ np.linalg.solve(B.T @ (areas[:, None] * B), B.T @ (areas * cubic))
    orthogonal = cubic - w
    assert abs(orthogonal @ E @ orthogonal) < 1e-10 * (areas @ orthogonal ** 2)
    # symmetric, positive semidefinite, of rank 6 (the quadratics of a plane)
    assert E == pytest.approx(E.T, abs=1e-12)
    ev = np.linalg.eigvalsh(E)
    assert ev.min() > -1e-10 * ev.max() and int(np.sum(ev > 1e-9 * ev.max())) == 6


def test_the_held_term_ignores_free_parts():
    X = _disk_points(50)
    S = X.shape[0]
    E = held_moment_matrix(sp.identity(S, format="csr"), sp.csr_matrix((S, S)), np.ones(S), X,
                           np.zeros(S, np.int64), np.array([5.0]), np.array([False]), 2)
    assert E.nnz == 0 or abs(E).max() == 0


def _ball_force(tmp_path, monkeypatch, **coupling) -> float:
    from smem_core.bench.harness import build_level

    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path))
    scene = json.loads((ROOT / "scenes" / "squeezed_sphere.json").read_text())
    scene["geometry"]["refine"] = {"u": 4, "v": 2, "parts": ["zone"]}
    scene["output"], scene["coupling"] = [], coupling
    art, _ = build_level(scene, ROOT / "scenes", "mechanics")
    return art["mechanics"].values("reaction_force")["reaction_force"]


def test_the_clamp_on_moments_is_saturated_where_the_sample_wise_clamp_keeps_locking(tmp_path, monkeypatch):
    # measured at 4 x 2 (522 DOFs; P2 peer 1062.1 N): moments +6.15 / +6.19 % at kappa_held 1e4 / 1e6,
    # samples +17.2 / +20.4 %
    moments = _ball_force(tmp_path, monkeypatch)
    moments_hard = _ball_force(tmp_path, monkeypatch, kappa_held=1e6)
    samples = _ball_force(tmp_path, monkeypatch, held="samples")
    samples_hard = _ball_force(tmp_path, monkeypatch, held="samples", kappa_held=1e6)
    # the moment term is a projection of the sample-wise one: the potential is pointwise smaller, so is its
    # minimum, and the force F = 2 W / delta (mathematics); a stiffer penalty raises both
    assert moments < samples and moments <= moments_hard * (1 + 1e-9) and samples < samples_hard
    assert abs(moments_hard / moments - 1) < 1e-3 < samples_hard / samples - 1


def test_an_unknown_held_rule_names_its_key(tmp_path, monkeypatch):
    with pytest.raises(SmemError, match=r"coupling\.held"):
        _ball_force(tmp_path, monkeypatch, held="corners")


def test_the_factored_quadratic_term_keeps_its_digits_where_the_held_parts_moved_far():
    """``QuadraticTerm(H, factor=F, rest=R)`` with H = R + F^T F: the same value and gradient as the plain form
    where u is moderate; and where u is a large motion F does not see plus a small one it does (a held end
    rotated far, its mismatch small), the value equals 1/2 |F u_small|^2 (mathematics) to 1e-9 relative."""
    from smem_core.dynamics.energies import QuadraticTerm

    rng = np.random.default_rng(7)
    N, m = 12, 5
    z = rng.standard_normal(N)
    F = rng.standard_normal((m, N))
    F -= np.outer(F @ z, z) / (z @ z)  # F z = 0: z is a motion the term does not see
    R = rng.standard_normal((N, N))
    R = 1e-3 * (R @ R.T)
    H = R + F.T @ F
    fact = QuadraticTerm(H, factor=sp.csr_matrix(F), rest=sp.csr_matrix(R))
    plain = QuadraticTerm(H)
    u = 1e-2 * rng.standard_normal((N, 3))
    assert fact.value(u) == pytest.approx(plain.value(u), rel=1e-12)
    np.testing.assert_allclose(fact.gradient(u), plain.gradient(u), rtol=1e-12, atol=1e-15)
    w = rng.standard_normal((N, 3))
    w -= np.outer(z, z @ w) / (z @ z)
    big = 1e4 * np.outer(z, [1.0, -2.0, 0.5])
    small = 1e-6 * w
    only_F = QuadraticTerm(F.T @ F, factor=sp.csr_matrix(F), rest=sp.csr_matrix((N, N)))
    exact = 0.5 * float(np.sum((F @ small) ** 2))
    assert only_F.value(big + small) == pytest.approx(exact, rel=1e-9)
    with pytest.raises(ValueError):
        QuadraticTerm(H, factor=sp.csr_matrix(F))
