"""The contact scenes of scenes/ behave as mechanics says: the block on a 30-degree slope sticks at mu = 0.6
(tan 30 deg = 0.577 < 0.6) and slides at Coulomb's acceleration at mu = 0.3, the head-on collision keeps the
total linear momentum, the folded strip presses on itself and comes to rest held by its own contact, the dropped
ball comes to rest with an energy that never rises (backward Euler's discrete balance), no state of these runs
has surfaces that cross, and the wall obstacle is what its script writes."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import ipctk
import numpy as np
import pytest

from smem_core.linalg import blas_threads
from smem_core.simulation import build_system
from smem_core.testing import make_stage

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
G = 9.8
TH = np.radians(30.0)
DOWNHILL = np.array([np.cos(TH), 0.0, -np.sin(TH)])  # the slope's downhill unit tangent (normal (sin, 0, cos))


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    with blas_threads(1):
        yield


def _run(name: str, steps: int, each=None, **over):
    """The system of scenes/<name>.json (top-level keys replaced by ``over``) and its states after 0, 1, ...,
    ``steps`` steps, each checked to be admissible (no surface point on or behind a plane, no crossing surfaces
    by ipctk's own test); ``each(system, integrator, state)`` is called after every step."""
    scene = json.loads((SCENES / f"{name}.json").read_text())
    scene.update(over)
    scene["output"] = []
    system, _ = build_system(scene, cache=False)
    term = system.terms.terms[0]
    integ = make_stage("integrator", scene["integrator"])
    integ.setup(system, steps)
    states = [integ.initial_state(system)]
    for _ in range(steps):
        states.append(integ.step(system, states[-1]))
        q = states[-1].q.reshape(-1)
        assert term.invalid(q) is None
        assert not ipctk.has_intersections(term.mesh, np.asfortranarray(term._vertices(q)))
        d = term.min_distance(q)
        assert d > 0.0
        if each is not None:
            each(system, integ, states[-1])
    return system, states


def _centre(system, q) -> np.ndarray:
    """(3,) centre of mass [m] of flat control points q (the lumped scalar mass matrix times the points)."""
    m = np.asarray(system.mass_scalar @ q.reshape(-1, 3)).sum(axis=0)
    return m / system.mass_scalar.sum()


def test_the_block_on_the_slope_sticks_at_mu_0_6():
    """mu = 0.6 > tan 30 deg: the block stays. IPC's smoothed static friction gives mu N only at the sliding
    speed friction_velocity (eps_v) and less below it, so the block creeps, at about 0.78 eps_v (measured by
    benchmarks/bench_stiction.py over 10 s). The target: a drift below 1e-4 of its length (0.1 m) in 10 s, a
    mean speed of 1e-6 m/s; here over 0.5 ... 1.0 s, once it has landed (it slips 2.3 mm in the first 0.2 s
    while the lagged normal force builds up, then rebounds by less than a micrometre), the drift must stay below
    that speed times 0.5 s (measured: 3.2e-7 m against 5e-7 m)."""
    steps = 100
    system, states = _run("slope_stick", steps)
    term = system.terms.terms[0]
    x0 = _centre(system, states[50].q)
    t = states[-1].t - states[50].t
    along = (_centre(system, states[-1].q) - x0) @ DOWNHILL
    assert abs(along) < 1e-4 * 0.1 / 10.0 * t
    assert term.report(states[-1].q.reshape(-1))["contacts"] > 0


def test_the_block_on_the_slope_slides_at_coulombs_acceleration_at_mu_0_3():
    """mu = 0.3 < tan 30 deg: the block slides with a = g (sin 30 - 0.3 cos 30) = 2.354 m/s^2 (the friction
    force mu N, N = m g cos 30, is constant once it slides; backward Euler integrates a constant force exactly),
    measured from the momentum between 0.1 and 0.3 s, to 0.1 %."""
    system, states = _run("slope_slide", 30)
    m = system.mass_scalar.sum()
    v = [system.momentum(s.v.reshape(-1)) @ DOWNHILL / m for s in states]
    a = (v[30] - v[10]) / (states[30].t - states[10].t)
    assert a == pytest.approx(G * (np.sin(TH) - 0.3 * np.cos(TH)), rel=1e-3)


def test_the_head_on_collision_keeps_the_total_linear_momentum():
    """No gravity, no friction, no obstacle: the only forces are internal (elasticity, coupling, the barrier
    between the balls), so the total momentum stays m1 v1 + m2 v2 = (m1 - m2) * 1 m/s through the impact
    (relative to the momenta exchanged, to the Newton tolerance 1e-6), while each ball's own momentum changes."""
    scene = json.loads((SCENES / "head_on.json").read_text())
    system, states = _run("head_on", 12)
    left, right = system.disc.bodies
    m1, m2 = (4.0 / 3.0 * np.pi * 0.1 ** 3 * b["materials"][0]["density"] for b in scene["bodies"])

    def p(s, body=None):
        v = s.v.reshape(-1, 3)
        M = system.mass_scalar
        per = np.asarray(M @ v)
        return per.sum(axis=0) if body is None else per[slice(*body.control_points)].sum(axis=0)

    P0 = p(states[0])
    assert P0[0] == pytest.approx(m1 - m2, rel=2e-2)  # the quadrature's volumes, close to the spheres' exact ones
    scale = m1 + m2  # |m1 v1| + |m2 v2| at 1 m/s
    for s in states:
        np.testing.assert_allclose(p(s), P0, rtol=0, atol=1e-6 * scale)
    # the balls met (nothing else can slow them): the left one gave a good part of its momentum to the right one
    assert p(states[-1], left)[0] < 0.8 * p(states[0], left)[0]


def test_the_folded_strip_touches_itself_and_comes_to_rest_on_its_own_contact():
    """scenes/strip_fold.json: the last slab reaches its end pose (160 degrees at 8 pi / 9 / 0.3 rad/s) at step 30,
    2.2 mm above the pinned slab and tilted toward it, so from there on the free strip next to it must lie on the
    pinned slab (the layers never cross, by ipctk's test in _run). The contact pairs join the two layers (points
    at least 0.15 m apart along the strip at rest, not the rims where slabs meet); the self-contact forces are
    internal: they sum to zero force and zero torque (Newton's third law) while pushing the layers apart (the
    upper one up, the pinned one down, equally). By step 50 the strip is at rest, and on the free control
    points the contact force balances the elastic and coupling forces of the bent strip. With a coarse
    quadrature (the scene's default one takes 0.6 s a step)."""
    steps = 50
    # a coarse quadrature (288 points instead of 12,288) for a test of seconds; the scene runs with the default
    system, states = _run("strip_fold", steps, quadrature={"type": "raycast_aligned", "grid": [2, 2],
                                                           "points_per_interval": 3, "cells_per_part": 1})
    term = system.terms.terms[0]
    rest = term.surface.rest
    reports = [term.report(s.q.reshape(-1)) for s in states]
    assert reports[0]["contacts"] == 0
    for r in reports[30:]:
        assert r["self_contacts"] > 0 and r["contacts"] == r["self_contacts"]
        assert 0.0 < r["min_distance_m"] < term.dhat
    q = states[-1].q.reshape(-1)
    V, col = term._collisions(q)
    for c in range(len(col)):
        ids = [int(i) for i in col[c].vertex_ids(term.mesh.edges, term.mesh.faces) if int(i) >= 0]
        assert np.ptp(rest[ids, 0]) > 0.15
    _, f = term.surface_forces(q)
    total = np.linalg.norm(f, axis=1).sum()
    assert total > 1.0  # newtons: the layers press on each other
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12 * total)
    np.testing.assert_allclose(np.cross(V[: term.n_model], f).sum(axis=0), 0.0, atol=1e-12 * total * system.length)
    upper = rest[:, 0] > 0.15  # the folded-over half
    assert f[upper, 2].sum() > 0.4 * total and f[~upper, 2].sum() < -0.4 * total
    # at rest: a kinetic energy a millionth of the elastic energy the fold stores, the free DOFs in equilibrium
    assert system.kinetic_energy(states[-1].v.reshape(-1)) < 1e-6 * system.elastic.value(q)
    fd = system.free_dofs
    system.linearise(q, 1)
    contact = system.terms.gradient(q)[fd]
    elastic = (system.elastic.gradient(q) + system.coupling.gradient(q))[fd]
    assert np.linalg.norm(contact + elastic) < 1e-3 * np.linalg.norm(contact)


