"""Exact NURBS solids: geometry, areas, volumes, orientation, tessellation, closest points, stages."""
import numpy as np
import pytest

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_core.stages import GeometrySource
from smem_core.stages.geometry import SHARED_PARAMS
from smem_plugins.geometry import generators as gen
from smem_plugins.geometry.nurbs import NurbsSurface

C = np.array([0.3, -1.2, 2.5])  # an off-origin centre, so translations are exercised
R, A = 1.3, 0.4  # torus major / minor radius; R is also the sphere radius


def random_params(part: NurbsSurface, m: int = 500, seed: int = 0):
    rng = np.random.default_rng(seed)
    (u0, u1), (v0, v1) = part.domain
    return rng.uniform(u0, u1, m), rng.uniform(v0, v1, m)


def area_and_volume(model: Model, extra: int, rule: str = "gauss_legendre"):
    """Sum of area weights, and the volume (1/3) sum_s a_s X_s . n_s (divergence theorem, div X = 3)."""
    area = vol = 0.0
    for p in model.parts:
        s = p.sample(rule, extra)
        area += s.weights.sum()
        vol += s.weights @ np.einsum("ij,ij->i", s.points, s.normals) / 3.0
    return area, vol


# ------------------------------------------------------------ exact geometry
def test_sphere_points_on_implicit_surface():
    # |X - c| = r for every parameter (exact rational representation)
    (p,) = gen.sphere(R, C).parts
    X = p.evaluate(*random_params(p))
    assert np.allclose(np.linalg.norm(X - C, axis=1), R, rtol=0, atol=1e-12 * R)


def test_torus_points_on_implicit_surface():
    # (sqrt(x^2 + y^2) - R)^2 + z^2 = a^2 about the axis through c
    (p,) = gen.torus(R, A, C).parts
    d = p.evaluate(*random_params(p)) - C
    rho = np.hypot(d[:, 0], d[:, 1])
    assert np.allclose(np.hypot(rho - R, d[:, 2]), A, rtol=0, atol=1e-12 * R)


def test_cylinder_points_on_implicit_surfaces():
    # lateral: x^2 + y^2 = r^2, |z| <= h/2; caps: z = +-h/2, x^2 + y^2 <= r^2
    r, h = 0.7, 2.1
    lateral, top, bottom = gen.cylinder(r, h, C).parts
    d = lateral.evaluate(*random_params(lateral)) - C
    assert np.allclose(np.hypot(d[:, 0], d[:, 1]), r, atol=1e-12)
    assert np.all(np.abs(d[:, 2]) <= h / 2 + 1e-12)
    for cap, z in ((top, h / 2), (bottom, -h / 2)):
        d = cap.evaluate(*random_params(cap)) - C
        assert np.allclose(d[:, 2], z, atol=1e-12) and np.all(np.hypot(d[:, 0], d[:, 1]) <= r + 1e-12)
        # the rim (u = 1 for the top cap, u = 0 for the bottom) is the full circle of radius r
        u_rim = 1.0 if cap is top else 0.0
        rim = cap.evaluate(np.full(50, u_rim), np.linspace(0, 1, 50)) - C
        assert np.allclose(np.hypot(rim[:, 0], rim[:, 1]), r, atol=1e-12)


