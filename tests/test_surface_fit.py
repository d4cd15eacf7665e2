"""The body's surface (``coupling.surface: map``): each part's least-squares NURBS fit of the deformation map.

Expected values: mathematics. The deformation map reproduces every affine motion (the fits hold the linear
polynomials and the weights sum to one) and a NURBS surface moves with its control points under an affine
map, so the fit gives such a motion back exactly; a least-squares fit satisfies its normal equations; a fit of
the map does not see what the map does not carry. The contact scene's check is geometric: no written surface
point behind the plane.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from smem_core.errors import SmemError
from smem_core.kinematics.surface_fit import surface_fit_operator
from smem_core.simulation import build_system, simulate

ROOT = Path(__file__).resolve().parents[1]


def _curved_scene(**coupling) -> dict:
    """A 0.3 m cylinder of radius 0.05 m in 2 segments (rational lateral patches and two caps), pinned at
    one end, the default formulation."""
    return {
        "geometry": {"type": "cylinder", "radius": 0.05, "height": 0.3, "refine": {"u": 2, "parts": ["lateral"]}},
        "materials": [{"type": "linear", "youngs_modulus": 1e6, "poisson_ratio": 0.3, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1, -1, -0.150001], [1, 1, -0.149999]]}}],
        "integrator": {"type": "quasi_static"},
        "steps": 1,
        "output": [],
        **({"coupling": coupling} if coupling else {}),
    }


@pytest.fixture(scope="module")
def curved():
    system, _ = build_system(_curved_scene(), cache=False)
    return system


def test_the_default_formulation_writes_the_fit_of_the_map_and_the_paper_its_control_points(curved):
    assert curved.surface == "map" and curved.surface_operator() is not None
    d = _curved_scene()
    d["kinematics"] = {"formulation": "paper"}
    paper, _ = build_system(d, cache=False)
    q = paper.q0 + 1e-3 * np.random.default_rng(0).standard_normal(paper.q0.shape)
    assert paper.surface == "control_points" and paper.surface_points(q) is q


def test_the_fit_gives_back_the_rest_shape_and_every_affine_motion(curved):
    q0 = curved.q0
    scale = float(np.abs(q0).max())
    np.testing.assert_allclose(curved.surface_points(q0), q0, rtol=0, atol=1e-12 * scale)
    rng = np.random.default_rng(1)
    A = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    q = q0 @ A.T + np.array([0.3, -0.1, 0.05])
    np.testing.assert_allclose(curved.surface_points(q), q, rtol=0, atol=1e-10 * float(np.abs(q).max()))
    # flat (3N,) in, flat out
    assert curved.surface_points(q.reshape(-1)).shape == (q.size,)


def test_the_fit_satisfies_each_parts_normal_equations_and_keeps_the_pinned_points(curved):
    d = curved.disc
    q = curved.q0 + 0.01 * np.random.default_rng(2).standard_normal(curved.q0.shape)
    qs = curved.surface_points(q)
    np.testing.assert_array_equal(qs[curved.fixed], q[curved.fixed])
    r = np.asarray(d.J @ qs - d.Sq @ q)  # (S, 3) the fit's residual at the samples
    free = np.ones(d.n_control_points, dtype=bool)
    free[curved.fixed] = False
    checked = 0
    for p in range(d.n_parts):
        s = np.flatnonzero(d.sample_parts == p)
        c = np.arange(d.part_offsets[p], d.part_offsets[p + 1])
        c = c[free[c]]
        if c.size == 0:
            continue
        Jp = d.J[s][:, c].toarray()
        normal = Jp.T @ (d.sample_areas[s][:, None] * r[s])
        assert np.abs(normal).max() <= 1e-10 * np.abs(Jp.T @ (d.sample_areas[s][:, None] * np.asarray(d.Sq[s] @ q))).max()
        checked += 1
    assert checked >= 3


def _random_surface(rng, parts=3, per_part=4, samples=12):
    """J (S, N) block-diagonal by part (each part's samples see only its control points), full column rank."""
    blocks = [sp.csr_matrix(rng.random((samples, per_part)) + 0.1) for _ in range(parts)]
    J = sp.block_diag(blocks, format="csr")
    sample_parts = np.repeat(np.arange(parts), samples)
    offsets = np.arange(parts + 1) * per_part
    areas = rng.uniform(0.5, 2.0, parts * samples)
    return J, sample_parts, offsets, areas


def test_a_map_that_is_a_nurbs_surface_is_fitted_exactly_and_motions_it_does_not_carry_move_nothing():
    rng = np.random.default_rng(3)
    J, parts, offsets, areas = _random_surface(rng)
    N = J.shape[1]
    fixed = np.array([1, 6])
    # a map that is exactly the surface of M q: the fit is M q on the free points, q on the fixed ones
    M = np.eye(N) + 0.3 * rng.standard_normal((N, N))
    M[fixed] = np.eye(N)[fixed]
    R = surface_fit_operator(J, sp.csr_matrix(J @ M), areas, parts, offsets, fixed)
    np.testing.assert_allclose(R.toarray(), M, atol=1e-12)
    # a motion the map does not carry (Sq d = 0) and that no condition prescribes is not in the fit
    d = rng.standard_normal(N)
    d[fixed] = 0.0
    Sq = sp.csr_matrix(J @ M - np.outer(J @ M @ d, d) / (d @ d))
    assert np.abs(Sq @ d).max() < 1e-12
    R = surface_fit_operator(J, Sq, areas, parts, offsets, fixed)
    assert np.abs(R @ d).max() < 1e-12 * np.abs(d).max()


def test_an_unknown_surface_is_refused_naming_the_key():
    with pytest.raises(SmemError, match=r"coupling\.surface"):
        build_system(_curved_scene(surface="nodes"), cache=False)


def test_the_written_surface_of_the_block_on_the_slope_stays_in_front_of_the_plane(tmp_path):
    """`smem run` of scenes/slope_stick.json (default formulation), 6 steps with a VTU frame per step: every
    written vertex is in front of the slope, as the contact term keeps its own surface, which is the one
    written."""
    import meshio

    d = json.loads((ROOT / "scenes" / "slope_stick.json").read_text())
    assert "kinematics" not in d
    d.update(steps=6, steps_per_frame=1, output=[{"type": "vtu"}])
    path = tmp_path / "slope.json"
    path.write_text(json.dumps(d))
    res = simulate(str(path), tmp_path / "run", log=None)
    assert res.status == "finished"
    plane = d["terms"][0]["planes"][0]
    n = np.asarray(plane["normal"]) / np.linalg.norm(plane["normal"])
    vtus = sorted((tmp_path / "run").rglob("*.vtu"))
    assert len(vtus) == 7
    for f in vtus:
        x = meshio.read(f).points
        assert float(((x - np.asarray(plane["point"])) @ n).min()) > 0.0, f.name
