"""A model far from the coordinate origin behaves as the same model at the origin.

Mathematics: the method is invariant under translation of the rest geometry (the fits are centred at
their origins, the weights depend on distances and rays, the energies on F and on the error of each
fit), so preprocessing and a static solve of a box 1 km from the origin must give the operators and
displacements of the box at the origin, up to the rounding of positions there (eps * 1000 m / 0.2 m,
about 1e-12 relative). Before the thresholds took that rounding into account and the energies were
evaluated about the rest state, the far box was refused ("rank deficient"), its surface samples got
other weights, its error term a spurious rest force of 10 N and its static solve stalled.

1,000 km away a coordinate has a resolution of 1.2e-10 m: the state itself, held in absolute
coordinates, lost the digits of a 1 cm deflection (5.2e-9 relative quasi-static, 1.2e-8 dynamic,
and 61 % for a box at 1e6 + 0.123 m). A scene's model is now preprocessed and simulated about
its model-local origin (smem_core.stages.geometry.local_origin), and the frames get the origin
added back. "The same model": a 0.2 m edge at 1e6 m is 0.2 - 4.7e-11 m, so the box at the
origin compared with one at an offset gets the edge ``(offset + 0.2) - offset`` (exact).
"""
import json

import meshio
import numpy as np
import pytest

from smem_core.dynamics.energies import QuadraticTerm
from smem_core.pipeline import build_from_parts
from smem_core.cli import main
from smem_core.geometry import Model
from smem_core.output import frame_name
from smem_core.simulation import _resumed_state, build_system, simulate
from smem_core.scene import load_scene
from smem_core.stages.geometry import local_origin, to_local
from smem_core.stages.integrator import State
from smem_core.testing import make_stage
from smem_plugins.geometry import generators
from smem import load_model as read_model, write_model

FAR = 1000.0  # m, 5,000 box lengths
VERY_FAR = 1e6  # m, 1,000 km
EPS = np.finfo(float).eps
SMOOTH = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}
QUAD = {"type": "raycast", "grid": [4, 4], "points_per_interval": 6}
FORMULATIONS = {
    "paper": ({}, {"error": "blend"}),
    "convergent": ({"fit": "shared_local", "origins": {"type": "grouped"}, "weights": SMOOTH}, {"error": "own"}),
    "default": ({}, {}),  # the scene default (kinematics.formulation "convergent"): 1.5e-11 at 1 km measured
}


def _scene(offset: float, formulation: str, length: float = 0.2) -> dict:
    kin, coupling = FORMULATIONS[formulation]
    return {"geometry": {"type": "box", "lower": [offset, 0.0, 0.0], "upper": [offset + length, 0.1, 0.1], "degree": 2},
            "quadrature": QUAD, "kinematics": kin, "coupling": coupling,
            "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3}],
            "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
            "boundary_conditions": [{"type": "pin", "region": {"box": [[offset - 1e-6, -1, -1],
                                                                        [offset + 1e-6, 1, 1]]}}],
            "integrator": {"type": "quasi_static"}}


def _static(offset: float, formulation: str):
    system, _ = build_system(load_scene(_scene(offset, formulation)), cache=False)
    integ = make_stage("integrator", {"type": "quasi_static"})
    integ.setup(system, 1)
    state = integ.step(system, integ.initial_state(system))
    return system, state.q - system.q0


@pytest.mark.parametrize("origins", ["flow", "grouped"])
def test_far_box_has_the_operators_of_the_box_at_the_origin(origins):
    kms = [build_from_parts(generators.box([x, 0, 0], [x + 0.2, 0.1, 0.1], degree=2), origins=origins,
                            quadrature=QUAD) for x in (0.0, FAR)]
    near, far = kms
    assert np.array_equal(near.fit.part_origin, far.fit.part_origin)
    for name in ("Pi", "G", "Gamma"):
        A, B = getattr(near, name), getattr(far, name)
        assert abs(A - B).max() <= 1e-9 * abs(A).max(), name
    np.testing.assert_allclose(far.quadrature_points - [FAR, 0, 0], near.quadrature_points, atol=1e-12)


