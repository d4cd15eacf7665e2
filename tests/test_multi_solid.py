"""The default formulation on models of separate solids, and the fit motions no quadrature point sees.

The model: two separate boxes of six biquadratic patches each, the smaller one (parts 6 to 11) standing
0.01 m above the larger one (parts 0 to 5), written as a smem JSON model file. Before the fix its mass
matrix had four zero eigenvalues, and a dynamic step with the lower box pinned was refused.

Why, from the mathematics: the cutoff of the weights comes from the whole model's parts, so it exceeds the
small box's widths; then ``m_p = h_p`` and the two faces of each axis get ``theta_min + theta_max = 1``
(the smoothstep ramp is symmetric), so each axis pair carries weight exactly 1/3 everywhere in the box.
Own polynomials with ``P_min = P_max = f_axis`` on each axis and ``f_x + f_y + f_z = 0`` then blend to
zero inside, while every face's polynomial still follows its face: the kernel error term, which only holds
the kernel of ``Pi``, gave those motions neither mass nor stiffness. A cube alone has the same three.

That argument is about the ray weights (``rule: "others"``, the default before the enclosing rule), so the
tests of it select them (``RAY``); the default's weights are tested on the same models where said.
"""
from __future__ import annotations

import numpy as np
import pytest

import smem
from smem_core.kinematics.fitting import monomials
from smem_core.kinematics.shared_fit import build_shared_fit
from smem_core.kinematics.visibility import polynomial_coefficients
from smem_core.scene import load_scene
from smem_core.simulation import build_system
from smem_plugins.geometry import generators
from smem import write_model
from small_scenes import model_file_scene, two_boxes, upper_box

G = 9.8
DT = 0.01


#: the ray weights (h_p from a ray to the first other part), whose axis pairs weigh 1/3 on a cube
RAY = {"weights": {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0, "rule": "others"}}
RAY_QUADRATURE = {"type": "raycast_aligned"}


def _ray_scene(path, **over) -> dict:
    return _scene(path, kinematics=RAY, quadrature=RAY_QUADRATURE, **over)


def _scene(path, **over) -> dict:
    return model_file_scene(path, "two_boxes", DT, **over)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("multi_solid")
    out = {}
    for name, model in (("two", two_boxes()), ("upper", upper_box()),
                        ("cube", generators.box((0, 0, 0), (0.1, 0.1, 0.1), degree=2))):
        out[name] = folder / f"{name}.json"
        write_model(model, out[name])
    return out


@pytest.fixture(scope="module")
def two(files):
    return smem.build(_ray_scene(files["two"]))


def _raw_fit(km):
    """The shared-local fit as :func:`build_shared_fit` gives it, before the pipeline's reduction."""
    fit, _ = build_shared_fit(km.model.parts, km.samples, km.origins.part_origin, km.order,
                              offsets=km.model.offsets(), lengths=km.rest.lengths, local=True)
    return fit


def _blind(fit, Gamma, tol=1e-12):
    """(n_z, b) directions of range(Pi) that vanish at every quadrature point (dense SVDs)."""
    U, s, _ = np.linalg.svd(fit.Pi.toarray(), full_matrices=False)
    Ur = U[:, s > 1e-10 * s[0]]
    _, t, Vt = np.linalg.svd(Gamma.toarray() @ Ur, full_matrices=True)
    t = np.concatenate([t, np.zeros(Ur.shape[1] - t.size)])
    return Ur @ Vt[t <= tol * t[0]].T


