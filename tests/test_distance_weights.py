"""Weights from the distance alone (``kinematics.weights.rule: "distance"``) on curved models, and the kernel of
the fits over the free control points.

With the ray rule ("others") a part's weight depends on where the ray from its closest point through X first
meets another part. Inside a curved beam that point jumps (the ray grazes the curved wall, or its exit moves
onto the part's own patch), so the weights are discontinuous inside the solid and the answer depends on how
many quadrature points fall near the jumps. Expected values: the Lipschitz bound of a distance weight, the
P2 reference of docs/convergence.md (111.471 mm), and linear algebra.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

WEIGHTS = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}


def _arc(segments, rule, quadrature=None):
    data = json.loads(open("scenes/torus_arc_cantilever.json").read())
    data["geometry"]["refine"]["u"] = segments
    data["output"] = []
    data["kinematics"] = {"weights": {**WEIGHTS, "rule": rule}}
    if quadrature:
        data["quadrature"] = {"type": "raycast_aligned", **quadrature}
    return data


def _model(data):
    from smem_core.pipeline import build_scene_model
    from smem_core.scene import load_scene

    sc = load_scene(data)
    return sc, build_scene_model(sc, sc.stage("geometry").load())


def test_distance_weights_are_continuous_at_the_centre_line_of_the_arc():
    # 24 points on a circle of radius rho about the centre line, in the meridian plane of a seam and of a segment's
    # middle (16 segments). theta = 1 - smoothstep(d / alpha) has |grad theta| <= 1.5 / alpha and |grad d| = 1, so
    # the normalised weights are Lipschitz: over a chord of at most 2 rho = 2e-6 m they move by far less than 2e-4
    # (that allows 100 / m; measured 3.5e-6). The ray rule moves them by 1e-3 to 5e-2 whatever rho (measured 3.5e-3
    # at rho = 1e-6, 5.4e-2 at 1e-5, 3.2e-2 at 1e-3): they jump at the centre line
    rho = 1e-6
    ang = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    spread = {}
    for rule in ("distance", "others"):
        _, km = _model(_arc(16, rule))
        worst = 0.0
        for frac in (0.0, 0.5):
            phi = np.radians((5 + frac) * 90.0 / 16)
            e_r, e_z = np.array([np.cos(phi), np.sin(phi), 0.0]), np.array([0.0, 0.0, 1.0])
            X = e_r + rho * (np.cos(ang)[:, None] * e_r + np.sin(ang)[:, None] * e_z)
            W = km.field.evaluate(X, gradients=False).values.toarray()
            worst = max(worst, float(np.ptp(W, axis=0).max()))
        spread[rule] = worst
    assert spread["distance"] < 2e-4
    assert spread["others"] > 1e-3


def test_the_arc_with_distance_weights_does_not_depend_on_the_points_across_the_tube():
    # 16 segments, 4 or 8 Gauss points along each ray (the rays run along z, across the tube): the ray rule moved the
    # end deflection from +4.7 % to -2.9 % of the P2 reference (111.471 mm); distance weights agree to 1e-3
    from smem_core.bench.mechanics import Mechanics

    ref = 0.111471
    end = {}
    for rule in ("distance", "others"):
        for n in (4, 8):
            sc, km = _model(_arc(16, rule, {"points_per_interval": n}))
            end[rule, n] = Mechanics(sc, km).values("end_deflection")["end_deflection"] / ref - 1
    assert abs(end["distance", 4] - end["distance", 8]) < 1e-3
    assert abs(end["distance", 4]) < 0.02  # measured -1.34 %, from the stiff side
    assert abs(end["others", 4] - end["others", 8]) > 0.03  # measured 7.6 points


def test_the_kernel_over_the_free_points_leaves_no_energy_at_the_reachable_best_surface():
    from smem_core.kinematics.coupling import kernel_basis, kernel_complement

    rng = np.random.default_rng(5)
    N, nz = 30, 12
    Pi = rng.standard_normal((nz, N))
    D = rng.standard_normal((60, N))
    A = D.T @ D
    fixed = np.zeros(N, dtype=bool)
    fixed[[0, 3, 7, 11]] = True
    Kf = kernel_basis(Pi, fixed)
    assert Kf.shape == (N, N - fixed.sum() - nz)
    np.testing.assert_allclose(Pi @ Kf, 0.0, atol=1e-12)
    np.testing.assert_array_equal(Kf[fixed], 0.0)
    np.testing.assert_allclose(Kf.T @ Kf, np.eye(Kf.shape[1]), atol=1e-12)
    np.testing.assert_array_equal(kernel_basis(Pi, np.flatnonzero(fixed)), Kf)
    # the best surface a solve can reach keeps the fixed points: q* = q - Kf (Kf^T A Kf)^-1 Kf^T A q
    q = rng.standard_normal(N)
    q_best = q - Kf @ np.linalg.solve(Kf.T @ A @ Kf, Kf.T @ (A @ q))
    np.testing.assert_array_equal(q_best[fixed], q[fixed])
    free = ~fixed
    E_free = kernel_complement(A, K=Kf)
    np.testing.assert_allclose((E_free @ q_best)[free], 0.0, atol=1e-9 * np.abs(E_free @ q).max())
    # the kernel over every point counts motions of the fixed points as available: energy (and force on the free
    # points) is left there, so the answer moves with the term's coefficient
    E_all = kernel_complement(A, Pi)
    assert np.abs((E_all @ q_best)[free]).max() > 1e-3 * np.abs(E_all @ q).max()
