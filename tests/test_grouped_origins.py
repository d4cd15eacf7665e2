"""Shared fits and the ``grouped`` origins beyond the slab cantilever (docs/convergence.md, "Generality").

Every expected value comes from mathematics: a rigid or affine map of the control points must be
reproduced exactly by the deformation map (the weights are a partition of unity and every origin's
polynomial reproduces affine maps), also where the samples leave a quadratic direction undetermined
(a cylinder, a sphere); a quadratic displacement must be reproduced where each origin's samples
determine a quadratic; a planar part alone cannot determine an affine fit; the least-squares fit is
unique where it is determined; the slabs of a slab beam are its cells whichever way it is turned.
The full study is benchmarks/convergence/generality.py.
"""
from pathlib import Path

import numpy as np
import pytest

from smem_core.errors import SmemError
from smem_core.geometry import Model
from smem_core.kinematics.shared_fit import build_shared_fit
from smem_core.pipeline import build, build_from_parts
from smem_core.scene import load_scene
from smem_core.testing import control_points_for, make_stage, quadratic_displacement
from smem_plugins.geometry import generators
from smem_plugins.geometry.nurbs import NurbsSurface
from smem_plugins.origins.grouped import fit_ranks
from small_scenes import refit

ROOT = Path(__file__).resolve().parents[1]

RNG = np.random.default_rng(11)
SMOOTH = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}