def test_truncated_sphere_points_on_implicit_surfaces():
    # zone: |X - c| = r with |z| <= h; caps: z = +-h inside the rim circle of radius sqrt(r^2 - h^2)
    r, h = 0.9, 0.5
    zone, top, bottom = gen.truncated_sphere(r, h, C).parts
    d = zone.evaluate(*random_params(zone)) - C
    assert np.allclose(np.linalg.norm(d, axis=1), r, rtol=0, atol=1e-12)
    assert np.all(np.abs(d[:, 2]) <= h + 1e-12)
    rim_r = np.sqrt(r * r - h * h)
    for cap, z, u_rim in ((top, h, 1.0), (bottom, -h, 0.0)):
        d = cap.evaluate(*random_params(cap)) - C
        assert np.allclose(d[:, 2], z, atol=1e-12) and np.all(np.hypot(d[:, 0], d[:, 1]) <= rim_r + 1e-12)
        rim = cap.evaluate(np.full(50, u_rim), np.linspace(0, 1, 50)) - C
        assert np.allclose(np.hypot(rim[:, 0], rim[:, 1]), rim_r, atol=1e-12)
    # the zone's ends are those rims: u = 0 at z = +h, u = 1 at z = -h
    for u, z in ((0.0, h), (1.0, -h)):
        e = zone.evaluate(np.full(50, u), np.linspace(0, 1, 50)) - C
        assert np.allclose(e[:, 2], z, atol=1e-12) and np.allclose(np.hypot(e[:, 0], e[:, 1]), rim_r, atol=1e-12)


# --------------------------------------------------------- areas and volumes
CASES = [
    # (model, exact area, exact volume, extra): textbook formulas for each solid
    (gen.sphere(R, C), 4 * np.pi * R**2, 4 / 3 * np.pi * R**3, 8),
    (gen.torus(R, A, C), 4 * np.pi**2 * R * A, 2 * np.pi**2 * R * A**2, 8),
    (gen.cylinder(0.7, 2.1, C), 2 * np.pi * 0.7 * 2.1 + 2 * np.pi * 0.7**2, np.pi * 0.7**2 * 2.1, 8),
    # zone 2 pi r (2 h) (Archimedes), caps pi (r^2 - h^2) each; V = pi (2 h r^2 - 2 h^3 / 3)
    (gen.truncated_sphere(0.9, 0.5, C), 2 * np.pi * 0.9 * 1.0 + 2 * np.pi * (0.81 - 0.25),
     np.pi * (2 * 0.5 * 0.81 - 2 * 0.125 / 3), 8),
    (gen.box((-1, 0, 2), (0.5, 2, 2.5), 1, 1), 2 * (1.5 * 2 + 2 * 0.5 + 1.5 * 0.5), 1.5 * 2 * 0.5, 0),
    (gen.box((-1, 0, 2), (0.5, 2, 2.5), 3, 2), 2 * (1.5 * 2 + 2 * 0.5 + 1.5 * 0.5), 1.5 * 2 * 0.5, 0),
    (gen.slab_beam(1.0, 0.1, 0.2, 8, 1), 2 * 1.0 * (0.1 + 0.2) + 2 * 0.1 * 0.2, 1.0 * 0.1 * 0.2, 0),
    (gen.slab_beam(2.0, 0.1, 0.1, 5, 2, "z"), 2 * 2.0 * 0.2 + 2 * 0.01, 2.0 * 0.01, 1),
]


@pytest.mark.parametrize("model, area, volume, extra", CASES)
@pytest.mark.parametrize("rule", ["gauss_legendre", "gauss_lobatto"])
def test_area_and_divergence_theorem_volume(model, area, volume, extra, rule):
    # sum of area weights = exact area; (1/3) sum a X.n = exact volume, which also proves n points outward
    a, v = area_and_volume(model, extra + (rule == "gauss_lobatto"), rule)
    assert np.isclose(a, area, rtol=1e-8, atol=0)
    assert np.isclose(v, volume, rtol=1e-8, atol=0)
    assert np.isclose(sum(p.area() for p in model.parts), area, rtol=1e-11)


def test_quadrature_converges_towards_exact_sphere_area():
    # rational surfaces are not integrated exactly by a fixed rule: more points, smaller error
    model = gen.sphere(R)
    errs = [abs(area_and_volume(model, e)[0] / (4 * np.pi * R**2) - 1) for e in (0, 2, 4)]
    assert errs[0] > errs[1] > errs[2]


