"""Contact terms (plugins/contact): IPC never lets the surfaces cross, penalty contact penetrates a little,
both carry the weight at rest (expected values from force balance), runs resume exactly, bad planes are
refused with the JSON path."""
from __future__ import annotations

import json

import ipctk
import numpy as np
import pytest

from smem_core.errors import SmemError
from smem_core.stages.integrator import StepError
from smem_core.simulation import build_system, simulate
from smem_core.testing import make_stage
from smem import write_model
from small_scenes import two_boxes

G = 9.8
RHO = 1000.0
FLOOR = [{"point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}]


def _drop_scene(term: dict, integrator: str, steps: int = 80) -> dict:
    """A 0.2 x 0.1 x 0.1 m soft box 2 cm above the floor z = 0, under gravity."""
    return {"geometry": {"type": "box", "lower": [0, 0, 0.02], "upper": [0.2, 0.1, 0.12], "degree": 2},
            "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
            "kinematics": {"formulation": "paper"},
            "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": RHO}],
            "loads": [{"type": "gravity", "acceleration": [0.0, 0.0, -G]}],
            "terms": [term], "integrator": {"type": integrator, "dt": 0.01}, "steps": steps, "output": []}


def _run(scene: dict, steps: int, settle: int = 0):
    """The states of ``steps`` steps, then of ``settle`` steps ten times longer (backward Euler's damping
    brings the body to rest)."""
    system, _ = build_system(scene, cache=False)
    integ = make_stage("integrator", scene["integrator"])
    integ.setup(system, steps + settle)
    st = integ.initial_state(system)
    states = []
    for k in range(steps + settle):
        st = integ.step(system, st, dt=None if k < steps else 10 * scene["integrator"]["dt"])
        states.append(st)
    return system, states


def test_ipc_keeps_a_dropped_box_above_the_floor_and_carries_its_weight():
    system, states = _run(_drop_scene({"type": "ipc", "planes": FLOOR}, "newton_euler"), 80)
    term = system.terms.terms[0]
    lowest = [term.surface.vertices(s.q.reshape(-1))[:, 2].min() for s in states]
    assert min(lowest) > 0.0  # not one iterate crossed the floor (CCD bounds every line-search step)
    assert lowest[0] > 0.01 and lowest[-1] < term.dhat  # it fell and came to rest on the floor
    r = term.report(states[-1].q.reshape(-1))
    weight = RHO * 0.2 * 0.1 * 0.1 * G  # the box's mass from its exact volume
    assert r["contacts"] > 0 and r["normal_force_N"] == pytest.approx(weight, rel=1e-4)
    assert r["self_contacts"] == 0


def test_penalty_contact_penetrates_and_carries_the_weight():
    system, states = _run(_drop_scene({"type": "penalty_planes", "planes": FLOOR}, "linearly_implicit_euler"), 80)
    term = system.terms.terms[0]
    r = term.report(states[-1].q.reshape(-1))
    weight = RHO * 0.2 * 0.1 * 0.1 * G
    assert r["normal_force_N"] == pytest.approx(weight, rel=1e-4)
    # it holds the box only by penetrating: the mean pressure is weight / area, k * depth on average
    mean_depth = weight / (0.2 * 0.1) / term.k
    assert 0.3 * mean_depth < r["max_penetration_m"] < 10 * mean_depth


def _two_boxes(tmp_path):
    path = tmp_path / "two_boxes.json"
    write_model(two_boxes(), path)
    return {"geometry": {"type": "smem_json", "path": str(path)}, "kinematics": {"formulation": "paper"},
            "quadrature": {"type": "raycast", "grid": [12, 12], "points_per_interval": 6},
            "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": RHO}],
            "terms": [{"type": "ipc", "dhat": 0.002}],
            "boundary_conditions": [{"type": "pin", "region": {"parts": [0, 1, 2, 3, 4, 5]}}],
            "loads": [{"type": "gravity", "acceleration": [0.0, 0.0, -G]}],
            "integrator": {"type": "newton_euler", "dt": 0.01}, "steps": 40}