def _rotation():
    Q, R = np.linalg.qr(RNG.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def _assert_affine_exact(km):
    """x and F of the deformation map at the quadrature points under a rigid and a general affine map."""
    X = km.quadrature_points
    size = km.rest.size
    t = RNG.normal(size=3) * size
    for A in (_rotation(), _rotation() @ np.diag([1.3, 0.8, 1.1]) + 0.2 * RNG.normal(size=(3, 3))):
        q = km.q0 @ A.T + t
        np.testing.assert_allclose(km.deform(q), X @ A.T + t, atol=1e-9 * size)
        np.testing.assert_allclose(km.deformation_gradient(q), np.broadcast_to(A, (len(X), 3, 3)), atol=1e-8)


def _turned(model, R):
    return Model(parts=[NurbsSurface(p.degrees, p.knots, p.grid @ R.T, p.weights, p.name) for p in model.parts],
                 source="turned")


def _origins(km, kind: str) -> np.ndarray:
    """(P,) part -> origin of the registered origins stage ``kind`` on km's weights and quadrature."""
    stage = make_stage("origins", {"type": kind})
    return stage.assign(km.rest, km.weights, km.quadrature.points, km.quadrature.volumes).part_origin


def _with(km, origins: str, fit: str = "shared"):
    return refit(km, fit, part_origin=_origins(km, origins), local=fit == "shared_local")


# ---------------------------------------------------------------------------------------------- the mug
@pytest.fixture(scope="module")
def mug():
    """The mug scene's model (a closed cylinder and an unjoined torus handle), smooth weights."""
    model = load_scene(ROOT / "scenes" / "mug.json").stage("geometry").load()
    return build_from_parts(model, weighting=SMOOTH, origins="flow",
                            quadrature={"type": "raycast", "grid": [8, 8], "points_per_interval": 2})


@pytest.mark.parametrize("origins", ["flow", "grouped", "box_cells"])
def test_shared_fit_reproduces_rigid_and_affine_motions_on_the_mug(mug, origins):
    # the mug's cylinder alone satisfies x^2 + y^2 = r^2: a quadratic direction its samples do not see
    _assert_affine_exact(_with(mug, origins))


def test_grouped_origins_on_the_mug_keep_the_closed_body_and_the_handle_apart(mug):
    # body_side (a cylinder: rank 9 of 10) needs its caps; the closed body determines a quadratic,
    # the torus handle alone does too
    lab = dict(zip([p.name for p in mug.model.parts], _origins(mug, "grouped").tolist()))
    assert lab["body_side"] == lab["body_top"] == lab["body_bottom"] != lab["handle"]
    km = _with(mug, "grouped")
    assert km.report["fit"]["dropped_directions"] == 0


# ---------------------------------------------------------------------------------------------- planes
def test_planar_part_alone_cannot_determine_an_affine_fit():
    # one face of an axis-aligned box (x = 0.1): 1 and xi_x are dependent on its samples, whose x is 0.1
    # up to rounding (1e-17); that rounding noise must not pass for an independent column
    face = generators.box([0.1, 0.2, 0.3], [1.1, 0.9, 1.7], degree=2).parts[0]
    samples = [face.sample("gauss_legendre", 1)]
    assert np.ptp(samples[0].points[:, 0]) < 1e-15
    with pytest.raises(SmemError, match="affine fit is not determined"):
        build_shared_fit([face], samples, np.array([0]), 2)


def test_per_part_origins_with_a_shared_fit_are_refused_on_a_turned_box():
    box = _turned(generators.box([0, 0, 0], [1, 0.7, 1.3], degree=2), _rotation())
    with pytest.raises(SmemError, match="affine fit is not determined"):
        build_from_parts(box, weighting=SMOOTH, origins="per_part", fit="shared",
                         quadrature={"type": "raycast", "grid": [6, 6]})


# ---------------------------------------------------------------------------------------------- sphere
def test_shared_fit_on_a_sphere_drops_only_the_quadratic_direction_and_stays_exact():
    # on a sphere x^2 + y^2 + z^2 - r^2 = 0: one quadratic direction is undetermined; dropping it from
    # the quadratic coefficients only keeps affine maps exact
    km = build_from_parts(generators.sphere(0.8, (0.2, -0.1, 0.3)), weighting=SMOOTH, origins="single",
                          fit="shared", quadrature={"type": "raycast", "grid": [8, 8]})
    assert km.report["fit"]["shared"]["dropped_directions"] == 1
    _assert_affine_exact(km)


# ---------------------------------------------------------------------------------------------- beams
@pytest.fixture(scope="module")
def beams():
    straight = generators.slab_beam(1.0, 0.1, 0.1, 4, 2)
    a = np.radians(30.0)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    q = {"type": "raycast_aligned", "grid": [4, 4], "points_per_interval": 2}
    return {name: build_from_parts(m, weighting=SMOOTH, origins="single", quadrature=q)
            for name, m in (("straight", straight), ("turned", _turned(straight, R)))}


def _slab_labels(model):
    """The cells of a slab beam from its part names: slab k's four faces; each end cap with its slab."""
    n = max(int(p.name.split("_")[0][4:]) for p in model.parts if p.name.startswith("slab"))
    return [int(p.name.split("_")[0][4:]) if p.name.startswith("slab") else (0 if p.name == "end_xmin" else n)
            for p in model.parts]


def _same_partition(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return all(len(set(b[a == x])) == 1 for x in set(a)) and all(len(set(a[b == y])) == 1 for y in set(b))


@pytest.mark.parametrize("which", ["straight", "turned"])
def test_grouped_origins_are_the_slabs_whichever_way_the_beam_is_turned(beams, which):
    km = beams[which]
    assert _same_partition(_origins(km, "grouped"), _slab_labels(km.model))


def test_box_cells_lump_the_turned_beam_into_one_origin(beams):
    # the turned slabs' bounding boxes overlap with positive length on every axis
    assert len(set(_origins(beams["turned"], "box_cells").tolist())) == 1
    assert _same_partition(_origins(beams["straight"], "box_cells"), _slab_labels(beams["straight"].model))


def test_grouped_and_box_cells_give_the_same_fit_on_the_straight_beam(beams):
    # every slab's samples determine a quadratic: the least-squares fit is unique
    a, b = _with(beams["straight"], "box_cells"), _with(beams["straight"], "grouped")
    assert b.report["fit"]["dropped_directions"] == 0
    assert abs(a.Pi - b.Pi).max() <= 1e-10 * abs(a.Pi).max()


@pytest.mark.parametrize("fit", ["shared", "shared_local"])
def test_grouped_origins_reproduce_a_quadratic_displacement_on_the_turned_beam(beams, fit):
    # exact: each slab's four faces determine its quadratic, and the local corrections fit a zero residual
    km = _with(beams["turned"], "grouped", fit)
    q = control_points_for(km, quadratic_displacement)
    X = km.quadrature_points
    np.testing.assert_allclose(km.deform(q), X + quadratic_displacement(X), atol=1e-11)
    _assert_affine_exact(km)


def test_grouped_origins_of_order_one_determine_every_affine_fit(beams):
    # order 1 needs only the affine columns: groups of non-coplanar faces, each of affine rank 4
    km = beams["turned"]
    stage = make_stage("origins", {"type": "grouped", "order": 1})
    labels = stage.assign(km.rest, km.weights, km.quadrature.points, km.quadrature.volumes).part_origin
    assert len(set(labels.tolist())) > 1
    for o in set(labels.tolist()):
        assert fit_ranks(km.samples, np.flatnonzero(labels == o).tolist(), 1)[0] == 4


def test_grouped_origins_from_a_scene():
    # the registered stage through the scene schema. On a box a quadratic vanishing on two faces (x(x - a)
    # or xy) is not zero, one vanishing on any three is divisible by a cubic, so zero: the smallest groups
    # that determine the shared fit are two groups of three faces
    km = build({"geometry": {"type": "box", "lower": [0.0, 0.0, 0.0], "upper": [1.0, 0.5, 0.4], "degree": 2},
                "kinematics": {"origins": {"type": "grouped"}, "fit": "shared", "weights": SMOOTH},
                "quadrature": {"type": "raycast", "grid": [6, 6]}})
    assert km.report["origins"]["strategy"] == "grouped"
    labels = km.fit.part_origin
    assert sorted(np.bincount(labels).tolist()) == [3, 3]
    for o in range(2):
        assert fit_ranks(km.samples, np.flatnonzero(labels == o).tolist(), 2) == (4, 10)
    _assert_affine_exact(km)