def test_on_a_cube_axis_pairs_weigh_one_third_and_three_fit_motions_blend_to_zero(files):
    km = smem.build(_ray_scene(files["cube"]))
    W = km.weights.values.toarray()
    for a in range(3):  # faces (min, max) of each axis: parts 2a, 2a + 1
        np.testing.assert_allclose(W[:, 2 * a] + W[:, 2 * a + 1], 1.0 / 3.0, atol=1e-14)
    raw = _raw_fit(km)
    Zb = _blind(raw, km.Gamma)
    assert Zb.shape[1] == 3
    # blind everywhere, not only at the quadrature points: paired own polynomials that sum to zero
    X = np.random.default_rng(0).uniform(0.0, 0.1, size=(50, 3))
    Gx, _ = km.operators_at(X, with_gradient=False)
    nm, P = raw.n_monomials, raw.n_parts
    for z in Zb.T:
        poly = [monomials(raw.local_coordinates(np.full(len(X), p), X), 2) @ z[p * nm:(p + 1) * nm]
                + z[P * nm + raw.part_origin[p]] for p in range(6)]
        scale = max(np.abs(v).max() for v in poly)
        for a in range(3):
            np.testing.assert_allclose(poly[2 * a], poly[2 * a + 1], atol=1e-12 * scale)
        np.testing.assert_allclose(poly[0] + poly[2] + poly[4], 0.0, atol=1e-12 * scale)
        np.testing.assert_allclose(Gx @ z, 0.0, atol=1e-12 * scale)
        # while each face's polynomial follows its face: the own values at the samples do not vanish
        assert np.abs(smem_own(raw, km) @ z).max() > 0.1 * scale
    assert _blind(km.fit, km.Gamma).shape[1] == 0


def smem_own(fit, km):
    from smem_core.kinematics.coupling import own_operator

    return own_operator(fit, km.samples)


def test_on_two_boxes_the_small_box_gets_the_cube_s_weights_and_four_blind_fit_motions(files, two):
    W = two.weights.values.toarray()
    inside = two.quadrature_points[:, 2] > 0.105
    assert inside.sum() > 0 and np.all(W[inside][:, :6] == 0.0)  # the lower box's weights stay out
    # the cutoff (the median of all twelve parts' diagonals) exceeds the small box's widths
    for a in range(3):
        np.testing.assert_allclose(W[inside, 6 + 2 * a] + W[inside, 7 + 2 * a], 1.0 / 3.0, atol=1e-14)
    raw = _raw_fit(two)
    # four directions of the fits vanish at every quadrature point (the small box's 4 x 8 x 4 points)
    assert _blind(raw, two.Gamma).shape[1] == 4
    # removed from the fit: none is left, and the deformation map at the quadrature points is unchanged
    assert _blind(two.fit, two.Gamma).shape[1] == 0
    q = two.q0 + 0.01 * np.random.default_rng(1).standard_normal(two.q0.shape)
    np.testing.assert_allclose(two.Gamma @ (two.Pi @ q), two.Gamma @ (raw.Pi @ q), atol=1e-12)


def test_mass_is_positive_definite_on_two_boxes_and_on_a_cube(files):
    for name in ("two", "cube"):
        system, _ = build_system(_ray_scene(files[name]), cache=False)
        ev = np.linalg.eigvalsh(system.mass_scalar.toarray())
        # before: 4 (two boxes) and 3 (cube) eigenvalues of 1e-18; the smallest left is 2.5e-7 / 1.4e-6 of 0.2
        assert ev[0] > 1e-7 * ev[-1], (name, ev[:5])
        assert system.disc.report["fit"]["blind_directions"] == {"two": 4, "cube": 3}[name]
        # the default weights (rule enclosing): positive definite too, far from the 5e-18 of a singular mass
        system, _ = build_system(_scene(files[name]), cache=False)
        ev = np.linalg.eigvalsh(system.mass_scalar.toarray())
        assert ev[0] > 1e-8 * ev[-1], (name, ev[:5])