def test_self_contact_stops_one_part_of_the_model_on_another(tmp_path):
    scene = _two_boxes(tmp_path)
    system, _ = build_system(scene, cache=False)
    term = system.terms.terms[0]
    q0 = system.q0.reshape(-1)
    upper = np.arange(system.disc.part_offsets[6], system.n_control_points)
    d = np.zeros((system.n_control_points, 3))
    d[upper, 2] = -0.02  # the 1 cm gap is crossed at half of this step
    assert 0.4 < term.max_step(q0, d.reshape(-1)) < 0.5
    system, states = _run(scene, 30, settle=15)
    term = system.terms.terms[0]
    for s in states:
        assert not ipctk.has_intersections(term.mesh, np.asfortranarray(term.surface.vertices(s.q.reshape(-1))))
    last = states[-1].q.reshape(-1)
    assert term.report(last)["self_contacts"] > 0
    # at rest the contact force on the upper box balances the gravity force on it, up to the elastic and
    # coupling forces the pinned box exerts through the paper formulation's blended fits, which reach across
    # the 1 cm gap (measured 0.14 % of the weight; a body of its own would feel none)
    g = term.gradient(last).reshape(-1, 3)
    weight = -system.f_ext[upper, 2].sum()
    assert weight == pytest.approx(RHO * 0.1 * 0.1 * 0.05 * G, rel=0.15)  # the quadrature's volume, roughly exact
    assert -g[upper, 2].sum() == pytest.approx(weight, rel=5e-3)


def test_a_resumed_contact_run_equals_an_uninterrupted_one(tmp_path):
    scene = _drop_scene({"type": "ipc", "planes": FLOOR}, "newton_euler", steps=24)
    scene["steps_per_frame"] = 4
    path = tmp_path / "drop.json"
    path.write_text(json.dumps(scene))
    whole = simulate(str(path), tmp_path / "whole", cache=False, log=None)
    first = simulate(str(path), tmp_path / "split", cache=False, log=None, stop_after_frame=3)
    assert first.status == "stopped"
    rest = simulate(str(path), tmp_path / "split", cache=False, log=None, resume=True)
    assert rest.status == "finished" and whole.status == "finished"
    np.testing.assert_array_equal(rest.state.q, whole.state.q)
    frames = whole.summary["terms"]
    assert [f["frame"] for f in frames] == list(range(7)) and frames[-1]["0:ipc"]["contacts"] > 0