@pytest.mark.parametrize("formulation", sorted(FORMULATIONS))
def test_far_box_deflects_as_the_box_at_the_origin(formulation):
    s0, u0 = _static(0.0, formulation)
    s1, u1 = _static(FAR, formulation)
    assert abs(s1.E_gamma - s0.E_gamma).max() <= 1e-9 * abs(s0.E_gamma).max()
    np.testing.assert_allclose(u1, u0, atol=1e-8 * np.abs(u0).max())
    # the rest state is force-free (F = I exactly, the error term zero) however far the box stands
    q0 = s1.q0.reshape(-1)
    internal = s1.elastic.gradient(q0) + s1.coupling.gradient(q0)
    assert np.abs(internal).max() <= 1e-12 * s1.force_scale


def test_coupling_term_about_the_rest_state_matches_its_gradient_far_away():
    # finite differences of the energy along a direction agree with the gradient (central, step 1e-4 of
    # the box size): the energy about the rest state has no cancellation noise
    system, _ = build_system(load_scene(_scene(FAR, "paper")), cache=False)
    term = system.coupling
    assert isinstance(term, QuadraticTerm) and term.Q0 is not None
    rng = np.random.default_rng(3)
    q = system.q0.reshape(-1) + 1e-3 * rng.standard_normal(system.q0.size)
    d = rng.standard_normal(q.size)
    h = 2e-5
    fd = (term.value(q + h * d) - term.value(q - h * d)) / (2 * h)
    assert fd == pytest.approx(float(term.gradient(q) @ d), rel=1e-7)


# ---------------------------------------------------------------------- the model-local origin
def _edge(offset: float) -> float:
    """The x edge of the box at ``offset`` that is also exactly the edge of a box at the origin."""
    return (offset + 0.2) - offset  # exact (Sterbenz): the edge the far box really has


def test_local_origin_is_the_rounded_centre_and_the_shift_is_exact():
    box = generators.box([0, 0, 0], [0.2, 0.1, 0.1], degree=2)
    assert not np.any(local_origin(box))  # at the origin: nothing moves
    assert to_local(box, local_origin(box)) is box
    # 0.245 m diagonal -> step s = 2**-2 * 16 = 4 m; a centre rounds to n s, kept where |n| >= 2 (centre >= 6 m)
    near = generators.box([5.7, 0, 0], [5.9, 0.1, 0.1], degree=2)  # centre 5.8 m: n = 1
    assert not np.any(local_origin(near))
    for lower, expected in (([5.95, -7.0, 0.0], [8.0, -8.0, 0.0]), ([VERY_FAR, 0, 0], [VERY_FAR, 0, 0]),
                            ([VERY_FAR + 0.123, -3e5, 2e6], [VERY_FAR, -3e5, 2e6])):
        m = generators.box(lower, np.add(lower, [0.2, 0.1, 0.1]), degree=2)
        o = local_origin(m)
        assert o.tolist() == expected
        local = to_local(m, o)
        q, ql = m.control_points(), local.control_points()
        assert np.array_equal(ql + o, q)  # x - o is exact: adding o back restores every bit
        assert np.abs(ql).max() <= 4.0
    # moved by a multiple of the step, a model has bit-identical local coordinates
    a = generators.box([0.0, 0.0, 0.0], [_edge(VERY_FAR), 0.1, 0.1], degree=2)
    b = generators.box([VERY_FAR, 0.0, 0.0], [VERY_FAR + 0.2, 0.1, 0.1], degree=2)
    assert np.array_equal(to_local(b, local_origin(b)).control_points(), a.control_points())
    assert not np.any(local_origin(Model(parts=[])))


INTEGRATORS = {"quasi_static": {"type": "quasi_static"},
               "dynamic": {"type": "linearly_implicit_euler", "dt": 0.01, "solver": "direct"}}


