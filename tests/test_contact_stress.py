"""The contact stress audit: a state whose surfaces cross (a ball through the ground plane, two balls through
each other) is classified ``intersecting`` by the stress runner's monitor, a state with the surfaces apart is
not, and a short contact run is audited after every step.

Two coarse balls (one sphere patch each, 6 x 6 rays); the crossing states are rigid translations of the rest
state, so nothing but the contact audit can object to them before the energy is evaluated.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from smem_core.bench import stress
from smem_core.bench.stress import Monitor, apply_point, configurations, load_stress_suite, run_one
from smem_core.linalg import blas_threads
from smem_core.simulation import build_system
from smem_core.stages.integrator import State
from smem_core.testing import make_stage

ROOT = Path(__file__).resolve().parents[1]
COARSE = {"type": "raycast", "grid": [6, 6], "points_per_interval": 2}
RUBBER = {"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.4, "density": 1000.0}


def _ball(name, x):
    return {"name": name, "geometry": {"type": "sphere", "radius": 0.1, "center": [x, 0.0, 0.2]},
            "quadrature": COARSE, "materials": [RUBBER]}


TWO_BALLS = {
    "bodies": [_ball("left", -0.12), _ball("right", 0.12)],
    "terms": [{"type": "ipc", "planes": [{"point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}]}],
    "integrator": {"type": "newton_euler", "dt": 0.01},
    "output": [],
}


@pytest.fixture(scope="module")
def two_balls():
    """The system of TWO_BALLS, its rest state and a monitor started there."""
    with blas_threads(1):
        system, _ = build_system(TWO_BALLS, cache=False)
        integ = make_stage("integrator", TWO_BALLS["integrator"])
        integ.setup(system, 1)
        rest = integ.initial_state(system)
        monitor = Monitor(system, rest, static=False, limits=stress.DEFAULT_LIMITS)
        yield system, rest, monitor


def _moved(system, rest, body: int, by) -> State:
    """The rest state with one body's control points translated by ``by`` [m], at rest, after one step."""
    q = np.array(rest.q, dtype=float)
    q[system.disc.bodies[body].slice("control_points")] += np.asarray(by, dtype=float)
    return State(q=q, v=np.zeros_like(q), t=0.01, step=1)


def test_a_state_with_the_surfaces_apart_passes_the_audit(two_balls):
    system, rest, monitor = two_balls
    # the balls 4 cm apart; the left one 1 mm above the plane (beyond dhat = 1e-3 l = 0.54 mm), then 0.1 mm
    for gap in (1e-3, 1e-4):
        assert monitor.audit_contacts(_moved(system, rest, 0, [0.0, 0.0, gap - 0.1]).q.reshape(-1)) is None
    # the left ball's pole is its lowest surface point: the smallest gap is its 0.1 mm
    assert monitor.min_contact_distance == pytest.approx(1e-4, rel=1e-6)
    assert monitor.contact_audits == 2


def test_a_ball_through_the_ground_plane_is_intersecting(two_balls):
    system, rest, monitor = two_balls
    bad = monitor.check(rest, _moved(system, rest, 1, [0.0, 0.0, -0.15]), 0.01)
    assert bad is not None and bad[0] == "intersecting"
    assert "behind planes[0]" in bad[1]


def test_two_balls_through_each_other_are_intersecting_by_ipctks_own_test(two_balls):
    system, rest, monitor = two_balls
    # the left ball moved 8 cm to the right: its centre 4 cm from the other's, both well above the plane
    bad = monitor.check(rest, _moved(system, rest, 0, [0.08, 0.0, 0.0]), 0.01)
    assert bad is not None and bad[0] == "intersecting"
    assert "has_intersections" in bad[1] and "behind" not in bad[1]


def test_a_short_drop_is_audited_after_every_step_and_stays_apart():
    """The ball of scenes/ball_drop.json thrown down at 3 m/s: it reaches the plane after about 0.05 s and is
    audited after each of its 10 steps, its smallest gap positive and within the barrier's reach."""
    scene = json.loads((ROOT / "scenes" / "ball_drop.json").read_text())
    sc, run = apply_point(scene, {"quadrature": COARSE, "initial_velocity": [0.0, 0.0, -3.0], "integrator.dt": 0.01})
    limits = {**stress.DEFAULT_LIMITS, "max_steps": 10, "min_steps": 10, "duration": 0.1, "timeout_s": 60.0}
    row = run_one({"id": 0, "group": "t", "base": "ball", "point": {}, "scene": sc, "run": run, "limits": limits})
    assert row["classification"] == "stable", row["message"]
    assert row["steps_done"] == row["contact_audits"] == 10
    dhat = 1e-3 * 0.2 * np.sqrt(3.0)  # 1e-3 of the ball's bounding-box diagonal
    assert 0.0 < row["min_contact_distance_m"] < dhat


def test_the_contact_stress_suite_loads_and_sweeps_what_it_says():
    suite = load_stress_suite(ROOT / "benchmarks" / "suites" / "contact_stress.json")
    runs = configurations(suite)
    assert len(runs) <= 40
    assert all(r["scene"]["integrator"]["type"] == "newton_euler" for r in runs)
    assert all(r["scene"]["terms"][0]["type"] == "ipc" for r in runs)
    swept = {p for r in runs for p in r["point"]}
    assert {"integrator.dt", "initial_velocity", "terms.0.pressure", "terms.0.dhat", "terms.0.friction",
            "materials.0.youngs_modulus"} <= swept
