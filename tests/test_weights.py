"""Blending weights: ramps, normalisation, the QP, ray-cast distance weights and their gradients."""
import numpy as np
import pytest

from smem_core.errors import SmemError
from smem_core.kinematics.proximity import proximity
from smem_core.kinematics.rest import build_rest_geometry
from smem_core.kinematics.weights import (
    blend,
    distance_weights,
    drop_small,
    normalise_closed_form,
    ramp_linear,
    ramp_smoothstep,
    smooth_min,
)
from smem_core.pipeline import build_from_parts
from smem_plugins.geometry import generators as gen
from smem_plugins.weighting import RaycastLinearWeights, RaycastQPWeights, RaycastSmoothWeights
from smem_plugins.weighting.qp import solve_weight_qps

RNG = np.random.default_rng(3)


def rest_of(model, resolution=6):
    return build_rest_geometry(model, [p.sample("gauss_legendre", 1) for p in model.parts], resolution)


def interior_grid(lower, upper, n, margin=0.1):
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    m = margin * (hi - lo)
    axes = [np.linspace(a + e, b - e, n) for a, b, e in zip(lo, hi, m)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


# ---------------------------------------------------------------- ramps and the normalisation
def test_smooth_min_is_c1_and_equals_min_outside_its_band():
    b, width = 1.0, 0.2
    a = np.linspace(0.5, 1.5, 2001)
    m, dm = smooth_min(a, b, width)
    outside = np.abs(a - b) >= width
    np.testing.assert_allclose(m[outside], np.minimum(a, b)[outside])
    # derivative against central differences, and continuity of the derivative at the band edges
    h = 1e-6
    fd = (smooth_min(a + h, b, width)[0] - smooth_min(a - h, b, width)[0]) / (2 * h)
    keep = np.abs(np.abs(a - b) - width) > 2 * h
    np.testing.assert_allclose(dm[keep], fd[keep], atol=1e-8)
    for edge in (b - width, b + width):
        lo, hi = smooth_min(np.array([edge - 1e-9, edge + 1e-9]), b, width)[1]
        assert abs(lo - hi) < 1e-8
    assert np.all(m <= np.minimum(a, b)) and np.all(m >= np.minimum(a, b) - width / 4)
    m_inf, dm_inf = smooth_min(np.array([np.inf]), b, width)
    assert m_inf[0] == b and dm_inf[0] == 0.0


@pytest.mark.parametrize("ramp", [ramp_linear, ramp_smoothstep])
def test_ramps_and_their_derivatives(ramp):
    t = np.linspace(0.0, 1.5, 301)
    th, dth = ramp(t)
    assert th[0] == 1.0 and np.all(th[t >= 1] == 0) and np.all((th >= 0) & (th <= 1))
    h = 1e-7
    fd = (ramp(t + h)[0] - ramp(t - h)[0]) / (2 * h)
    keep = (np.abs(t - 1) > 2 * h) & (t > 2 * h)
    np.testing.assert_allclose(dth[keep], fd[keep], atol=1e-6)
    if ramp is ramp_smoothstep:  # C1 at t = 1: the derivative vanishes from both sides
        assert abs(ramp(np.array([1 - 1e-9]))[1][0]) < 1e-7


def test_distance_weight_gradient_chain_rule():
    # theta(d(X), h(X)) with d, h linear in X: compare with central differences of the composition
    n = 50
    X = RNG.uniform(-1, 1, (n, 3))
    gd, gh = RNG.normal(size=(n, 3)), RNG.normal(size=(n, 3))
    d0, h0 = RNG.uniform(0.1, 0.5, n), RNG.uniform(0.3, 1.5, n)
    alpha = 0.9
    for smooth in (0.0, 0.3):
        ramp = "linear" if smooth == 0 else "smoothstep"

        def theta(Y):
            dd = d0 + np.einsum("ij,ij->i", gd, Y - X)
            hh = h0 + np.einsum("ij,ij->i", gh, Y - X)
            return distance_weights(dd, gd, hh, gh, alpha, ramp=ramp, smooth_width=smooth)

        _, g = theta(X)
        eps = 1e-7
        fd = np.stack([(theta(X + eps * e)[0] - theta(X - eps * e)[0]) / (2 * eps) for e in np.eye(3)], 1)
        th = theta(X)[0]
        t = d0 / np.minimum(h0, alpha)
        smooth_pts = (np.abs(t - 1) > 1e-3) & (np.abs(h0 - alpha) > 1e-3)
        np.testing.assert_allclose(g[smooth_pts], fd[smooth_pts], atol=1e-6)
        assert np.all(th >= 0) and np.all(th <= 1)


def test_closed_form_normalisation_and_threshold_gradients():
    # w = theta / sum(theta) with theta linear in X: gradient against central differences, then the
    # threshold's renormalisation (quotient rule) likewise
    k, per = 30, 4
    point = np.repeat(np.arange(k), per)
    X = RNG.uniform(size=(k, 3))
    base, slope = RNG.uniform(0.05, 1.0, k * per), RNG.normal(size=(k * per, 3)) * 0.1

    def weights(Y, tau):
        th = base + np.einsum("ij,ij->i", slope, Y[point] - X[point])
        w, gw, _ = normalise_closed_form(k, point, th, slope)
        keep, w2, gw2 = drop_small(k, point, w, gw, tau)
        return w2, gw2

    for tau in (0.0, 0.12):
        w, g = weights(X, tau)
        np.testing.assert_allclose(np.bincount(point, weights=w), 1.0, atol=1e-14)
        eps = 1e-7
        fd = np.stack([(weights(X + eps * e, tau)[0] - weights(X - eps * e, tau)[0]) / (2 * eps)
                       for e in np.eye(3)], 1)
        ok = np.abs(w - tau) > 1e-4  # away from the threshold's jump
        np.testing.assert_allclose(g[ok], fd[ok], atol=1e-6)


@pytest.mark.parametrize("batch", [1, 64])
def test_qp_equals_closed_form(batch):
    # the KKT point of min w^T diag(1/theta) w, sum w = 1 is theta / sum theta, inside 0 <= w <= 1
    k = 40
    counts = RNG.integers(1, 7, k)
    point = np.repeat(np.arange(k), counts)
    theta = RNG.uniform(1e-3, 1.0, point.size)
    w_qp = solve_weight_qps(k, point, theta, batch=batch)
    w_cf, _, _ = normalise_closed_form(k, point, theta, None)
    np.testing.assert_allclose(w_qp, w_cf, atol=1e-8)


def test_blend_falls_back_to_the_nearest_part():
    # points whose every theta vanished get weight 1 on their nearest part, and are counted
    point = np.array([0, 0, 2])
    part = np.array([1, 2, 0])
    w = np.array([0.25, 0.75, 1.0])
    bw = blend(3, 3, point, part, w, np.zeros((3, 3)), np.array([2, 1, 0]), threshold=0.0, cutoff=1.0)
    np.testing.assert_allclose(bw.dense(), [[0, 0.25, 0.75], [0, 1, 0], [1, 0, 0]])
    assert bw.fallback.tolist() == [False, True, False]
    assert bw.report()["fallback_points"] == 1


# ---------------------------------------------------------------- ray-cast weights on real models
def test_proximity_of_a_box_is_exact():
    # unit box, X inside: distance to face p is the distance to its plane, the ray from the foot
    # point crosses the box and leaves through the opposite face at distance 1 (rule "others")
    rest = rest_of(gen.box())
    X = interior_grid([0, 0, 0], [1, 1, 1], 4)
    pr = proximity(rest, X, 2.0)
    assert len(pr) == 6 * len(X)
    axis = np.array([0, 0, 1, 1, 2, 2])[pr.part]
    side = np.array([0, 1, 0, 1, 0, 1])[pr.part]
    x = X[pr.point, axis]
    np.testing.assert_allclose(pr.distance, np.where(side == 0, x, 1 - x), atol=1e-12)
    np.testing.assert_allclose(pr.hit, 1.0, atol=1e-12)


@pytest.mark.parametrize("scheme", [RaycastLinearWeights, RaycastSmoothWeights])
def test_weights_are_a_partition_of_unity(scheme):
    model = gen.box([0, 0, 0], [1, 1.5, 1], degree=2)
    rest = rest_of(model)
    _, w = scheme.from_config({}).prepare(rest, interior_grid([0, 0, 0], [1, 1.5, 1], 6))
    W = w.dense()
    assert np.all(W >= 0) and np.all(W <= 1)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-14)
    assert not w.fallback.any()