def test_normals_at_the_poles_are_the_exact_sphere_normals():
    # at the degenerate edges u = 0 and u = 1 (poles) x_u x x_v = 0; the limit normal is +-z
    (p,) = gen.sphere(R, C).parts
    v = np.linspace(0, 1, 7)
    assert np.allclose(p.normals(np.zeros(7), v), [0, 0, 1], atol=1e-12)
    assert np.allclose(p.normals(np.ones(7), v), [0, 0, -1], atol=1e-12)
    # and everywhere the outward radial direction
    u, v = random_params(p, 100)
    assert np.allclose(p.normals(u, v), (p.evaluate(u, v) - C) / R, atol=1e-12)


def test_closed_directions():
    # the sphere's circle direction closes (v = 0 and v = 1 are the same meridian), its meridian does
    # not (the poles differ); the torus closes both ways; a flat face neither
    assert gen.sphere().parts[0].closed() == (False, True)
    assert gen.torus().parts[0].closed() == (True, True)
    assert gen.box().parts[0].closed() == (False, False)


# ------------------------------------------------------------- tessellation
@pytest.mark.parametrize("model", [gen.sphere(R, C), gen.torus(R, A), gen.cylinder(0.7, 2.1), gen.box(divisions=2),
                                   gen.truncated_sphere(0.9, 0.5, C)])
def test_tessellation_orientation_agrees_with_normals(model):
    for p in model.parts:
        t = p.tessellate(4)
        tri = t.vertices[t.triangles]
        tn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        assert np.all(np.linalg.norm(tn, axis=1) > 0)  # degenerate triangles (poles, disk centres) left out
        vn = p.normals(t.params[:, 0], t.params[:, 1])
        for k in range(3):
            assert np.all(np.einsum("ij,ij->i", tn, vn[t.triangles[:, k]]) > 0)
        assert np.allclose(t.basis @ p.control_points, t.vertices)


def test_sphere_tessellation_encloses_nearly_the_sphere_volume():
    # a closed, consistently outward triangle mesh: (1/6) sum det[a, b, c] -> 4/3 pi r^3 from below,
    # with the O(h^2) deficit of an inscribed polyhedron (a quarter per doubling of the resolution)
    (p,) = gen.sphere(R).parts
    deficit = []
    for res in (4, 8, 16):
        t = p.tessellate(res)
        a, b, c = (t.vertices[t.triangles[:, k]] for k in range(3))
        deficit.append(1 - np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6 / (4 / 3 * np.pi * R**3))
    assert 0 < deficit[2] < deficit[1] < deficit[0]
    assert np.allclose(np.array(deficit[:2]) / deficit[1:], 4.0, rtol=0.05)


# --------------------------------------------------------------- slab beam
def test_slab_beam_layout():
    # docs/convergence.md, "Setup": N slabs -> 4 N side faces + 2 end caps
    for slabs, degree in ((8, 1), (3, 2)):
        m = gen.slab_beam(slabs=slabs, degree=degree)
        assert len(m.parts) == 4 * slabs + 2
        assert all(p.degrees == (degree, degree) and p.n_control_points == (degree + 1) ** 2 for p in m.parts)
        assert np.allclose(m.bounding_box(), [[0, -0.05, -0.05], [1, 0.05, 0.05]])
    m = gen.slab_beam(length=2.0, width=0.2, height=0.1, axis="y")  # length along y, width along z
    assert np.allclose(m.bounding_box(), [[-0.05, 0, -0.1], [0.05, 2.0, 0.1]])
    # slab k's side faces lie within x in [k/8, (k+1)/8]
    m = gen.slab_beam()
    for k in range(8):
        for p in m.parts[4 * k:4 * k + 4]:
            box = p.bounding_box()
            assert np.isclose(box[0, 0], k / 8) and np.isclose(box[1, 0], (k + 1) / 8)