def test_upper_box_falls_freely_with_the_lower_box_pinned(files):
    data = _scene(files["two"], loads=[{"type": "gravity", "acceleration": [0.0, 0.0, -G]}],
                  boundary_conditions=[{"type": "pin", "region": {"parts": list(range(6))}}])
    system, _ = build_system(data, cache=False)
    integ = load_scene(data).stage("integrator")
    integ.setup(system, 3)
    state = integ.initial_state(system)
    d = system.disc
    up = d.points[:, 2] > 0.105
    m = system.densities[up] * d.volumes[up]

    def com(q):
        x = np.asarray(d.Gq @ np.asarray(q).reshape(-1, 3))
        return m @ x[up] / m.sum()

    c0 = com(state.q)
    for n in (1, 2, 3):
        state = integ.step(system, state)  # refused at step 1 before: the projected Hessian was singular
        q = np.asarray(state.q).reshape(-1, 3)
        t = n * DT
        # backward Euler from rest: v_n = -g n h, z_n = -g h^2 n (n + 1) / 2 = -g t^2 / 2 - g h t / 2 (the O(h)
        # scheme error); a free solid under uniform gravity moves as a rigid translation, exactly
        drop = com(q) - c0
        np.testing.assert_allclose(drop, [0.0, 0.0, -G * DT ** 2 * n * (n + 1) / 2], atol=1e-9 * G * t * t)
        assert drop[2] == pytest.approx(-G * t * t / 2 - G * DT * t / 2, rel=1e-9)
        np.testing.assert_allclose(q[54:] - d.q0[54:], np.broadcast_to(drop, (54, 3)), atol=1e-9 * G * t * t)
        np.testing.assert_array_equal(q[:54], d.q0[:54])


def test_a_single_box_is_unchanged(files):
    # the smaller box alone: its cutoff stays below its widths, no direction is blind, and the fit is the
    # shared-local fit itself (the same matrix, entry for entry), so every result is what it was
    km = smem.build(_scene(files["upper"]))
    assert km.report["fit"]["blind_directions"] == 0
    raw = _raw_fit(km)
    assert (km.Pi != raw.Pi).nnz == 0
    system, _ = build_system(_scene(files["upper"]), cache=False)
    assert np.linalg.eigvalsh(system.mass_scalar.toarray())[0] > 0


def test_the_reduction_keeps_every_polynomial_motion(files):
    km = smem.build(_scene(files["cube"]))
    raw = _raw_fit(km)
    assert (km.Pi != raw.Pi).nnz > 0
    X = km.quadrature_points
    # the coefficient columns of the polynomials: every part's polynomial is g, so the blend is g
    Zg = polynomial_coefficients(km.fit)
    c = km.fit.centers.mean(axis=0)
    L = max(np.ptp(km.fit.centers, axis=0).max(), km.fit.lengths.max())
    Y = (X - c) / L
    expect = np.column_stack([np.ones(len(X)), Y, monomials(Y, 2)[:, 3:]])
    np.testing.assert_allclose(km.Gamma @ Zg, expect, atol=1e-12)
    # rigid, affine and quadratic motions of the control points keep their coefficients
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    for q in (km.q0 @ A.T + rng.normal(size=3), km.q0 + 10 * (_quadratic(km) - km.q0)):
        np.testing.assert_allclose(km.Pi @ q, raw.Pi @ q, atol=1e-11 * np.abs(raw.Pi @ q).max())


def _quadratic(km):
    from smem_core.testing import control_points_for, quadratic_displacement

    return control_points_for(km, quadratic_displacement)



def test_a_rule_too_coarse_for_a_quadratic_keeps_that_quadratic_in_the_fit():
    # two points along a 1 m beam: (x - a)(x - b) vanishes at every quadrature point, a polynomial motion as
    # blind as the others; it stays in the fit (as before), and every polynomial motion keeps its coefficients
    data = {"name": "coarse", "geometry": {"type": "slab_beam", "slabs": 2, "degree": 2},
            "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 2},
            "materials": [{"type": "linear", "youngs_modulus": 1e6}],
            "integrator": {"type": "linearly_implicit_euler", "dt": 0.01}, "steps": 1, "output": []}
    km = smem.build(data)
    raw = _raw_fit(km)
    assert km.report["fit"]["blind_polynomial_directions"] >= 1
    assert _blind(km.fit, km.Gamma).shape[1] == km.report["fit"]["blind_polynomial_directions"]
    rng = np.random.default_rng(4)
    for q in (km.q0 @ rng.normal(size=(3, 3)).T + rng.normal(size=3), km.q0 + 10 * (_quadratic(km) - km.q0)):
        np.testing.assert_allclose(km.Pi @ q, raw.Pi @ q, atol=1e-11 * np.abs(raw.Pi @ q).max())