def test_weight_is_one_on_a_part_where_the_other_rays_cross_it():
    # a flat slab [0,1]^2 x [0,0.2], cutoff 0.3: on the bottom face, away (> 0.3) from the side faces,
    # only the top face is within reach (d = 0.2 < cutoff); its ray from the foot point straight
    # down meets the bottom face at X itself, so h = d and theta_top = 0: w_bottom = 1 exactly.
    # (Near an edge the adjacent face's ray runs inside the bottom face's plane and does not meet
    # it, so there the paper's rule leaves w_bottom < 1.)
    model = gen.box([0, 0, 0], [1, 1, 0.2], degree=2)
    rest = rest_of(model)
    bottom = [p.name for p in model.parts].index("zmin")
    field = RaycastLinearWeights.from_config({"cutoff": 0.3}).make_field(rest, 0.3)
    g = np.linspace(0.32, 0.68, 5)
    X = np.stack(np.meshgrid(g, g, [0.0], indexing="ij"), -1).reshape(-1, 3)
    w = field.evaluate(X, gradients=False).dense()
    np.testing.assert_allclose(w[:, bottom], 1.0, atol=1e-14)
    # just above the face the top face's weight is positive: the ramp, not a cut
    w_up = field.evaluate(X + [0, 0, 0.05], gradients=False).dense()
    top = [p.name for p in model.parts].index("zmax")
    np.testing.assert_allclose(w_up[:, top], (1 - 0.15 / 0.2) / ((1 - 0.15 / 0.2) + (1 - 0.05 / 0.2)), atol=1e-12)


