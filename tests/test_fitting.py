"""Shape-matching fits: monomials, the operator Pi, affine exactness, the hierarchy, rank deficiency."""
import numpy as np
import pytest
import scipy.sparse as sp

from smem_core.errors import SmemError
from smem_core.kinematics.fitting import (
    build_fit,
    linear_rank_ratios,
    monomial_derivative,
    monomial_gradients,
    monomials,
    n_monomials,
    origin_centers,
    part_lengths,
)
from smem_plugins.geometry import generators as gen

RNG = np.random.default_rng(7)


def random_rotation(rng):
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def model_samples(model, extra=1):
    return [p.sample("gauss_legendre", extra) for p in model.parts]


@pytest.mark.parametrize("order", [1, 2])
def test_monomial_derivatives_match_central_differences(order):
    # monomials are polynomials of degree <= 2: central differences are exact up to rounding
    xi = RNG.normal(size=(20, 3))
    h = 1e-3
    G = monomial_gradients(xi, order)
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        fd = (monomials(xi + e, order) - monomials(xi - e, order)) / (2 * h)
        np.testing.assert_allclose(G[:, :, d], fd, atol=1e-12)
        np.testing.assert_allclose(monomial_derivative(xi, order, d), fd, atol=1e-12)
    assert monomials(xi, order).shape == (20, n_monomials(order))
    # the full quadratic basis has 9 non-constant monomials, xi1 xi3 among them
    if order == 2:
        np.testing.assert_allclose(monomials(xi, 2)[:, 8], xi[:, 0] * xi[:, 2])


def test_origin_centers_of_symmetric_solids_are_their_centres():
    # by symmetry the area-weighted centroid of a sphere's (and a box's) samples is its centre
    c = np.array([0.3, -1.2, 2.5])
    sph = gen.sphere(1.3, c)
    np.testing.assert_allclose(origin_centers(model_samples(sph), np.zeros(1, int)), [c], atol=1e-12)
    box = gen.box([0, 0, 0], [2, 1, 3], divisions=2)
    np.testing.assert_allclose(origin_centers(model_samples(box), np.zeros(len(box.parts), int)),
                               [[1.0, 0.5, 1.5]], atol=1e-12)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("name", ["box_single", "sphere", "beam_per_slab"])
