"""Energy terms (stage kind ``term``): every registered term passes check_term, the check can fail, and the
integrators sum terms with the built-in energies (expected values from force balance)."""
from __future__ import annotations

import numpy as np
import pytest

from smem_core.errors import SmemError
from smem_core.plugin_host import get_registry
from smem_core.simulation import build_system
from smem_core.testing import check_term, make_stage, small_system

#: a configuration per registered term type, with the states where it is active (the small "box" model of
#: smem_core.testing spans [0, 0.2] x [0, 0.1] x [0, 0.1] m)
_NEAR_FLOOR = {"planes": [{"point": [0.0, 0.0, -0.0005], "normal": [0.0, 0.0, 1.0]}], "dhat": 0.001}


def _near_rest(system):
    rng = np.random.default_rng(3)
    q0 = system.q0.reshape(-1)
    return [q0, q0 + 1e-4 * rng.standard_normal(q0.size)]


def _sliding(system):
    """Steps that start at rest and slide 0.1 mm/s (inside friction's smooth static range) or move at random."""
    rng = np.random.default_rng(1)
    q0 = system.q0.reshape(-1)
    slide = np.zeros((q0.size // 3, 3))
    slide[:, 0], slide[:, 1] = 1e-6, -0.5e-6  # over check_term's dt = 0.01 s
    return [(q0, q0 + slide.reshape(-1)), (q0, q0 + 1e-5 * rng.standard_normal(q0.size))]


#: per registered term type, the cases ``(config, states, h)`` it is checked in; h is the finite-difference step
#: [m] (None: check_term's default), small for friction, whose smooth static range is eps_v dt = 2.4e-6 m here
CONFIGS = {
    "spring_to_point": [({"region": {"box": [[-1, -1, -1], [0.05, 1, 1]]}, "stiffness": 500.0,
                          "offset": [0.0, 0.0, 0.01]}, None, None)],
    "penalty_planes": [({"planes": [{"point": [0.0, 0.0, 0.002], "normal": [0.0, 0.0, 1.0]}]}, None, None)],
    "ipc": [(_NEAR_FLOOR, _near_rest, None), ({**_NEAR_FLOOR, "friction": 0.5}, _sliding, 1e-8)],
}
CASES = [(name, i) for name in get_registry().types("term") for i in range(max(len(CONFIGS.get(name, [])), 1))]


@pytest.mark.parametrize("name, case", CASES)
def test_every_registered_term_passes_check_term(name, case):
    if name not in CONFIGS:
        pytest.fail(f'term "{name}" has no configuration in tests/test_terms.py CONFIGS: add one where it is active')
    config, states, h = CONFIGS[name][case]
    check_term(get_registry().get("term", name), config, states=states, h=h)


def test_check_term_catches_a_wrong_gradient():
    base = get_registry().get("term", "spring_to_point")

    class Wrong(base):
        """A spring whose gradient is 10 % too large."""

        type = "wrong_spring"

        def gradient(self, q):
            return 1.1 * super().gradient(q)

    with pytest.raises(AssertionError, match="gradient"):
        check_term(Wrong, CONFIGS["spring_to_point"][0][0])


def test_check_term_catches_a_step_bound_that_lets_the_surface_cross():
    base = get_registry().get("term", "ipc")

    class NoCCD(base):
        """IPC without collision detection: every step allowed."""

        type = "no_ccd"

        def max_step(self, q, dq):
            return 1.0

    with pytest.raises(AssertionError, match="max_step allowed"):
        check_term(NoCCD, _NEAR_FLOOR, states=_near_rest)


def test_springs_hold_a_free_box_against_gravity():
    """No pins: springs of stiffness k on every control point carry the weight, so in equilibrium their
    forces sum to m g: the mean vertical displacement of the control points is -m g / (k N) (elastic and
    coupling forces sum to zero on any state: both energies are invariant under translation)."""
    k = 2e4
    spring = make_stage("term", {"type": "spring_to_point", "region": {"box": [[-1, -1, -1], [1, 1, 1]]},
                                 "stiffness": k})
    system = small_system({"type": "linear", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": 1000.0},
                          loads=[{"type": "gravity", "acceleration": [0.0, 0.0, -9.8]}], terms=[spring])
    integ = make_stage("integrator", {"type": "newton_euler", "dt": 1.0})
    integ.setup(system, 40)
    st = integ.initial_state(system)
    for _ in range(40):  # backward Euler with a long step damps to the equilibrium
        st = integ.step(system, st)
    u = (st.q - system.q0)[:, 2]
    N = system.n_control_points
    expected = -system.report["mass_kg"] * 9.8 / (k * N)
    assert abs(u.mean() - expected) <= 1e-6 * abs(expected)
    assert np.linalg.norm(st.v) < 1e-6 * np.linalg.norm(st.q - system.q0)


def test_terms_enter_the_energies_and_the_step_takes_dt():
    spring = make_stage("term", {"type": "spring_to_point", "region": {"box": [[-1, -1, -1], [1, 1, 1]]},
                                 "stiffness": 10.0, "offset": [0.0, 0.0, 0.01]})
    system = small_system(terms=[spring])
    e = system.energies(system.q0.reshape(-1), np.zeros(system.n_dofs))
    # every control point 1 cm from its spring's anchor: 1/2 k (0.01)^2 each
    assert e["term:spring_to_point"] == pytest.approx(0.5 * 10.0 * 1e-4 * system.n_control_points, rel=1e-12)
    integ = make_stage("integrator", {"type": "newton_euler", "dt": 0.01})
    integ.setup(system, 2)
    st = integ.step(system, integ.initial_state(system), dt=0.005)
    assert st.t == pytest.approx(0.005) and st.step == 1
    assert np.all(st.q[:, 2] >= system.q0[:, 2] - 1e-12)  # pulled up, towards the anchors


def test_a_step_bounding_term_is_refused_by_the_linearly_implicit_euler():
    scene = {"geometry": {"type": "box", "lower": [0, 0, 0.01], "upper": [0.2, 0.1, 0.11], "degree": 2},
             "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
             "kinematics": {"formulation": "paper"},
             "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3}],
             "terms": [{"type": "ipc", "planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]}],
             "integrator": {"type": "linearly_implicit_euler"}, "steps": 1}
    system, _ = build_system(scene, cache=False)
    with pytest.raises(SmemError, match=r"\$\.terms\[0\].*newton_euler"):
        make_stage("integrator", scene["integrator"]).setup(system, 1)


def test_an_initial_rigid_velocity_has_the_momentum_of_the_body_and_keeps_it():
    """initial_velocity v and initial_angular_velocity w about the centre of mass c: the momentum at t = 0 is
    m v exactly (sum of rho dV (v + w x (X - c)) = m v), and without loads backward Euler keeps it (the internal
    forces sum to zero)."""
    scene = {"geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "degree": 2},
             "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": 1000.0}],
             "initial_velocity": [0.5, -0.2, 1.0], "initial_angular_velocity": [0.0, 0.0, 3.0],
             "integrator": {"type": "newton_euler", "dt": 0.01}, "steps": 10}
    system, _ = build_system(scene, cache=False)
    integ = make_stage("integrator", scene["integrator"])
    integ.setup(system, 10)
    st = integ.initial_state(system)
    m = system.report["mass_kg"]
    np.testing.assert_allclose(system.momentum(st.v.reshape(-1)), m * np.array([0.5, -0.2, 1.0]), rtol=1e-12,
                               atol=1e-12 * m)
    assert np.ptp(st.v[:, 0]) > 0.1  # the rotation about z is there: the points move differently in x
    for _ in range(10):
        st = integ.step(system, st)
    np.testing.assert_allclose(system.momentum(st.v.reshape(-1)), m * np.array([0.5, -0.2, 1.0]), rtol=1e-8)