@pytest.mark.parametrize("scheme", [RaycastLinearWeights, RaycastSmoothWeights])
@pytest.mark.parametrize("name", ["box", "cylinder", "beam"])
def test_analytic_gradients_match_finite_differences_of_the_whole_evaluation(scheme, name):
    # the production gradients are analytic (closest-point Jacobian from the surface's second
    # derivatives, ray-plane differentiation); the other method: central differences of the complete
    # weight evaluation with a step of 1e-6 model sizes
    if name == "box":
        model, lo, hi = gen.box([0, 0, 0], [1, 0.8, 1.2], degree=2), [0, 0, 0], [1, 0.8, 1.2]
    elif name == "cylinder":
        model, lo, hi = gen.cylinder(0.5, 1.0), [-0.3, -0.3, -0.5], [0.3, 0.3, 0.5]
    else:
        model, lo, hi = gen.slab_beam(slabs=3, degree=2), [0, -0.05, -0.05], [1, 0.05, 0.05]
    rest = rest_of(model)
    X = interior_grid(lo, hi, 4, margin=0.13) + RNG.uniform(-1e-3, 1e-3, (64, 3))
    field, wa = scheme.from_config({}).prepare(rest, X)
    fd_field = scheme.from_config({"gradient": "finite_difference"}).make_field(rest, field.cutoff)
    wf = fd_field.evaluate(X)
    assert wa.values.nnz == wf.values.nnz
    scale = np.abs(wa.gradients).max()
    assert scale > 0.1  # the weights do vary
    np.testing.assert_allclose(wa.gradients, wf.gradients, atol=1e-7 * max(scale, 1.0))


