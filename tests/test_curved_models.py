"""Curved models: refinement by knot insertion, cells on curved surfaces, weight rays across curved rims,
and the kernel error term.

Expected values come from mathematics (the exact surfaces, chord lengths of a circle, the algebra of the
kernel projection), never from the code under test.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from smem_core.errors import GeometryError
from smem_core.refinement import refine_model
from smem_plugins.geometry.generators import cylinder, sphere, torus


# ---------------------------------------------------------------- refinement
@pytest.mark.parametrize("make", [lambda: cylinder(0.5, 1.0), lambda: sphere(1.0), lambda: torus(1.0, 0.25)])
def test_split_pieces_are_the_surface_exactly_and_tile_its_domain(make):
    model = make()
    part = model.parts[0]
    pieces = part.split(3, 2)
    assert len(pieces) == 6
    rng = np.random.default_rng(1)
    area = 0.0
    for piece in pieces:
        (u0, u1), (v0, v1) = piece.domain
        u = u0 + (u1 - u0) * rng.random(50)
        v = v0 + (v1 - v0) * rng.random(50)
        np.testing.assert_allclose(piece.evaluate(u, v), part.evaluate(u, v), atol=1e-13 * part.iso_lengths()[0])
        area += piece.area()
    assert area == pytest.approx(part.area(), rel=1e-10)
    doms = sorted(p.domain for p in pieces)
    assert doms[0][0][0] == part.domain[0][0] and doms[-1][0][1] == part.domain[0][1]


def test_refine_model_counts_and_reports_parts_and_dofs():
    model = cylinder(0.05, 1.0)
    out, rep = refine_model(model, {"u": 8, "parts": ["lateral"]})
    assert [p.name for p in out.parts][:2] == ["lateral[0,0]", "lateral[1,0]"]
    assert len(out.parts) == 10  # 8 segments and the two caps
    # each segment keeps the 3 x 9 net of the lateral patch (a biquadratic split at its single span)
    assert rep == {"before": {"parts": 3, "dofs": 243}, "after": {"parts": 10, "dofs": 3 * (8 * 27 + 2 * 27)}}
    # by length: the lateral surface is 1 m long along u, its rim 2 pi 0.05 = 0.314 m along v
    by_length, _ = refine_model(model, {"length": 0.25, "parts": ["lateral"]})
    assert len(by_length.parts) == 4 * 2 + 2
    assert refine_model(model, None) == (model, None)


def test_refine_names_what_it_cannot_do():
    with pytest.raises(GeometryError, match=r"does not have; its parts are 'cap_bottom', 'cap_top', 'lateral'"):
        refine_model(cylinder(), {"u": 2, "parts": ["side"]})


def test_a_scene_refines_its_model_and_smem_info_reports_dofs_before_and_after(tmp_path, capsys):
    from smem_core.cli import main

    scene = {"geometry": {"type": "cylinder", "radius": 0.05, "height": 1.0, "refine": {"u": 4, "parts": ["lateral"]}}}
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    assert main(["info", str(path), "--json", "--no-preprocess"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["refinement"] == {"before": {"parts": 3, "dofs": 243}, "after": {"parts": 6, "dofs": 486}}
    assert info["dofs"] == 486


# ---------------------------------------------------------------- cells on curved surfaces
def test_curved_null_tells_an_irreducible_quadric_from_a_plane_pair():
    from smem_plugins.origins.grouped import curved_null

    # coefficients of [1, x, y, z, x^2, y^2, z^2, xy, yz, xz]
    cylinder_eq = np.array([-0.25, 0, 0, 0, 1, 1, 0, 0, 0, 0])  # x^2 + y^2 - r^2
    sphere_eq = np.array([-1.0, 0, 0, 0, 1, 1, 1, 0, 0, 0])
    plane_pair = np.array([0.01, 0, -0.1, -0.1, 0, 0, 0, 0, 1, 0])  # (y - 0.1)(z - 0.1)
    assert curved_null(cylinder_eq) and curved_null(sphere_eq)
    assert not curved_null(plane_pair)


def test_grouped_gives_each_segment_of_a_refined_cylinder_its_own_origin():
    from smem_core.pipeline import build

    km = build({"geometry": {"type": "cylinder", "radius": 0.05, "height": 1.0,
                             "refine": {"u": 6, "parts": ["lateral"]}}})
    names = [p.name for p in km.model.parts]
    origin = dict(zip(names, km.fit.part_origin.tolist()))
    segments = [origin[f"lateral[{i},0]"] for i in range(6)]
    assert len(set(segments)) == 6  # one origin per segment
    # the flat caps determine no affine fit alone: each joins the segment it closes
    assert origin["cap_top"] == origin["lateral[0,0]"] and origin["cap_bottom"] == origin["lateral[5,0]"]


# ---------------------------------------------------------------- weight rays across a curved rim
def test_the_ray_from_a_shared_curved_rim_reaches_the_opposite_wall():
    # cylinder r = 0.5 cut at z = 0 into two bands; X inside the upper band. The closest point of the lower
    # band is on the shared rim, y = 0.5 (cos theta, sin theta, 0); the ray from y through X meets the far wall after
    # h = 5 d (the ray's x falls by 1 over a length d / 0.2). Before the fix the ray started on the exact circle,
    # outside the upper band's polygon, and met it at once (h ~ 0).
    from smem_core.kinematics.proximity import proximity
    from smem_core.kinematics.rest import build_rest_geometry

    model, _ = refine_model(cylinder(0.5, 1.0), {"u": 2, "parts": ["lateral"]})
    samples = [p.sample("gauss_legendre", 1) for p in model.parts]
    rest = build_rest_geometry(model, samples, 16)
    theta = 0.05  # between two tessellation vertices (0.098 rad apart), where the polygon lies inside the circle
    X = np.array([[0.3 * np.cos(theta), 0.3 * np.sin(theta), 0.05]])
    prox = proximity(rest, X, 2.0)
    lower = [p.name for p in model.parts].index("lateral[1,0]")
    k = int(np.flatnonzero(prox.part == lower)[0])
    d = np.hypot(0.2, 0.05)
    assert prox.distance[k] == pytest.approx(d, rel=1e-9)
    assert prox.hit[k] == pytest.approx(5 * d, rel=2e-3)


# ---------------------------------------------------------------- the kernel error term
def test_the_kernel_form_keeps_only_what_kernel_motions_remove():
    import scipy.sparse as sp

    from smem_core.kinematics.coupling import kernel_basis, kernel_complement

    rng = np.random.default_rng(3)
    N, nz = 30, 12
    Pi = sp.csr_matrix(rng.standard_normal((nz, N)))
    D = rng.standard_normal((60, N))
    A = sp.csr_matrix(D.T @ D)
    E = kernel_complement(A, Pi)
    K = kernel_basis(Pi)
    assert K.shape == (N, N - nz)
    np.testing.assert_allclose(Pi @ K, 0.0, atol=1e-12)
    # equal to the own error on kernel motions, positive semi-definite
    np.testing.assert_allclose(K.T @ E @ K, K.T @ A @ K, rtol=1e-10, atol=1e-10)
    assert np.linalg.eigvalsh(E).min() > -1e-9 * np.abs(E).max()
    # zero at the best surface of any fit: q* = q - K (K^T A K)^-1 K^T A q minimises the own error over q + ker Pi
    q = rng.standard_normal(N)
    q_best = q - K @ np.linalg.solve(K.T @ A @ K, K.T @ (A @ q))
    np.testing.assert_allclose(E @ q_best, 0.0, atol=1e-9 * np.abs(E @ q).max())
    assert float(q @ E @ q) > 0


def test_the_default_formulation_does_not_depend_on_kappa_on_a_refined_cylinder():
    # static end deflection of the cylinder of scenes/cylinder_cantilever.json with 4 segments
    from smem_core.bench.mechanics import Mechanics
    from smem_core.pipeline import build_scene_model
    from smem_core.scene import load_scene

    def end(kappa, error=None):
        data = json.loads(open("scenes/cylinder_cantilever.json").read())
        data["geometry"]["refine"]["u"] = 4
        data["output"] = []
        data["coupling"] = {"kappa": kappa, **({"error": error} if error else {})}
        sc = load_scene(data)
        km = build_scene_model(sc, sc.stage("geometry").load())
        return Mechanics(sc, km).values("end_deflection")["end_deflection"]

    # 5e-6 is left: the first segment's pinned rim row removes some kernel motions that the term assumes free
    assert end(0.01) == pytest.approx(end(100.0), rel=2e-5)
    # the own-polynomial error stiffens with kappa on this curved model (what the kernel term removes)
    assert abs(end(100.0, "own") / end(1.0, "own") - 1) > 1e-3
