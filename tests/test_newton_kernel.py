"""The compiled closest-point Newton iterations against the numpy path and against the exact sphere projection."""
import numpy as np
import pytest

from smem_plugins.geometry.generators import cylinder, sphere
from smem_plugins.geometry.nurbs import newton_kernel, surface
from smem_plugins.geometry.nurbs.surface import _newton_closest, _ParamBox, newton_closest
from test_nurbs_surface import random_surface

CENTER = np.array([0.3, -0.2, 0.1])
RADIUS = 0.7


@pytest.fixture(autouse=True)
def kernel_for_every_batch(monkeypatch):
    monkeypatch.setattr(surface, "KERNEL_MIN_POINTS", 1)


def seeds_with_edges(surf, m: int, rng) -> np.ndarray:
    """(m, 2) random parameters, a third of them on or within 1e-9 ... 1e-3 of the domain's bounds."""
    (u0, u1), (v0, v1) = surf.domain
    x = np.stack([rng.uniform(u0, u1, m), rng.uniform(v0, v1, m)], 1)
    edge = rng.random(m) < 1 / 3
    axis = rng.integers(0, 2, m)
    lo, hi = np.array([u0, v0]), np.array([u1, v1])
    inset = np.where(rng.random(m) < 0.5, 0.0, 10.0 ** rng.uniform(-9, -3, m)) * (hi - lo)[axis]
    at = np.where(rng.random(m) < 0.5, lo[axis] + inset, hi[axis] - inset)
    x[edge, axis[edge]] = at[edge]
    return x


def query_points(m: int, rng, scale: float) -> np.ndarray:
    """(m, 3) points around the sphere: inside, near the surface, outside, and on its axis (over the poles)."""
    dirs = rng.normal(size=(m, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs[: m // 10] = [0.0, 0.0, 1.0] * np.sign(rng.normal(size=(m // 10, 1)))
    return CENTER + dirs * RADIUS * rng.uniform(0.3, scale, (m, 1))


def patches():
    ball = sphere(RADIUS, CENTER).parts[0]
    return {"sphere": ball, "sphere piece at a pole": ball.split(3, 4)[0],
            "cylinder side": cylinder(0.4, 1.2, CENTER).parts[0], "wavy degree (3, 2)": random_surface(3)}


@pytest.mark.parametrize("name", list(patches()))
def test_kernel_reproduces_the_numpy_iterations(name):
    surf = patches()[name]
    rng = np.random.default_rng(7)
    m = 400
    X = query_points(m, rng, 2.0) if "wavy" not in name else rng.uniform(-0.5, 2.5, (m, 3))
    x0 = seeds_with_edges(surf, m, rng)
    got = newton_closest(surf, X, x0.copy())
    want = _newton_closest(surf, X, x0.copy())
    # the same operations in the same order (taichi without fast math): equal to the last bit
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("name", list(patches()))
def test_kernel_evaluation_is_the_numpy_evaluation(name):
    surf = patches()[name]
    rng = np.random.default_rng(5)
    x = seeds_with_edges(surf, 500, rng)
    x[:4] = [[a, b] for a in surf.domain[0] for b in surf.domain[1]]  # the domain's corners (the last span)
    got = newton_kernel.evaluate_kernel(surf._pw, surf.knots, surf.degrees, x)
    np.testing.assert_array_equal(got, surf.evaluate(x[:, 0], x[:, 1]))  # the same sums in the same order


def test_pole_points_escape_in_the_kernel_as_in_numpy(monkeypatch):
    # points over the poles of a sphere piece, seeded on the pole: Newton cannot move them along the pole
    # edge, and the numpy path escapes (surface._escape); the kernel runs the same escape itself
    piece = sphere(RADIUS, CENTER).parts[0].split(3, 4)[0]
    rng = np.random.default_rng(3)
    m = 200
    X = CENTER + RADIUS * np.column_stack([rng.uniform(-0.5, 0.5, (m, 2)), rng.uniform(1.2, 2.0, m)])
    x0 = np.column_stack([np.full(m, piece.domain[0][0]), rng.uniform(*piece.domain[1], m)])
    escaped = []
    escape = surface._escape
    monkeypatch.setattr(surface, "_escape", lambda s, x, *a: escaped.append(len(x)) or escape(s, x, *a))
    want = _newton_closest(piece, X, x0.copy())
    assert sum(escaped) > m // 4  # the case is the escape's
    box = _ParamBox(piece)
    bounds = np.concatenate([box.lo, box.hi, box.periodic.astype(float)])
    got, status = newton_kernel.newton_closest_kernel(piece._pw, piece.knots, piece.degrees, bounds, X, x0)
    assert np.all(status == newton_kernel.DONE)
    np.testing.assert_array_equal(got, want)


def test_kernel_closest_points_on_a_sphere_are_the_radial_projections():
    # the closest point of X on a sphere is c + R (X - c) / |X - c| (independent of the parametrisation)
    ball = sphere(RADIUS, CENTER).parts[0]
    rng = np.random.default_rng(11)
    m = 300
    dirs = rng.normal(size=(m, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    X = CENTER + dirs * RADIUS * rng.uniform(0.5, 2.0, (m, 1))
    Y, _ = ball.closest_points(X)  # seeded from a grid on the surface, then the kernel
    np.testing.assert_allclose(Y, CENTER + RADIUS * dirs, rtol=0, atol=1e-12 * RADIUS)