def test_self_inside_and_others_rules_on_a_cylinder_match_hand_computed_weights():
    # cylinder R = 0.5, height 1, cutoff 0.6; X in the mid-plane at radius r. Caps: d = 0.5, the
    # vertical ray from the cap's foot point meets the other cap at h = 1, theta = 1 - 0.5 / 0.6.
    # Lateral surface: the horizontal ray from its foot point meets only the lateral surface again;
    # rule "self_inside": theta = 1; rule "others": h = inf, theta = 1 - (0.5 - r) / 0.6.
    model = gen.cylinder(0.5, 1.0)
    rest = rest_of(model, resolution=12)
    r = np.linspace(0.05, 0.4, 6)
    ang = np.linspace(0.1, 5.0, 6)
    X = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(6)], 1)
    th_cap = 1 - 0.5 / 0.6
    for rule, th_lat in (("self_inside", np.ones(6)), ("others", 1 - (0.5 - r) / 0.6)):
        field = RaycastLinearWeights.from_config({"rule": rule, "cutoff": 0.6}).make_field(rest, 0.6)
        w = field.evaluate(X).dense()
        S = th_lat + 2 * th_cap
        np.testing.assert_allclose(w[:, 0], th_lat / S, atol=1e-10)
        np.testing.assert_allclose(w[:, 1], th_cap / S, atol=1e-10)
        np.testing.assert_allclose(w[:, 2], th_cap / S, atol=1e-10)


def test_points_out_of_reach_fall_back_to_the_nearest_part():
    # sphere, cutoff 0.05: points deeper than the cutoff have no part within reach
    rest = rest_of(gen.sphere(1.0))
    X = RNG.uniform(-0.5, 0.5, (50, 3))
    _, w = RaycastLinearWeights.from_config({"cutoff": 0.05}).prepare(rest, X)
    assert w.fallback.all() and w.report()["fallback_points"] == 50
    np.testing.assert_allclose(w.dense(), 1.0)
    np.testing.assert_allclose(w.gradients, 0.0)


def test_target_nonzeros_bisection_reaches_the_target():
    model = gen.box(divisions=2)
    rest = rest_of(model)
    X = interior_grid([0, 0, 0], [1, 1, 1], 7)
    target = 0.3
    field, w = RaycastLinearWeights.from_config({"target_nonzeros": target}).prepare(rest, X)
    assert w.nonzero_fraction() >= target
    # a slightly smaller cutoff falls short: the bisection found the smallest cutoff that reaches it
    smaller = RaycastLinearWeights.from_config({}).make_field(rest, field.cutoff * (1 - 1e-6))
    assert smaller.evaluate(X, gradients=False).nonzero_fraction() < target
    assert field.report()["cutoff_source"] == "target_nonzeros"


def test_qp_scheme_equals_the_closed_form_on_a_model():
    model = gen.box([0, 0, 0], [1, 1, 2])
    rest = rest_of(model)
    X = interior_grid([0, 0, 0], [1, 1, 2], 5)
    _, w_cf = RaycastLinearWeights.from_config({}).prepare(rest, X)
    _, w_qp = RaycastQPWeights.from_config({}).prepare(rest, X)
    np.testing.assert_allclose(w_qp.dense(), w_cf.dense(), atol=1e-8)
    np.testing.assert_allclose(w_qp.gradients, w_cf.gradients, atol=1e-8)


def test_a_cutoff_that_leaves_a_part_without_weight_is_an_error():
    # beam: with a tiny cutoff every point falls back to its nearest part; the end caps are never
    # the nearest (the side faces are closer than 0.05 to every point), so they would move nothing
    model = gen.slab_beam(slabs=2)
    with pytest.raises(SmemError) as err:
        build_from_parts(model, order=1, origins="single", weighting={"type": "raycast_linear", "cutoff": 1e-4},
                         quadrature={"type": "raycast", "grid": [4, 4], "points_per_interval": 4})
    msg = str(err.value)
    assert "end_xmin" in msg and "end_xmax" in msg
    assert "kinematics.weights.cutoff" in msg