@pytest.mark.parametrize("plane, match", [
    ({"point": [0.0, 0.0, 0.05], "normal": [0.0, 0.0, 1.0]}, r"\$\.terms\[0\].*behind planes\[0\]"),
    ({"point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 0.0]}, r"\$\.terms\[0\]\.planes\[0\]\.normal"),
])
def test_a_bad_plane_is_refused_with_its_json_path(plane, match):
    scene = _drop_scene({"type": "ipc", "planes": [plane]}, "newton_euler")
    with pytest.raises(SmemError, match=match):
        build_system(scene, cache=False)


def _incline(mu: float, degrees: float = 15.0) -> dict:
    """The box resting 1 mm above the floor with gravity tilted by ``degrees`` (an incline, in its frame)."""
    th = np.radians(degrees)
    scene = _drop_scene({"type": "ipc", "planes": FLOOR, "friction": mu}, "newton_euler", steps=60)
    scene["geometry"] = {"type": "box", "lower": [0, 0, 0.001], "upper": [0.2, 0.1, 0.101], "degree": 2}
    scene["loads"] = [{"type": "gravity", "acceleration": [G * np.sin(th), 0.0, -G * np.cos(th)]}]
    return scene


def test_friction_slides_a_box_down_an_incline_at_coulombs_acceleration():
    """mu = 0.1 < tan 15 deg: the box slides with a = g (sin t - mu cos t) (Coulomb friction, constant once it
    slides; backward Euler integrates a constant force exactly)."""
    system, states = _run(_incline(0.1), 60)
    m = system.report["mass_kg"]
    vx = [system.momentum(s.v.reshape(-1))[0] / m for s in states]
    a = (vx[59] - vx[39]) / (20 * 0.01)
    th = np.radians(15.0)
    assert a == pytest.approx(G * (np.sin(th) - 0.1 * np.cos(th)), rel=1e-6)


def test_stiction_holds_a_box_on_an_incline():
    """mu = 0.5 > tan 15 deg: the box stays; friction carries the weight's slope component m g sin t, and what
    is left of the motion is IPC's smoothed creep, slower than friction_velocity."""
    system, states = _run(_incline(0.5), 60)
    term = system.terms.terms[0]
    m = system.report["mass_kg"]
    th = np.radians(15.0)
    vx = system.momentum(states[-1].v.reshape(-1))[0] / m
    assert abs(vx) < term.eps_v
    r = term.report(states[-1].q.reshape(-1))
    assert r["friction_force_N"] == pytest.approx(m * G * np.sin(th), rel=1e-3)
    assert r["normal_force_N"] == pytest.approx(m * G * np.cos(th), rel=1e-3)


def _floor_obj(path, z: float = -1.0):
    """A 2 m square of two triangles at height z, normal +z, written with meshio."""
    import meshio

    X = np.array([[-1.0, -1.0, z], [1.0, -1.0, z], [1.0, 1.0, z], [-1.0, 1.0, z]])
    meshio.write_points_cells(str(path), X, [("triangle", np.array([[0, 1, 2], [0, 2, 3]]))])


def test_a_triangle_mesh_obstacle_placed_by_a_transform_holds_the_box(tmp_path):
    _floor_obj(tmp_path / "floor.obj")
    scene = _drop_scene({"type": "ipc", "self_contact": False,
                         "obstacles": [{"path": "floor.obj", "transform": {"translate": [0.0, 0.0, 1.0]}}]},
                        "newton_euler", steps=60)
    path = tmp_path / "drop.json"
    path.write_text(json.dumps(scene))
    run = simulate(str(path), tmp_path / "out", cache=False, log=None)
    assert run.status == "finished"
    term = run.system.terms.terms[0]
    assert len(run.summary["terms"]) == 61  # a report per frame
    z = term.surface.vertices(run.state.q.reshape(-1))[:, 2]
    assert 0.0 < z.min() < term.dhat  # on the floor the transform put at z = 0, not through it
    r = run.summary["terms"][-1]["0:ipc"]
    assert r["normal_force_N"] == pytest.approx(RHO * 0.2 * 0.1 * 0.1 * G, rel=1e-3)


def test_a_missing_obstacle_file_is_refused_with_its_json_path(tmp_path):
    scene = _drop_scene({"type": "ipc", "obstacles": [{"path": str(tmp_path / "nothing.stl")}]}, "newton_euler")
    with pytest.raises(SmemError, match=r"\$\.terms\[0\]\.obstacles\[0\]\.path: .*nothing\.stl: no such file"):
        build_system(scene, cache=False)


def test_a_moving_plane_squeezes_a_clamped_block_between_the_mechanics_bounds():
    """A 0.1 m cube clamped at its base, pressed by a frictionless plate that moves down (quasi-static, the load
    factor as time). The plate's force for the block's shortening delta lies between the uniaxial-stress
    stiffness E A / L (no lateral restraint) and the uniaxial-strain one E (1 - nu) / ((1 + nu)(1 - 2 nu)) A / L
    (full restraint): the clamp restrains the block partly (minimum potential energy: more restraint is
    stiffer). 3 % is allowed for the discretisation. The top follows the plate, less than dhat below it."""
    E, nu, L, gap, travel, steps = 1e6, 0.3, 0.1, 0.0005, 0.0015, 20
    scene = {"geometry": {"type": "box", "lower": [0, 0, 0], "upper": [L, L, L], "degree": 2},
             "materials": [{"type": "linear", "youngs_modulus": E, "poisson_ratio": nu, "density": RHO}],
             "boundary_conditions": [{"type": "pin", "region": {"box": [[-1, -1, -1e-6], [1, 1, 1e-6]]}}],
             "terms": [{"type": "ipc", "self_contact": False, "dhat": 0.002,
                        "planes": [{"point": [0, 0, L + gap], "normal": [0, 0, -1], "velocity": [0, 0, -travel]}]}],
             "integrator": {"type": "quasi_static"}, "steps": steps}
    system, _ = build_system(scene, cache=False)
    term = system.terms.terms[0]
    integ = make_stage("integrator", scene["integrator"])
    integ.setup(system, steps)
    states, forces = [integ.initial_state(system)], []
    for _ in range(steps):
        states.append(integ.step(system, states[-1]))
        forces.append(term.report(states[-1].q.reshape(-1))["normal_force_N"])  # the plate where this step put it
    assert all(b > a for a, b in zip(forces, forces[1:]))  # pressed harder at every step
    top = term.surface.vertices(states[-1].q.reshape(-1))[:, 2].max()
    plate = L + gap - travel
    assert plate - term.dhat < top < plate
    delta = L - top
    lower = E * L * L * delta / L
    upper = E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)) * L * L * delta / L
    assert 0.97 * lower < forces[-1] < 1.03 * upper