def _solve(offset: float, length: float, integrator: str, steps: int = 3, extra: dict | None = None):
    sc = _scene(offset, "default", length)
    sc["integrator"] = INTEGRATORS[integrator]
    sc.update(extra(offset) if extra else {})
    system, _ = build_system(load_scene(sc), cache=False)
    integ = make_stage("integrator", sc["integrator"])
    integ.setup(system, steps)
    state = integ.initial_state(system)
    for _ in range(steps):
        state = integ.step(system, state)
    return system, state.q - system.q0


@pytest.mark.parametrize("integrator", sorted(INTEGRATORS))
@pytest.mark.parametrize("offset", [FAR, VERY_FAR, VERY_FAR + 0.123])
def test_a_box_1000_km_away_moves_as_the_box_at_the_origin(offset, integrator):
    # before the local origin: 5.2e-9 (quasi-static) and 1.2e-8 (dynamic) at 1e6 m, 0.61 and 0.89 at 1e6 + 0.123 m
    length = _edge(offset)
    s0, u0 = _solve(0.0, length, integrator)
    s1, u1 = _solve(offset, length, integrator)
    assert np.abs(u0).max() > 1e-4  # it moved (m)
    # 5e-9: the far box's local coordinates are the origin box's moved by 0.123 m, which changes the round-off
    # (1.0e-9 measured with the enclosing weights, dynamic); the faults above were 1.2e-8 and 0.89
    assert np.abs(u1 - u0).max() <= 5e-9 * np.abs(u0).max()
    assert np.abs(s1.disc.origin - local_origin(generators.box([offset, 0, 0], [offset + length, .1, .1]))).max() == 0


def _refined(offset: float) -> dict:
    length = _edge(VERY_FAR)
    return {"geometry": {"type": "box", "lower": [offset, 0.0, 0.0], "upper": [offset + length, 0.1, 0.1],
                         "degree": 2, "refine": {"u": 2, "v": 1}}}


def test_the_geometry_stage_moves_the_model_before_refining_it(tmp_path):
    # knot insertion on absolute coordinates rounded the new control points to 1.2e-10 m (9.2e-10 relative in
    # the deflection below); on local ones the refined far box is the refined box at the origin, bit for bit
    sc = load_scene({**_scene(VERY_FAR, "default"), **_refined(VERY_FAR)})
    model = sc.stage("geometry").load()
    near = load_scene({**_scene(0.0, "default"), **_refined(0.0)}).stage("geometry").load()
    assert model.origin == (VERY_FAR, 0.0, 0.0) and near.origin == (0.0, 0.0, 0.0)
    assert model.refinement == near.refinement and model.refinement["after"]["parts"] > 6
    assert np.array_equal(model.control_points(), near.control_points())
    scene_model = model.in_scene_coordinates()
    assert scene_model.origin == (0.0, 0.0, 0.0) and scene_model.refinement == model.refinement
    np.testing.assert_array_equal(scene_model.control_points(), near.control_points() + [VERY_FAR, 0.0, 0.0])
    write_model(model, tmp_path / "far.json")  # a model file holds scene coordinates
    np.testing.assert_array_equal(read_model(tmp_path / "far.json").control_points(), scene_model.control_points())
    _, u0 = _solve(0.0, _edge(VERY_FAR), "dynamic", extra=_refined)
    _, u1 = _solve(VERY_FAR, _edge(VERY_FAR), "dynamic", extra=_refined)
    assert np.abs(u0).max() > 1e-4 and np.array_equal(u1, u0)


def _with_point_load_and_rotation(offset: float) -> dict:
    # scene coordinates everywhere: the tip's point load, the pinned end turning about the box's axis
    return {"loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]},
                      {"type": "point_force", "point": [offset + 0.2, 0.05, 0.1], "force": [0.0, 0.0, -0.5]}],
            "boundary_conditions": [{"type": "prescribed_rotation", "axis": [1, 0, 0], "center": [offset, 0.05, 0.05],
                                     "angular_velocity": 2.0,
                                     "region": {"box": [[offset - 1e-6, -1, -1], [offset + 1e-6, 1, 1]]}}]}