def test_bad_weighting_configuration_names_the_parameter():
    model = gen.box()
    quad = {"type": "raycast", "grid": [4, 4]}
    with pytest.raises(SmemError, match="kinematics.weights.*cutof"):
        build_from_parts(model, origins="single", weighting={"type": "raycast_linear", "cutof": 0.1}, quadrature=quad)
    with pytest.raises(SmemError, match="kinematics.weights.*raycast_linear"):
        build_from_parts(model, origins="single", weighting={"type": "nope"}, quadrature=quad)
    with pytest.raises(SmemError, match="target_nonzeros"):
        build_from_parts(model, origins="single", weighting={"type": "raycast_linear", "target_nonzeros": 0.1},
                         quadrature=quad)


# ---------------------------------------------------------------- per-part cutoff
def _box_with_a_strip(strip=0.01):
    """The unit box with its face x = 1 split into a patch z in [0, 1 - strip] and a strip z in [1 - strip, 1]."""
    from smem_core.geometry import Model

    parts = [p for p in gen.box().parts if p.name != "xmax"]
    parts.append(gen.flat_patch([1, 0, 0], [0, 1, 0], [0, 0, 1 - strip], name="xmax_main"))
    parts.append(gen.flat_patch([1, 0, 1 - strip], [0, 1, 0], [0, 0, strip], name="xmax_strip"))
    return Model(parts=parts, source="test:box_with_strip")


# grid 8 x 8, 4 Gauss points per ray: the points nearest the strip (x = 0.9306, z = 0.9375) are
# sqrt(0.0694^2 + 0.0525^2) = 0.087 from it; every face is within 0.0694. cutoff_scale 0.055 times the
# median part diagonal sqrt(2) gives alpha = 0.0778: every part but the strip is in reach.
STRIP_QUAD = {"type": "raycast", "grid": [8, 8], "points_per_interval": 4}


def test_a_part_left_without_weight_gets_its_own_wider_cutoff():
    model = _box_with_a_strip()
    strip = [p.name for p in model.parts].index("xmax_strip")
    # with that cutoff given by the scene the strip is refused, as before
    with pytest.raises(SmemError, match="xmax_strip"):
        build_from_parts(model, order=1, origins="single", quadrature=STRIP_QUAD,
                         weighting={"type": "raycast_linear", "cutoff": 0.055 * np.sqrt(2)})
    km = build_from_parts(model, order=1, origins="single", quadrature=STRIP_QUAD,
                          weighting={"type": "raycast_linear", "cutoff_scale": 0.055})
    alpha = 0.055 * np.sqrt(2)
    assert km.field.cutoff == pytest.approx(alpha)
    widened = km.report["weight_field"]["widened_parts"]
    assert [w["part"] for w in widened] == [strip]
    # its own cutoff: 1.5 times its distance to the nearest quadrature point (0.087 by hand, above)
    assert widened[0]["cutoff"] == pytest.approx(1.5 * np.hypot(1 - 0.930568, 1 - 0.01 - 0.9375), rel=1e-3)
    W = km.weights.dense()
    assert W[:, strip].max() > 0
    # the other parts: their weights with the model-wide cutoff alone, wherever the strip has none, and
    # in the same proportions where it has some
    base = RaycastLinearWeights.from_config({}).make_field(km.rest, alpha).evaluate(km.quadrature.points)
    B = base.dense()
    assert B[:, strip].max() == 0
    none = W[:, strip] == 0
    np.testing.assert_allclose(W[none], B[none], atol=1e-12)
    some = ~none & ~base.fallback
    assert some.sum() >= 8  # the strip's own cutoff reaches a row of points
    others = np.delete(np.arange(len(model.parts)), strip)
    rest_sum = W[some][:, others].sum(axis=1, keepdims=True)
    np.testing.assert_allclose(W[some][:, others], B[some][:, others] * rest_sum, atol=1e-9)