def test_a_plane_moving_farther_than_its_gap_in_one_step_stops_the_run_with_advice():
    scene = {"geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.1, 0.1, 0.1], "degree": 2},
             "materials": [{"type": "linear", "youngs_modulus": 1e6, "poisson_ratio": 0.3}],
             "boundary_conditions": [{"type": "pin", "region": {"box": [[-1, -1, -1e-6], [1, 1, 1e-6]]}}],
             "terms": [{"type": "ipc", "self_contact": False,
                        "planes": [{"point": [0, 0, 0.1005], "normal": [0, 0, -1], "velocity": [0, 0, -0.002]}]}],
             "integrator": {"type": "quasi_static"}, "steps": 2}
    with pytest.raises(StepError, match=r"\$\.terms\[0\] \(ipc\).*moving plane.*use more steps"):
        _run(scene, 2)


def test_a_model_that_starts_within_dhat_of_an_obstacle_mesh_still_cannot_cross_it(tmp_path):
    """The rest-contact exclusion (the rims where patches meet) must never take a model-obstacle pair for one
    surface: a box 0.1 mm above an OBJ floor, with dhat 1 mm, is in contact from the start and stays above it."""
    _floor_obj(tmp_path / "floor.obj", z=0.0199)
    scene = _drop_scene({"type": "ipc", "dhat": 0.001, "obstacles": [{"path": str(tmp_path / "floor.obj")}]},
                        "newton_euler", steps=20)
    system, states = _run(scene, 20)
    term = system.terms.terms[0]
    assert term.report(system.q0.reshape(-1))["contacts"] > 0
    lowest = min(term.surface.vertices(s.q.reshape(-1))[:, 2].min() for s in states)
    assert lowest > 0.0199
    d = np.zeros((system.n_control_points, 3))
    d[:, 2] = -0.01  # straight through the floor
    assert term.max_step(system.q0.reshape(-1), d.reshape(-1)) < 0.01


def test_vtu_frames_carry_the_contact_forces_as_point_data(tmp_path):
    """At rest on the floor the VTU frame's contact_force sums to the weight (its vertical components), acts
    only on the bottom face, and the frame without contact has none."""
    import meshio

    scene = _drop_scene({"type": "ipc", "planes": FLOOR}, "newton_euler", steps=60)
    scene["steps_per_frame"] = 30
    scene["output"] = [{"type": "vtu"}]
    path = tmp_path / "drop.json"
    path.write_text(json.dumps(scene))
    run = simulate(str(path), tmp_path / "out", cache=False, log=None)
    frames = sorted((tmp_path / "out").rglob("frame_*.vtu"))
    first, last = meshio.read(frames[0]), meshio.read(frames[-1])
    assert not np.any(first.point_data["contact_force"])  # 2 cm above the floor: no contact yet
    F = last.point_data["contact_force"]
    assert F[:, 2].sum() == pytest.approx(run.summary["terms"][-1]["0:ipc"]["normal_force_N"], rel=1e-9)
    assert F[:, 2].sum() == pytest.approx(RHO * 0.2 * 0.1 * 0.1 * G, rel=1e-3)
    rest_z = last.points[:, 2] - last.point_data["displacement"][:, 2]
    assert np.all(F[rest_z > 0.03] == 0.0)  # nothing on the sides' upper parts or the top