# ----------------------------------------------------------- closest points
def test_closest_points_on_sphere_along_exact_normal():
    # X = c + (r + d) n with |d| < r has the unique foot c + r n
    rng = np.random.default_rng(3)
    n = rng.normal(size=(600, 3))
    n[:5] = [0, 0, 1]  # on the axis through the poles
    n[5:10] += [0, 0, -50]  # near a pole
    n /= np.linalg.norm(n, axis=1)[:, None]
    d = rng.uniform(-0.9 * R, 2 * R, 600)
    (p,) = gen.sphere(R, C).parts
    Y, uv = p.closest_points(C + (R + d)[:, None] * n)
    assert np.allclose(Y, C + R * n, rtol=0, atol=1e-10 * R)
    assert np.allclose(p.evaluate(uv[:, 0], uv[:, 1]), Y, atol=1e-14)


def _behind_the_pole(rng, m: int) -> np.ndarray:
    """(m, 3) points whose closest point on the polar sector below is its pole: azimuth in [152, 268] deg, z > 0."""
    psi = np.radians(rng.uniform(152.0, 268.0, m))
    rho, z = rng.uniform(0.01 * R, R, m), rng.uniform(0.2 * R, 2.0 * R, m)
    return C + np.stack([rho * np.cos(psi), rho * np.sin(psi), z], 1)


def test_closest_points_on_a_polar_sector_reach_the_pole_or_the_exact_foot():
    # the sector u in [0, 1/6] (polar angle up to theta_0 from the pole), v in [0, 1/6] (azimuth 0..60 deg).
    # On each meridian of azimuth phi, |X - S|^2 = const - 2 R (sin(theta) a + cos(theta) z) with
    # a = (X - C)_h . (cos phi, sin phi) and z = (X - C)_z: where a <= 0 on every meridian of the sector
    # (X's azimuth in [150, 270] deg) and z > 0, the pole is the closest point (many points held there
    # share one degenerate point). Points above the sector inside it have the foot C + R n.
    sector = gen.sphere(R, C).parts[0].split(6, 6)[0]
    rng = np.random.default_rng(6)
    m = 200
    behind = _behind_the_pole(rng, m)
    theta_0 = np.arccos((sector.evaluate(1 / 6, 1 / 12)[0] - C)[2] / R)
    theta, phi = rng.uniform(0.05, 0.95, m) * theta_0, np.radians(rng.uniform(3.0, 57.0, m))
    n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    above = C + R * (1.0 + rng.uniform(0.05, 0.5, m))[:, None] * n
    X = np.concatenate([behind, above])
    expect = np.concatenate([np.repeat([C + [0.0, 0.0, R]], m, axis=0), C + R * n])
    at_pole = np.stack([np.zeros(2 * m), rng.uniform(0.0, 1 / 6, 2 * m)], 1)  # seeds on the pole
    for seeds in (None, at_pole):
        Y, _ = sector.closest_points(X, seeds=seeds)
        assert np.allclose(Y, expect, rtol=0, atol=1e-10 * R)


def test_closest_points_held_at_a_pole_keep_the_seed_azimuth():
    # seeded on the pole (u = 0) of a polar sector, points whose closest point is the pole (see above) are
    # held on u = 0, where v does not move the point: the pole is returned with the seed's v unchanged
    # (Newton does not wander along the degenerate parameter)
    sector = gen.sphere(R, C).parts[0].split(6, 6)[0]
    rng = np.random.default_rng(8)
    m = 100
    X = _behind_the_pole(rng, m)
    seeds = np.stack([np.zeros(m), rng.uniform(0.0, 1 / 6, m)], 1)
    Y, uv = sector.closest_points(X, seeds=seeds)
    assert np.allclose(Y, C + [0.0, 0.0, R], rtol=0, atol=1e-12 * R)
    assert np.array_equal(uv, seeds)