def test_affine_motion_is_reproduced_exactly(order, name):
    # q = A q0 + t moves every sample to A X + t (NURBS are affine invariant), so t_o = A Xbar_o + t,
    # the linear fit is exact (c_lin = l_p A^T), the quadratic coefficients vanish, and every part's
    # polynomial is M c_p + t_o = A X + t
    if name == "box_single":
        model = gen.box([0, 0, 0], [1, 2, 1.5], degree=2)
        po = np.zeros(len(model.parts), int)
    elif name == "sphere":
        model = gen.sphere(1.0, (0.5, 0, 0))
        po = np.zeros(1, int)
    else:
        model = gen.slab_beam(slabs=3, degree=2)
        po = np.array([k // 4 for k in range(12)] + [0, 2])
    samples = model_samples(model)
    fit = build_fit(model.parts, samples, po, order)
    A = RNG.normal(size=(3, 3)) + 2 * np.eye(3)
    t = RNG.normal(size=3)
    q = model.control_points() @ A.T + t
    Z = fit.Pi @ q
    for p, s in enumerate(samples):
        xi = fit.local_coordinates(np.full(len(s.points), p), s.points)
        x = monomials(xi, order) @ Z[fit.coefficient_rows(p)] + Z[fit.origin_row(fit.part_origin[p])]
        np.testing.assert_allclose(x, s.points @ A.T + t, atol=1e-12 * np.abs(x).max())
        if order == 2:
            assert np.abs(Z[fit.coefficient_rows(p)][3:]).max() <= 1e-12 * np.abs(Z).max()
        np.testing.assert_allclose(Z[fit.coefficient_rows(p)][:3], fit.lengths[p] * A.T, atol=1e-11)


def test_pi_equals_level_by_level_least_squares():
    # reference: the hierarchy of docs/design.md section 8 solved densely with numpy's lstsq per part and level:
    # t_o = area centroid of the origin's deformed samples; the linear level fits b - t_o; the
    # quadratic level fits the residual of the linear fit; weights: sqrt of the sample areas
    model = gen.slab_beam(slabs=2, degree=2)
    samples = model_samples(model, extra=2)
    po = np.array([0, 0, 0, 0, 1, 1, 1, 1, 0, 1])
    fit = build_fit(model.parts, samples, po, 2)
    q = model.control_points() + 0.05 * RNG.normal(size=(model.n_control_points, 3))
    Z = fit.Pi @ q
    off = model.offsets()
    b = [s.basis @ q[off[p]:off[p + 1]] for p, s in enumerate(samples)]
    for o in range(2):
        members = np.flatnonzero(po == o)
        a = np.concatenate([samples[p].weights for p in members])
        t = a @ np.concatenate([b[p] for p in members]) / a.sum()
        np.testing.assert_allclose(Z[fit.origin_row(o)], t, atol=1e-13)
        Xbar = a @ np.concatenate([samples[p].points for p in members]) / a.sum()
        np.testing.assert_allclose(fit.centers[o], Xbar, atol=1e-13)
        for p in members:
            s = samples[p]
            sw = np.sqrt(s.weights)[:, None]
            phi = monomials((s.points - Xbar) / fit.lengths[p], 2)
            r = b[p] - t
            c1 = np.linalg.lstsq(sw * phi[:, :3], sw * r, rcond=None)[0]
            c2 = np.linalg.lstsq(sw * phi[:, 3:], sw * (r - phi[:, :3] @ c1), rcond=None)[0]
            np.testing.assert_allclose(Z[fit.coefficient_rows(p)], np.vstack([c1, c2]), atol=1e-11)


def test_quadratic_order_fits_a_bend_better_than_linear():
    # a smooth non-affine displacement of the samples: the quadratic level can only reduce the
    # least-squares residual of the linear level (it fits that residual)
    model = gen.box([0, 0, 0], [1, 1, 1], degree=2)
    samples = model_samples(model)
    po = np.zeros(6, int)

    def field(X):
        return X + 0.1 * np.stack([np.sin(X[:, 1]), X[:, 0] ** 2, np.cos(X[:, 2])], 1)

    errs = {}
    for order in (1, 2):
        fit = build_fit(model.parts, samples, po, order)
        # control points moved by the field, fitted through Pi
        q = field(model.control_points())
        Z = fit.Pi @ q
        off = model.offsets()
        e = 0.0
        for p, s in enumerate(samples):
            xi = fit.local_coordinates(np.full(len(s.points), p), s.points)
            x = monomials(xi, order) @ Z[fit.coefficient_rows(p)] + Z[fit.origin_row(0)]
            e += s.weights @ np.sum((x - s.basis @ q[off[p]:off[p + 1]]) ** 2, axis=1)
        errs[order] = e
    assert errs[2] < 0.5 * errs[1]


def test_planar_part_with_its_own_origin_is_rank_deficient():
    # a flat patch whose origin is the centroid of its own samples: every xi lies in one plane through
    # 0, so the linear Gram matrix is singular; the error names the part and the fix
    model = gen.box(divisions=1)
    samples = model_samples(model)
    with pytest.raises(SmemError) as err:
        build_fit(model.parts, samples, np.arange(6), 1)
    msg = str(err.value)
    assert "part 0 ('xmin')" in msg and "rank deficient" in msg
    assert "kinematics.origins" in msg and "single" in msg
    ratios = linear_rank_ratios(samples, np.arange(6), part_lengths(model.parts))
    assert np.all(ratios == 0.0)
    # sharing one origin (the box centre, off every face's plane) is full rank
    ratios = linear_rank_ratios(samples, np.zeros(6, int), part_lengths(model.parts))
    assert np.all(ratios > 0.1)


def test_pi_structure_couples_only_parts_that_share_an_origin():
    # column blocks of parts with another origin stay empty (Pi couples only parts that share an origin)
    model = gen.slab_beam(slabs=2, degree=1)
    samples = model_samples(model)
    po = np.array([0, 0, 0, 0, 1, 1, 1, 1, 0, 1])
    fit = build_fit(model.parts, samples, po, 2)
    off = model.offsets()
    Pi = fit.Pi.toarray()
    for p in range(len(model.parts)):
        rows = Pi[fit.coefficient_rows(p)]
        for q_ in range(len(model.parts)):
            block = rows[:, off[q_]:off[q_ + 1]]
            if po[q_] != po[p]:
                assert not block.any()
    # translation rows are area averages: they sum to one over the control points
    np.testing.assert_allclose(Pi[fit.origin_row(0)].sum(), 1.0, atol=1e-14)
    assert sp.issparse(fit.Pi)


def test_bad_order_is_a_clear_error():
    with pytest.raises(SmemError, match="kinematics.order"):
        n_monomials(3)
