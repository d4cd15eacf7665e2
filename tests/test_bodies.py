"""Multi-body scenes (``bodies``): each body preprocessed on its own and concatenated, so no operator, mass or
stiffness entry couples two bodies; a box dropped on a pinned block rests on it with the contact force equal to
its weight (force balance), never intersecting it; a body's initial velocity gives it momentum m v; errors name
``$.bodies[i]``; scenes without bodies are unchanged."""
from __future__ import annotations

import json
from dataclasses import replace

import ipctk
import numpy as np
import pytest

from smem_core.cli import main
from smem_core.dynamics.discretisation import Discretisation
from smem_core.errors import SmemError
from smem_core.scene import load_scene
from smem_core.simulation import build_system, preprocess, simulate
from smem_core.testing import make_stage

G = 9.8
RHO = 1000.0
V_UP = -0.3  # the upper box's initial velocity along z [m/s]
MAT = [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": RHO}]
QUAD = {"type": "raycast", "grid": [4, 4], "points_per_interval": 6}


def _scene(**top) -> dict:
    """A 0.2 x 0.2 x 0.05 m block pinned at its bottom face, and a 0.1 x 0.1 x 0.05 m box 1 cm above its middle
    moving down at 0.3 m/s, under gravity, with IPC contact (friction 0.5 holds the box once it rests)."""
    low = {"name": "block", "geometry": {"type": "box", "lower": [-0.05, -0.05, 0], "upper": [0.15, 0.15, 0.05],
                                         "degree": 2},
           "kinematics": {"formulation": "paper"}, "quadrature": QUAD, "materials": MAT,
           "boundary_conditions": [{"type": "pin", "region": {"box": [[-1, -1, -1], [1, 1, 0.0]]}}]}
    up = {"name": "box", "geometry": {"type": "box", "lower": [0, 0, 0.06], "upper": [0.1, 0.1, 0.11], "degree": 2},
          "kinematics": {"formulation": "paper"}, "quadrature": QUAD, "materials": MAT,
          "initial_velocity": [0.0, 0.0, V_UP]}
    return {"bodies": [low, up], "loads": [{"type": "gravity", "acceleration": [0.0, 0.0, -G]}],
            "terms": [{"type": "ipc", "friction": 0.5}], "integrator": {"type": "newton_euler", "dt": 0.01},
            "steps": 3, "output": [], **top}


@pytest.fixture(scope="module")
def built():
    system, pre = build_system(_scene(), cache=False)
    return system, pre


def test_no_operator_or_matrix_couples_the_two_bodies(built):
    system, pre = built
    low, up = system.disc.bodies
    a, b = slice(*low.control_points), slice(*up.control_points)
    assert (low.control_points, up.control_points) == ((0, 54), (54, 108))
    for name, M in (("mass", system.mass_scalar), ("error stiffness", system.E_gamma), ("error mass", system.E_mu),
                    ("rest stiffness", system.elastic.hessian(system.q0.reshape(-1)))):
        M = sp_csr(M)
        n = M.shape[0] // system.n_control_points  # scalar (N, N) or per-DOF (3N, 3N)
        cross = M[a.start * n:a.stop * n, b.start * n:b.stop * n]
        assert abs(cross).sum() == 0.0, name
        assert abs(M[b.start * n:b.stop * n, b.start * n:b.stop * n]).sum() > 0, name
    # the bodies' own discretisations come back out unchanged
    for i, own in enumerate(pre.bodies):
        back = system.disc_model.body(i)
        for op in ("Gamma", "G", "Pi", "Sq", "So", "J", "crossings"):
            assert abs(sp_csr(getattr(back, op)) - sp_csr(getattr(own.disc, op))).sum() == 0.0, op
        np.testing.assert_array_equal(back.q0, own.disc.q0)  # both bodies are near 0: the common origin is 0


def sp_csr(M):
    import scipy.sparse as sp

    return sp.csr_matrix(M)


def test_a_body_moved_to_the_common_origin_keeps_its_mechanics(built):
    """A body about another origin (here 64 m along x) is shifted exactly: F = I at rest (the rest shape is the
    identity map) and the fitted positions at the quadrature points are the points, as in the body's own."""
    _, pre = built
    low, up = (p.disc for p in pre.bodies)
    far = replace(up, origin=np.array([64.0, 0.0, 0.0]))  # the same box, 64 m further along x
    merged = Discretisation.concatenate([low, far], ["block", "far"])
    assert np.array_equal(merged.origin, np.zeros(3))
    body = merged.body(1)
    np.testing.assert_array_equal(body.q0, up.q0 + [64.0, 0.0, 0.0])
    F = merged.deformation_gradients(merged.q0)
    np.testing.assert_allclose(F, np.broadcast_to(np.eye(3), F.shape), atol=1e-9)
    own = np.abs(up.Gq @ up.q0 - up.points).max()
    moved = np.abs(body.Gq @ body.q0 - body.points).max()
    assert moved <= own + 1e-12


def test_a_body_with_an_initial_velocity_has_momentum_m_v(built):
    system, _ = built
    low, up = system.disc.bodies
    p = np.asarray(system.mass_scalar @ system.v0)  # scalar mass times (N, 3) velocities: momentum per point
    mass = RHO * 0.1 * 0.1 * 0.05  # the box's exact mass [kg]
    np.testing.assert_allclose(p[slice(*up.control_points)].sum(axis=0), [0.0, 0.0, mass * V_UP], rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_array_equal(p[slice(*low.control_points)].sum(axis=0), np.zeros(3))
    assert system.report["bodies"][1]["mass_kg"] == pytest.approx(mass, rel=1e-9)


def test_the_box_comes_to_rest_on_the_block_carrying_its_weight_without_intersecting(built):
    system, _ = built
    integ = make_stage("integrator", {"type": "newton_euler", "dt": 0.01})
    integ.setup(system, 45)
    term = system.terms.terms[0]
    st = integ.initial_state(system)
    up = slice(*system.disc.bodies[1].control_points)
    lowest = []
    for k in range(45):
        st = integ.step(system, st, dt=None if k < 30 else 0.05)  # then longer steps: backward Euler settles
        q = st.q.reshape(-1)
        assert not ipctk.has_intersections(term.mesh, np.asfortranarray(term.surface.vertices(q))), k
        lowest.append(st.q.reshape(-1, 3)[up, 2].min())
    assert lowest[0] > 0.05 > lowest[-1] - 0.001  # it fell onto the block's top (z = 0.05)
    r = term.report(q)
    assert r["self_contacts"] > 0 and np.abs(st.v.reshape(-1, 3)[up]).max() < 1e-3
    # force balance on the box: the bodies share no kinematics, so the contact force is its weight exactly
    weight = -system.f_ext[up, 2].sum()
    assert weight == pytest.approx(RHO * 0.1 * 0.1 * 0.05 * G, rel=1e-9)
    contact = -term.gradient(q).reshape(-1, 3)[up, 2].sum()
    assert contact == pytest.approx(weight, rel=1e-4)


def test_errors_name_the_body(built):
    _, pre = built
    bad = _scene()
    bad["bodies"][1]["materials"] = [{"type": "neohookean", "youngs_modulus": -1.0}]
    with pytest.raises(SmemError, match=r"\$\.bodies\[1\]\.materials\[0\]\.youngs_modulus"):
        load_scene(bad)
    bad = _scene()
    bad["bodies"][1]["materials"] = [{**MAT[0], "parts": [7]}]  # the box has parts 0..5 of its own
    with pytest.raises(SmemError, match=r"\$\.bodies\[1\]\.materials\[0\]\.parts\[0\]: part index 7 is out of "
                                        r"range; the model has 6 parts"):
        build_system(bad, pre.disc)
    bad = _scene()
    bad["bodies"][1]["boundary_conditions"] = [{"type": "pin", "region": {"box": [[5, 5, 5], [6, 6, 6]]}}]
    with pytest.raises(SmemError, match=r"\$\.bodies\[1\]\.boundary_conditions\[0\]\.region: selects no control"):
        build_system(bad, pre.disc)
    for change, match in (
        ({"geometry": {"type": "box"}}, r"\$\.geometry: a scene with bodies gives geometry per body"),
        ({"materials": MAT}, r"\$\.materials: a scene with bodies"),
        ({"bodies": []}, r"\$\.bodies: .*non-empty"),
    ):
        with pytest.raises(SmemError, match=match):
            load_scene({**_scene(), **change})
    bad = _scene()
    bad["bodies"][0]["loads"] = []
    bad["bodies"][1]["name"] = "block"
    with pytest.raises(SmemError) as exc:
        load_scene(bad)
    assert "$.bodies[0].loads: it is a top-level key" in str(exc.value)
    assert "$.bodies[1].name: 'block' names another body too" in str(exc.value)
    bad = _scene()
    del bad["bodies"][1]["geometry"]
    with pytest.raises(SmemError, match=r"\$\.bodies\[1\]\.geometry: is required"):
        load_scene(bad)


def test_a_scene_without_bodies_is_unchanged():
    one = {"geometry": {"type": "box"}, "materials": MAT}
    sc = load_scene(one)
    assert "bodies" not in sc.data and not sc.multibody and sc.body_scenes() == [sc]
    assert [p for p, _s, _c in sc.selections()][:2] == ["$.geometry", "$.kinematics.origins"]


def test_each_body_has_its_own_cache_entry_and_a_run_writes_every_body(tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path / "cache"))
    scene = _scene(output=[{"type": "vtu"}, {"type": "usd"}, {"type": "rhino3dm", "last_only": True}])
    path = tmp_path / "two.json"
    path.write_text(json.dumps(scene))
    first = preprocess(str(path))
    assert not first.cached and len(list((tmp_path / "cache" / "preprocess").glob("*.npz"))) == 2
    scene["bodies"][1]["materials"] = [{**MAT[0], "youngs_modulus": 2e5}]  # not a preprocessing input
    path.write_text(json.dumps(scene))
    assert preprocess(str(path)).cached
    res = simulate(str(path), tmp_path / "run", log=None)
    assert res.status == "finished" and res.frames == 4
    assert res.summary["parts"] == 12 and [b["name"] for b in res.summary["system"]["bodies"]] == ["block", "box"]
    import meshio
    import rhino3dm

    vtus = sorted((tmp_path / "run").rglob("*.vtu"))
    assert vtus, "no VTU frame"
    assert np.unique(meshio.read(vtus[-1]).cell_data["part"][0]).tolist() == list(range(12))
    m3 = sorted((tmp_path / "run").rglob("*.3dm"))
    assert len(rhino3dm.File3dm.Read(str(m3[-1])).Objects) == 12
    # resume from a checkpoint gives the uninterrupted run, bit for bit (the ipc term keeps IPC Toolkit on one
    # thread: its parallel sums change the last bit from run to run)
    whole = simulate(str(path), tmp_path / "whole", log=None)
    part = simulate(str(path), tmp_path / "split", log=None, stop_after_frame=1)
    rest = simulate(str(path), tmp_path / "split", log=None, resume=True)
    assert part.status == "stopped" and rest.status == "finished"
    np.testing.assert_array_equal(rest.state.q, whole.state.q)


def test_cli_validate_and_info_list_the_bodies(tmp_path, capsys):
    path = tmp_path / "two.json"
    path.write_text(json.dumps(_scene()))
    assert main(["validate", str(path)]) == 0
    assert "valid (2 bodies: block, box)" in capsys.readouterr().out
    assert main(["info", str(path), "--no-preprocess"]) == 0
    out = capsys.readouterr().out
    assert "body block:" in out and "body box:" in out and "$.bodies[1].materials[0]" in out
    bad = _scene()
    bad["bodies"][1]["materials"] = [{"type": "neohookean", "youngs_modulus": -1.0}]
    path.write_text(json.dumps(bad))
    assert main(["validate", str(path)]) == 2
    assert "$.bodies[1].materials[0].youngs_modulus" in capsys.readouterr().err