def test_scene_coordinates_of_loads_and_conditions_are_read_about_the_local_origin():
    length = _edge(VERY_FAR + 0.123)
    s0, u0 = _solve(0.0, length, "dynamic", extra=_with_point_load_and_rotation)
    s1, u1 = _solve(VERY_FAR + 0.123, length, "dynamic", extra=_with_point_load_and_rotation)
    assert np.abs(u0).max() > 1e-3
    # 5e-9 as above: the local coordinates are the origin box's moved by 0.123 m, which changes the round-off
    # (1.6e-9 measured in a full run after the stiffness assembly moved to the fits' coefficients; 1e-9 had
    # passed before); reading them about the scene origin instead is wrong by order one
    assert np.abs(u1 - u0).max() <= 5e-9 * np.abs(u0).max()
    # the same control points held, the same force vector
    assert np.array_equal(s1.fixed, s0.fixed)
    np.testing.assert_allclose(s1.external_force(), s0.external_force(), rtol=0, atol=1e-12)


def _run_scene(offset: float, **over) -> dict:
    data = _scene(offset, "paper", _edge(VERY_FAR))
    data.update({"name": "far box", "integrator": INTEGRATORS["dynamic"], "steps": 6, "steps_per_frame": 2,
                 "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "density": 1000.0}],
                 "tessellation": {"resolution": 3},
                 "output": [{"type": "vtu"}, {"type": "smem_json"}, {"type": "usd"}]})
    data.update(over)
    return data


def _checkpoint(out, k: int) -> dict:
    with np.load(out / "state" / frame_name(k, ".npz")) as d:
        return {name: d[name] for name in d.files}


def test_frames_of_the_far_run_are_the_origin_run_plus_the_offset(tmp_path):
    near = simulate(_run_scene(0.0), tmp_path / "near", cache=False, log=None)
    far = simulate(_run_scene(VERY_FAR), tmp_path / "far", cache=False, log=None)
    assert near.status == far.status == "finished" and near.frames == far.frames == 4
    shift = np.array([VERY_FAR, 0.0, 0.0])
    tol = 4 * EPS * VERY_FAR  # the round-off of adding the offset (and of summing vertices at that magnitude)
    assert far.summary["local_origin"] == shift.tolist() and near.summary["local_origin"] == [0.0, 0.0, 0.0]
    moved = 0.0
    for k in range(4):
        a, b = _checkpoint(tmp_path / "near", k), _checkpoint(tmp_path / "far", k)
        assert np.array_equal(a["state_q"], b["state_q"])  # the state is about the local origin: bit-identical
        assert np.abs(b["q"] - (a["q"] + shift)).max() <= tol  # scene coordinates in the checkpoint
        va = meshio.read(tmp_path / "near" / "frames" / "vtu" / frame_name(k, ".vtu")).points
        vb = meshio.read(tmp_path / "far" / "frames" / "vtu" / frame_name(k, ".vtu")).points
        assert np.abs(vb - (va + shift)).max() <= tol
        moved = max(moved, float(np.abs(a["q"] - _checkpoint(tmp_path / "near", 0)["q"]).max()))
        ja = json.loads((tmp_path / "near" / "frames" / "smem_json" / frame_name(k, ".json")).read_text())
        jb = json.loads((tmp_path / "far" / "frames" / "smem_json" / frame_name(k, ".json")).read_text())
        for pa, pb in zip(ja["parts"], jb["parts"]):
            ca, cb = np.asarray(pa["control_points"]), np.asarray(pb["control_points"])
            assert np.abs(cb - (ca + shift)).max() <= tol
    assert moved > 1e-3  # the frames differ from the rest state by far more than the tolerance
    # USD points are single precision: about the body's double translate, the far file holds the near one's points
    Usd = pytest.importorskip("pxr.Usd")
    UsdGeom = pytest.importorskip("pxr.UsdGeom")
    stages = [Usd.Stage.Open(str(tmp_path / r / "frames" / "usd" / "model.usdc")) for r in ("near", "far")]
    bodies = [UsdGeom.Xformable(st.GetPrimAtPath("/far_box/body_0")) for st in stages]
    assert bodies[0].GetOrderedXformOps() == []
    (op,) = bodies[1].GetOrderedXformOps()
    assert op.GetOpType() == UsdGeom.XformOp.TypeTranslate and list(op.Get()) == shift.tolist()
    for code in (0.0, 3.0):
        pa, pb = (np.asarray(UsdGeom.Mesh(st.GetPrimAtPath("/far_box/body_0/mesh")).GetPointsAttr().Get(code))
                  for st in stages)
        assert np.abs(pb - pa).max() <= 1e-6 * 0.2  # float32 of the same local points (1e-8 m apart)