def test_the_wall_script_writes_the_committed_closed_outward_mesh():
    """scenes/models/obstacle_wall.py makes scenes/models/wall.obj (read back with meshio); the mesh is closed
    and outward: its signed volume (divergence theorem) is the box's 0.1 x 1 x 0.6 = 0.06 m^3."""
    import meshio

    spec = importlib.util.spec_from_file_location("obstacle_wall", SCENES / "models" / "obstacle_wall.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    X, T = mod.wall()
    mesh = meshio.read(SCENES / "models" / "wall.obj")
    np.testing.assert_array_equal(mesh.points, X)
    np.testing.assert_array_equal(mesh.cells_dict["triangle"], T)
    a, b, c = X[T[:, 0]], X[T[:, 1]], X[T[:, 2]]
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0 == pytest.approx(0.06, rel=1e-12)


def test_an_obstacle_mesh_standing_on_a_plane_adds_no_contact():
    """The wall's foot lies on the ground plane z = 0 (ipctk pairs every collision-mesh vertex with the planes,
    the static obstacle's too): at rest the ball is 0.15 m above the ground and 0.3 m from the wall, far beyond
    dhat, so the contact has no pair and no energy (before the fix: 4 wall-plane pairs at distance 0, an
    infinite barrier, and a run that could not take its first step)."""
    scene = json.loads((SCENES / "ball_at_wall.json").read_text())
    scene["terms"][0]["obstacles"][0]["path"] = str(SCENES / "models" / "wall.obj")
    scene["output"] = []
    system, _ = build_system(scene, cache=False)
    term = system.terms.terms[0]
    q0 = system.q0.reshape(-1)
    assert term.report(q0)["contacts"] == 0 and term.value(q0) == 0.0
    assert np.all(term.gradient(q0) == 0.0)


def test_a_ball_faster_than_the_wall_is_thick_does_not_pass_through_it_in_one_step():
    """scenes/ball_at_wall.json thrown at 8 m/s with dt = 0.1 s, no gravity and no floor: the predictor q + dt v
    lies wholly behind the 0.1 m wall (x from 0.4 to 0.5 m; the ball's surface would span 0.7 ... 0.9 m), where
    no surface crosses another, yet the way to it passes through the wall. Newton starts where the way is free,
    so the ball ends in front of the wall."""
    scene = json.loads((SCENES / "ball_at_wall.json").read_text())
    scene.update(initial_velocity=[8.0, 0.0, 0.0], loads=[], output=[])
    scene["terms"][0].pop("planes")
    scene["terms"][0]["obstacles"][0]["path"] = str(SCENES / "models" / "wall.obj")
    scene["integrator"]["dt"] = 0.1
    system, _ = build_system(scene, cache=False)
    term = system.terms.terms[0]
    integ = make_stage("integrator", scene["integrator"])
    integ.setup(system, 1)
    state = integ.step(system, integ.initial_state(system))
    x = term._vertices(state.q.reshape(-1))[: term.n_model, 0]
    assert x.max() < 0.4  # in front of the wall's near face
    assert x.max() > 0.35  # and it got there (0.3 m from its start)
    assert integ.info(system)["predictor_truncations"] == 1


def _feet_radius(system, q) -> float:
    """Mean distance [m] from the body's vertical axis of the six feet: per leg, the centroid of the written
    surface's control points of the leg's cap farthest from the axis (the axis through the rest centroid)."""
    d = system.disc
    qs = system.surface_points(q.reshape(-1, 3))
    axis = d.q0[:, :2].mean(axis=0)
    radii = []
    for k in range(6):
        caps = [i for i, n in enumerate(d.part_names) if n.startswith(f"leg{k}:cap")]
        c = [qs[d.part_offsets[i]:d.part_offsets[i + 1], :2].mean(axis=0) - axis for i in caps]
        radii.append(max(float(np.hypot(*x)) for x in c))
    return float(np.mean(radii))


def test_the_creature_lands_on_its_feet_and_its_legs_splay():
    """scenes/creature_drop.json, its first 16 steps: it falls 1.1 cm, lands on its six feet (contacts, every
    written surface point above the ground) and the load on the feet of its down-tilted legs pushes them out
    (measured: from 0.465 to 0.493 m from the axis by step 15; asserted: more than 1 cm out)."""
    scene = json.loads((SCENES / "creature_drop.json").read_text())
    scene["output"] = []
    system, _ = build_system(scene, cache=False)
    term = system.terms.terms[0]
    integ = make_stage("integrator", scene["integrator"])
    steps = 16
    integ.setup(system, steps)
    state = integ.initial_state(system)
    r0 = _feet_radius(system, state.q)
    contacts = 0
    for _ in range(steps):
        state = integ.step(system, state)
        q = state.q.reshape(-1)
        assert term.invalid(q) is None
        assert term.min_distance(q) > 0.0
        contacts = max(contacts, term.report(q)["contacts"])
    assert contacts >= 6
    assert _feet_radius(system, state.q) > r0 + 0.01


def test_the_dropped_ball_comes_to_rest_and_its_energy_never_rises():
    """scenes/ball_drop.json (135 DOFs, friction 0.3) on a coarse quadrature (6 x 6 rays, 2 points an interval),
    at dt = 20 ms for 3 s. Its energy E = kinetic + elastic + coupling + gravity's potential + the barrier's,
    kappa times IPC Toolkit's barrier potential evaluated here (the term's value also holds the lagged friction's
    incremental potential, which is no energy).

    Backward Euler's discrete balance, with g the residual Newton leaves (the incremental potential's gradient):
    E_n+1 - E_n = -|v_n+1 - v_n|_M^2 / 2 - (friction's work, >= 0) + [V(x_n+1) - V(x_n) - grad V(x_n+1) . dx]
    + g . dx. Gravity is linear and the plane barrier convex in q (convex in a distance affine in q), so the
    bracket is at most the neo-Hookean energy's non-convexity, and the only other rise is g . dx <= |g| |dx|:
    no step may raise E by more than |g| |dx| (Newton's tolerance, 1e-8 of the step's first residual) plus
    the rounding of the sum, 1e-12 of its parts (the line search's own tolerance), nor E rise above E_0 by more
    than the sum of those. Before the first contact it falls freely: E_n = -n m g^2 h^2 / 2 exactly (backward
    Euler's dissipation of a uniform fall), m = rho 4/3 pi r^3. At rest: the kinetic energy over the last
    0.5 s below 1e-6 of the energy released, m g 0.15 m, and the contact force the weight to 0.1 %.
    (At the scene's own dt = 10 ms the ball first balances on the pole of its tessellation, a vertex and an
    unstable rest, rolls off it between 0.6 and 1 s and still rocks on its facets at 2 s, 1e-3 J: backward
    Euler damps that rocking more slowly at the smaller step.)"""
    h, steps = 0.02, 150
    log = []  # per step: Newton's last residual [N] and the barrier stiffness the step used

    def each(system, integ, state):
        log.append((integ.info(system)["last_residuals"][-1], system.terms.terms[0].kappa))

    scene = json.loads((SCENES / "ball_drop.json").read_text())
    m = scene["materials"][0]["density"] * 4.0 / 3.0 * np.pi * scene["geometry"]["radius"] ** 3
    system, states = _run("ball_drop", steps, each=each, integrator={"type": "newton_euler", "dt": h},
                          quadrature={"type": "raycast", "grid": [6, 6], "points_per_interval": 2})
    term = system.terms.terms[0]
    assert len({k for _, k in log}) == 1  # IPC's doubling of kappa never triggered: one barrier throughout
    kappa = log[0][1]
    barrier = ipctk.BarrierPotential(term.dhat, kappa)

    def energy(s):
        q, v = s.q.reshape(-1), s.v.reshape(-1)
        e = system.energies(q, v)
        V, col = term._collisions(q)  # the term's own collision set; its energy is evaluated here, not taken
        parts = [e["kinetic"], e["elastic"], e["coupling"], e["external"],
                 float(barrier(col, term.mesh, V)) if len(col) else 0.0]
        return sum(parts), 1e-12 * sum(abs(p) for p in parts), e["kinetic"], len(col)

    E = [energy(s) for s in states]
    fd = system.free_dofs
    allowed = 0.0
    free_fall = True
    for n in range(steps):
        dx = (states[n + 1].q - states[n].q).reshape(-1)[fd]
        bound = np.linalg.norm(dx) * log[n][0] + E[n][1] + E[n + 1][1]
        assert E[n + 1][0] - E[n][0] <= bound, f"step {n + 1}"
        allowed += bound
        assert E[n + 1][0] <= E[0][0] + allowed, f"step {n + 1}"
        free_fall = free_fall and E[n + 1][3] == 0
        if free_fall:
            assert E[n + 1][0] == pytest.approx(-(n + 1) * 0.5 * m * G * G * h * h, rel=1e-6)
    assert not free_fall  # it landed
    released = m * G * 0.15
    assert max(k for _, _, k, _ in E[-int(0.5 / h):]) < 1e-6 * released
    assert term.report(states[-1].q.reshape(-1))["normal_force_N"] == pytest.approx(m * G, rel=1e-3)
