"""A model far from the coordinate origin behaves as the same model at the origin.

Mathematics: the method is invariant under translation of the rest geometry (the fits are centred at
their origins, the weights depend on distances and rays, the energies on F and on the error of each
fit), so preprocessing and a static solve of a box 1 km from the origin must give the operators and
displacements of the box at the origin, up to the rounding of positions there (eps * 1000 m / 0.2 m,
about 1e-12 relative). Before the thresholds took that rounding into account and the energies were
evaluated about the rest state, the far box was refused ("rank deficient"), its surface samples got
other weights, its error term a spurious rest force of 10 N and its static solve stalled.
"""
import numpy as np
import pytest

from smem_core.dynamics.energies import QuadraticTerm
from smem_core.pipeline import build_from_parts
from smem_core.simulation import build_system
from smem_core.scene import load_scene
from smem_core.testing import make_stage
from smem_plugins.geometry import generators

FAR = 1000.0  # m, 5,000 box lengths
SMOOTH = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}
QUAD = {"type": "raycast", "grid": [4, 4], "points_per_interval": 6}
FORMULATIONS = {
    "paper": ({}, {"error": "blend"}),
    "convergent": ({"fit": "shared_local", "origins": {"type": "grouped"}, "weights": SMOOTH}, {"error": "own"}),
    "default": ({}, {}),  # the scene default (kinematics.formulation "convergent"): 1.5e-11 at 1 km measured
}


def _scene(offset: float, formulation: str) -> dict:
    kin, coupling = FORMULATIONS[formulation]
    return {"geometry": {"type": "box", "lower": [offset, 0.0, 0.0], "upper": [offset + 0.2, 0.1, 0.1], "degree": 2},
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