def test_a_resumed_far_run_writes_what_an_uninterrupted_one_writes(tmp_path):
    whole = simulate(_run_scene(VERY_FAR), tmp_path / "whole", cache=False, log=None)
    first = simulate(_run_scene(VERY_FAR), tmp_path / "resumed", stop_after_frame=1, cache=False, log=None)
    assert first.status == "stopped"
    again = simulate(_run_scene(VERY_FAR), tmp_path / "resumed", resume=True, cache=False, log=None)
    assert whole.status == again.status == "finished"
    for k in range(4):
        a, b = _checkpoint(tmp_path / "whole", k), _checkpoint(tmp_path / "resumed", k)
        assert a.keys() == b.keys()
        for name in a:
            assert np.array_equal(a[name], b[name]), (k, name)
        assert ((tmp_path / "whole" / "frames" / "vtu" / frame_name(k, ".vtu")).read_bytes()
                == (tmp_path / "resumed" / "frames" / "vtu" / frame_name(k, ".vtu")).read_bytes())
    assert ((tmp_path / "whole" / "frames" / "usd" / "model.usdc").read_bytes()
            == (tmp_path / "resumed" / "frames" / "usd" / "model.usdc").read_bytes())


def test_a_checkpoint_without_an_origin_holds_scene_coordinates():
    # run folders written before the local origin: state_q in scene coordinates [m]
    q_scene = np.array([[VERY_FAR + 0.25, 0.5, 0.0], [VERY_FAR, -0.125, 0.0]])
    v = np.ones_like(q_scene)
    old = State(q=q_scene, v=v, t=0.5, step=7).arrays()
    origin = np.array([VERY_FAR, 0.0, 0.0])
    got = _resumed_state(old, origin / 1000.0, 1000.0)  # in km: origin 1,000 km
    assert got.q.tolist() == [[0.25, 0.5, 0.0], [0.0, -0.125, 0.0]] and got.v.tolist() == v.tolist()
    assert (got.t, got.step) == (0.5, 7)
    same = _resumed_state({**old, "origin": origin / 1000.0}, origin / 1000.0, 1000.0)
    assert np.array_equal(same.q, q_scene)  # written about this origin: as saved


def test_info_prints_the_local_origin_only_when_it_is_not_zero(tmp_path, capsys):
    for offset, shown in ((0.0, False), (VERY_FAR, True)):
        path = tmp_path / f"box_{offset:g}.json"
        path.write_text(json.dumps(_scene(offset, "paper")))
        assert main(["info", str(path), "--no-preprocess"]) == 0
        out = capsys.readouterr().out
        assert ("local origin           [1000000, 0, 0] m" in out) is shown
        if shown:
            assert "bounding box           [1000000, 0, 0] .. [1000000.2, 0.1, 0.1] m" in out
        assert main(["info", str(path), "--no-preprocess", "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["local_origin"] == [offset, 0.0, 0.0]