@pytest.mark.parametrize("term_mu, plane_mu", [(0.9, 0.1), (0.0, 0.1)])
def test_a_plane_s_own_friction_coefficient_governs_its_contacts(term_mu, plane_mu):
    """Per-pair friction: the floor's own mu = 0.1 rules its contacts whatever the term's default (0.9 would hold
    the box; 0 would let it accelerate at g sin t): the box slides at g (sin t - 0.1 cos t)."""
    scene = _incline(term_mu)
    scene["terms"][0]["planes"] = [{**FLOOR[0], "friction": plane_mu}]
    system, states = _run(scene, 60)
    m = system.report["mass_kg"]
    vx = [system.momentum(s.v.reshape(-1))[0] / m for s in states]
    th = np.radians(15.0)
    assert (vx[59] - vx[39]) / 0.2 == pytest.approx(G * (np.sin(th) - plane_mu * np.cos(th)), rel=1e-6)


def test_an_obstacle_mesh_s_own_friction_coefficient_governs_its_contacts(tmp_path):
    """The same with the floor as an OBJ mesh of mu = 0.1 and the term's default 0.9 (to 1e-5: vertices over the
    floor's diagonal edge touch an edge, not a face, whose lagged tangent basis is not exactly the plane's;
    measured 4e-6)."""
    _floor_obj(tmp_path / "floor.obj", z=0.0)
    scene = _incline(0.9)
    scene["terms"][0] = {"type": "ipc", "self_contact": False, "friction": 0.9,
                         "obstacles": [{"path": str(tmp_path / "floor.obj"), "friction": 0.1}]}
    system, states = _run(scene, 60)
    m = system.report["mass_kg"]
    vx = [system.momentum(s.v.reshape(-1))[0] / m for s in states]
    th = np.radians(15.0)
    assert (vx[59] - vx[39]) / 0.2 == pytest.approx(G * (np.sin(th) - 0.1 * np.cos(th)), rel=1e-5)


def _block_on_ground(term: dict, degrees: float = 15.0) -> dict:
    """A 0.1 x 0.1 x 0.05 m box 1 mm above a 0.6 m long "ground" body held fixed (pinned everywhere), gravity
    tilted by ``degrees`` about y (an incline, in its frame), IPC contact between the two bodies."""
    th = np.radians(degrees)
    common = {"quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
              "kinematics": {"formulation": "paper"},
              "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": RHO}]}
    ground = {"name": "ground", "geometry": {"type": "box", "lower": [-0.05, -0.05, -0.05], "upper": [0.55, 0.15, 0.0],
                                             "degree": 2},
              "boundary_conditions": [{"type": "pin", "region": {"box": [[-1, -1, -1], [1, 1, 1e-6]]}}], **common}
    box = {"name": "box", "geometry": {"type": "box", "lower": [0, 0, 0.001], "upper": [0.1, 0.1, 0.051],
                                       "degree": 2}, **common}
    return {"bodies": [ground, box], "terms": [term],
            "loads": [{"type": "gravity", "acceleration": [G * np.sin(th), 0.0, -G * np.cos(th)]}],
            "integrator": {"type": "newton_euler", "dt": 0.01}, "steps": 60, "output": []}


def _box_velocity(system, states):
    """The box's mean velocity along x [m/s] per state (the ground is pinned: all momentum is the box's)."""
    m = RHO * 0.1 * 0.1 * 0.05
    return [system.momentum(s.v.reshape(-1))[0] / m for s in states]


@pytest.mark.parametrize("term_mu, pair", [(0.9, ["ground", "box"]), (0.0, [1, 0])])
def test_a_pair_of_bodies_own_friction_coefficient_governs_their_contacts(term_mu, pair):
    """pair_friction mu = 0.1 < tan 15 deg between the box and the ground rules their contacts whatever the term's
    default (0.9 would hold the box, 0 let it accelerate at g sin t = 2.54 m/s^2): it slides at
    g (sin t - 0.1 cos t) = 1.59 m/s^2. Averaged over 0.5 s (steps 10 to 60: landed after 2): a step's
    acceleration varies by up to 7 % as the box's edges pass over the ground's tessellation (edge-edge contacts
    come and go); measured 2.3e-3 over the 0.5 s, so 5e-3 (mu to 8e-4)."""
    system, states = _run(_block_on_ground({"type": "ipc", "friction": term_mu,
                                            "pair_friction": [{"bodies": pair, "friction": 0.1}]}), 60)
    vx = _box_velocity(system, states)
    th = np.radians(15.0)
    assert (vx[59] - vx[9]) / 0.5 == pytest.approx(G * (np.sin(th) - 0.1 * np.cos(th)), rel=5e-3)