def test_closest_points_on_torus_along_exact_normal():
    # tube centre q(t) = c + R (cos t, sin t, 0); X = q + (a + d) n with -a < d has the foot q + a n
    rng = np.random.default_rng(4)
    t, s = rng.uniform(0, 2 * np.pi, (2, 600))
    n = np.stack([np.cos(s) * np.cos(t), np.cos(s) * np.sin(t), np.sin(s)], 1)
    q = C + R * np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    d = rng.uniform(-0.9 * A, 2 * A, 600)
    (p,) = gen.torus(R, A, C).parts
    Y, _ = p.closest_points(q + (A + d)[:, None] * n)
    assert np.allclose(Y, q + A * n, rtol=0, atol=1e-10 * R)


def test_closest_points_on_cylinder_cap_off_the_rim():
    # the closest point of a disk to X is X's projection, pulled radially back onto the rim if outside
    r, h = 0.7, 2.1
    _, top, _ = gen.cylinder(r, h).parts
    rng = np.random.default_rng(5)
    X = rng.uniform([-1.5, -1.5, h / 2 - 0.5], [1.5, 1.5, h / 2 + 0.5], size=(300, 3))
    rho = np.hypot(X[:, 0], X[:, 1])
    scale = np.minimum(1.0, r / rho)
    expect = np.stack([X[:, 0] * scale, X[:, 1] * scale, np.full(300, h / 2)], 1)
    Y, _ = top.closest_points(X)
    assert np.allclose(Y, expect, atol=1e-10)


# ------------------------------------------------------------ bad input, stages
@pytest.mark.parametrize(
    "call, text",
    [
        (lambda: gen.sphere(-1.0), "radius"),
        (lambda: gen.torus(1.0, 1.5), "minor radius must be < major"),
        (lambda: gen.cylinder(0.5, 0.0), "height"),
        (lambda: gen.box((0, 0, 0), (1, 0, 1)), "upper must exceed lower"),
        (lambda: gen.box(divisions=0), "divisions"),
        (lambda: gen.slab_beam(slabs=2.5), "slabs"),
        (lambda: gen.slab_beam(axis="w"), "axis must be one of"),
        (lambda: gen.sphere(1.0, (0, 0)), "center"),
        (lambda: gen.truncated_sphere(1.0, 1.0), "half height must be < radius"),
    ],
)
def test_generators_reject_bad_input(call, text):
    with pytest.raises(GeometryError, match=text):
        call()


def test_generator_sources_declare_every_argument():
    expected = {"sphere": gen.sphere, "torus": gen.torus, "cylinder": gen.cylinder, "tube": gen.tube, "box": gen.box,
                "slab_beam": gen.slab_beam, "creature": gen.creature, "torus_arc": gen.torus_arc,
                "truncated_sphere": gen.truncated_sphere}
    assert [c.type for c in gen.GENERATOR_SOURCES] == list(expected)
    for cls in gen.GENERATOR_SOURCES:
        assert issubclass(cls, GeometrySource) and cls.kind == "geometry" and cls.doc()
        fn = expected[cls.type]
        names = fn.__code__.co_varnames[: fn.__code__.co_argcount]
        own = {k: v for k, v in cls.params.items() if k not in SHARED_PARAMS}  # every source has the placement ones
        assert list(cls.params) == list(names) + list(SHARED_PARAMS)
        for name, prm in own.items():
            assert not prm.required and prm.doc
            assert prm.default == pytest.approx(fn.__defaults__[names.index(name)])
        schema = cls.schema()
        assert schema["properties"]["type"]["const"] == cls.type
        model = cls.from_config({"type": cls.type}).load()
        default = fn()
        assert isinstance(model, Model) and len(model.parts) == len(default.parts)
        assert np.array_equal(model.control_points(), default.control_points())
    m = gen.GENERATOR_SOURCES[5].from_config({"slabs": 3, "degree": 2}).load()
    assert len(m.parts) == 14 and m.parts[0].degrees == (2, 2)