def test_a_pair_of_bodies_friction_above_the_slope_s_tangent_holds_the_box():
    """pair_friction mu = 0.5 > tan 15 deg (the term's default 0 would let it slide): the box sticks, what is left
    of its motion IPC's smoothed creep, slower than friction_velocity."""
    system, states = _run(_block_on_ground({"type": "ipc", "pair_friction": [{"bodies": ["box", "ground"],
                                                                              "friction": 0.5}]}), 60)
    vx = _box_velocity(system, states)
    assert abs(vx[-1]) < system.terms.terms[0].eps_v


@pytest.mark.parametrize("bodies, match", [
    (["ground", "lid"], r"\$\.terms\[0\]\.pair_friction\[0\]\.bodies\[1\]: no body is named 'lid'.*'ground', 'box'"),
    ([0, 2], r"\$\.terms\[0\]\.pair_friction\[0\]\.bodies\[1\]: no body has index 2: give indices 0\.\.1"),
])
def test_a_pair_friction_naming_no_body_is_refused_with_its_json_path(bodies, match):
    scene = _block_on_ground({"type": "ipc", "pair_friction": [{"bodies": bodies, "friction": 0.2}]})
    with pytest.raises(SmemError, match=match):
        build_system(scene, cache=False)


def _rz(a: float) -> np.ndarray:
    """The rotation by a [rad] about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_matrix(w, x, y, z) -> np.ndarray:
    """The rotation of the unit quaternion w + x i + y j + z k."""
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


KEYS = [{"time": 0.0, "translation": [0.0, 0.0, 0.0]},
        {"time": 1.0, "translation": [0.1, 0.0, 0.2], "rotation": [0.0, 0.0, np.pi / 2]},
        {"time": 2.0, "translation": [0.1, 0.1, 0.2], "rotation": [np.pi / 3, 0.0, 0.0]}]


def _expected_pose(t: float) -> tuple[np.ndarray, np.ndarray]:
    """KEYS by hand: (R, T) at t. Between keys 0 and 1 both rotations are about z, so slerp turns the angle
    linearly; between keys 1 (z by pi/2) and 2 (x by pi/3) the quaternion slerp formula
    q(s) = (sin((1 - s) W) q1 + sin(s W) q2) / sin W, cos W = q1 . q2."""
    if t <= 0.0:
        return np.eye(3), np.zeros(3)
    if t <= 1.0:
        return _rz(t * np.pi / 2), t * np.array([0.1, 0.0, 0.2])
    s = min(t, 2.0) - 1.0
    q1 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    q2 = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0, 0.0])
    W = np.arccos(q1 @ q2)
    q = (np.sin((1 - s) * W) * q1 + np.sin(s * W) * q2) / np.sin(W)
    return _quat_matrix(*q), np.array([0.1, 0.1 * s, 0.2])


def test_keyframed_obstacles_and_planes_are_where_the_interpolation_puts_them(tmp_path):
    """An OBJ floor and a plane moved by KEYS (the ipc term; the plane also in a penalty term): at every time the
    term's obstacle vertices are
    c + T(t) + R(t) (x - c) (c the floor's centroid, the mean of its 4 vertices) and the plane's point p + T(t),
    its normal R(t) n, to 1e-12; before the first key and after the last the pose is held."""
    _floor_obj(tmp_path / "floor.obj", z=-0.5)
    X0 = np.array([[-1.0, -1.0, -0.5], [1.0, -1.0, -0.5], [1.0, 1.0, -0.5], [-1.0, 1.0, -0.5]])
    c = X0.mean(axis=0)
    p0, n0 = np.array([0.0, 0.0, -0.3]), np.array([0.0, 0.0, 1.0])
    scene = _drop_scene({"type": "ipc", "self_contact": False,
                         "planes": [{"point": list(p0), "normal": list(n0), "motion": KEYS}],
                         "obstacles": [{"path": str(tmp_path / "floor.obj"), "motion": KEYS}]}, "newton_euler")
    scene["terms"].append({"type": "penalty_planes", "planes": [{"point": list(p0), "normal": list(n0),
                                                                 "motion": KEYS}]})
    system, _ = build_system(scene, cache=False)
    term, penalty = system.terms.terms
    for t in (-1.0, 0.0, 0.25, 0.5, 1.0, 1.3, 1.75, 2.0, 5.0):
        term.set_time(t)
        penalty.set_time(t)
        R, T = _expected_pose(t)
        np.testing.assert_allclose(term.obstacle_vertices, c + T + (X0 - c) @ R.T, rtol=0, atol=1e-12)
        (p, n), = term.planes
        np.testing.assert_allclose(p, p0 + T, rtol=0, atol=1e-12)
        np.testing.assert_allclose(n, R @ n0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(term.mesh.planes[0].normal()).reshape(3), R @ n0, atol=1e-12)
        (pp, pn), = penalty.planes  # the penalty term's planes move alike
        np.testing.assert_allclose(np.r_[pp, pn], np.r_[p0 + T, R @ n0], rtol=0, atol=1e-12)


def test_a_plane_lifted_by_keyframes_carries_the_box_up_to_its_new_height():
    """The floor rises 4 mm between t = 0.1 and 0.5 s and stays: the box resting on it rides up with it and ends
    resting on it at its keyframed height 4 mm, above it and less than dhat over it, carrying the weight, no
    iterate ever behind the moving plane."""
    lift, dhat = 0.004, 0.002
    scene = _drop_scene({"type": "ipc", "self_contact": False, "dhat": dhat, "planes": [
        {**FLOOR[0], "motion": [{"time": 0.1, "translation": [0, 0, 0]}, {"time": 0.5, "translation": [0, 0, lift]}]}]},
        "newton_euler")
    scene["geometry"] = {"type": "box", "lower": [0, 0, 0.001], "upper": [0.2, 0.1, 0.101], "degree": 2}
    system, states = _run(scene, 80, settle=10)
    term = system.terms.terms[0]
    times = [s.t for s in states]
    lowest = np.array([term.surface.vertices(s.q.reshape(-1))[:, 2].min() for s in states])
    plane = np.interp(times, [0.1, 0.5], [0.0, lift])
    assert np.all(lowest > plane)  # never behind the plane where it was at the state's time
    assert lift < lowest[-1] < lift + dhat
    r = term.report(states[-1].q.reshape(-1))
    assert r["normal_force_N"] == pytest.approx(RHO * 0.2 * 0.1 * 0.1 * G, rel=1e-3)


@pytest.mark.parametrize("entry, match", [
    ({"velocity": [0, 0, 1], "motion": [{"time": 0}]}, r"\$\.terms\[0\]\.planes\[0\]: give a velocity or a motion"),
    ({"motion": [{"time": 1.0}, {"time": 1.0, "translation": [0, 0, 1]}]},
     r"\$\.terms\[0\]\.planes\[0\]\.motion\[1\]\.time: the keys' times must increase"),
])
def test_a_bad_keyframed_motion_is_refused_with_its_json_path(entry, match):
    scene = _drop_scene({"type": "ipc", "planes": [{**FLOOR[0], **entry}]}, "newton_euler")
    with pytest.raises(SmemError, match=match):
        build_system(scene, cache=False)


def test_pair_friction_of_a_body_with_itself_governs_its_self_contacts(tmp_path):
    """One body of two solids (the lower box pinned, the upper 1 cm above it) moved 9.5 mm down, 0.5 mm from the
    lower one (dhat 2 mm): every self-contact takes pair_friction's mu = 0.3 for bodies [0, 0], not the term's 0.9."""
    scene = _two_boxes(tmp_path)
    scene["terms"] = [{"type": "ipc", "dhat": 0.002, "friction": 0.9,
                       "pair_friction": [{"bodies": [0, 0], "friction": 0.3}]}]
    system, _ = build_system(scene, cache=False)
    term = system.terms.terms[0]
    q = system.q0.copy().reshape(-1, 3)
    q[system.disc.part_offsets[6]:, 2] -= 0.0095
    q = q.reshape(-1)
    term.begin_step(q, np.zeros_like(q), 0.0, 0.01)
    tcol = term._lagged[2]
    assert len(tcol) > 0 and term.report(q)["self_contacts"] > 0  # no planes or obstacles: self-contacts only
    assert {(tcol[c].mu_s, tcol[c].mu_k) for c in range(len(tcol))} == {(0.3, 0.3)}
