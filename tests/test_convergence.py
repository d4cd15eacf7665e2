"""The cantilever converges under refinement with the convergent formulation (docs/convergence.md).

Small sizes only (2, 4, 8 slabs: 10, 18, 34 parts); the full study is
benchmarks/convergence/study.py. Reference: the converged 3-D tip deflection 14.722 mm.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "convergence"))

from common import REF_TIP, StaticCantilever, kinematics, refit  # noqa: E402

from smem_core.kinematics.coupling import held_parts  # noqa: E402
from smem_plugins.origins.cells import BoxCellOrigins  # noqa: E402
from smem_plugins.quadrature.raycast_aligned import AlignedRaycastQuadrature  # noqa: E402

WEIGHTS = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}
SOLVE = dict(error="own", clamp="field", clamp_kappa=1e4, kappa=1.0)


def _quadrature(level: str) -> AlignedRaycastQuadrature:
    tp, m = (4, 8) if level == "A" else (6, 12)
    return AlignedRaycastQuadrature(grid=[2, 2], transverse_points=tp, points_per_interval=m)


def _convergent(slabs: int, level: str = "A"):
    km = kinematics(slabs, weighting=WEIGHTS, quadrature=_quadrature(level), origins=BoxCellOrigins())
    return refit(km, "shared")


@pytest.fixture(scope="module")
def errors():
    out = {}
    for n in (2, 4, 8):
        out[n] = StaticCantilever(_convergent(n)).solve(**SOLVE).tip_field_center / REF_TIP - 1.0
    return out


def test_tip_error_decreases_monotonically_from_the_stiff_side(errors):
    e = [errors[n] for n in (2, 4, 8)]
    assert all(x < 0 for x in e), f"errors {e}: the Ritz solution should be stiffer than the reference"
    # each doubling of the slabs cuts the error by more than half (measured: 2.7 and 2.6)
    assert abs(e[1]) < 0.45 * abs(e[0]) and abs(e[2]) < 0.45 * abs(e[1]), e
    assert abs(e[2]) <= 0.05, f"34 parts: {100 * e[2]:.2f} % (target: within 5 %)"


def test_result_is_stable_under_quadrature_refinement():
    a = StaticCantilever(_convergent(4, "A")).solve(**SOLVE).tip_field_center
    b = StaticCantilever(_convergent(4, "B")).solve(**SOLVE).tip_field_center
    assert abs(a - b) <= 0.005 * REF_TIP, (a, b)


def test_error_coefficient_needs_no_tuning():
    sc = StaticCantilever(_convergent(4))
    tips = [sc.solve(**{**SOLVE, "kappa": k}).tip_field_center for k in (0.01, 1.0, 100.0)]
    assert max(tips) - min(tips) <= 0.002 * REF_TIP, tips


def test_paper_error_term_decides_the_answer():
    # the diagnosis: with the paper's error term and clamp the answer follows kappa
    km = kinematics(4, quadrature={"type": "raycast", "grid": [8, 8], "points_per_interval": 32})
    sc = StaticCantilever(km)
    soft = sc.solve(kappa=0.01).tip_field_center / REF_TIP - 1.0
    stiff = sc.solve(kappa=100.0).tip_field_center / REF_TIP - 1.0
    assert soft > 1.0 and stiff < -0.5, (soft, stiff)


def _quadratic_motion(km):
    """Control points of the surfaces moved by a quadratic displacement, and the displacement."""
    from smem_core.testing import control_points_for, quadratic_displacement

    return control_points_for(km, quadratic_displacement), quadratic_displacement


@pytest.mark.parametrize("local", [False, True])
def test_shared_fits_reproduce_quadratic_displacements(local):
    # exact: the shared polynomial of a slab is determined by its four faces, and the local
    # corrections fit a residual that is zero for a quadratic motion
    km = refit(_convergent(2), "shared", local=local)
    q, u = _quadratic_motion(km)
    X = km.quadrature_points
    np.testing.assert_allclose(km.deform(q), X + u(X), atol=1e-12)
    # the paper's per-part fits do not (a planar part does not see how the motion varies across it)
    km0 = kinematics(2, weighting=WEIGHTS, quadrature=_quadrature("A"), origins=BoxCellOrigins())
    q0, _ = _quadratic_motion(km0)
    assert np.abs(km0.deform(q0) - (X + u(X))).max() > 1e-5


def test_box_cells_give_one_origin_per_slab_and_aligned_quadrature_integrates_the_beam():
    km = _convergent(4)
    assert km.fit.part_origin.tolist() == [0] * 4 + [1] * 4 + [2] * 4 + [3] * 4 + [0, 3]
    assert km.quadrature.total_volume == pytest.approx(0.01, rel=1e-12)
    assert km.quadrature.centroid() == pytest.approx([0.5, 0.0, 0.0], abs=1e-12)
    held = held_parts(km.model.offsets(), km.q0[:, 0] <= 1e-9)
    assert np.flatnonzero(held).tolist() == [16]  # the end cap at x = 0


def test_aligned_quadrature_without_alignment_is_the_raycast_rule_and_integrates_curved_solids():
    from smem_plugins.geometry.generators import sphere
    from smem_plugins.quadrature.raycast import RaycastQuadrature

    model = sphere(1.0)
    plain = RaycastQuadrature(grid=[6, 5], points_per_interval=3, axis="x", moment_fit=False).build(model)
    same = AlignedRaycastQuadrature(grid=[6, 5], points_per_interval=3, transverse_points=1, breakpoints="none", axis="x",
                                    align_cells=False, moment_fit=False).build(model)
    np.testing.assert_allclose(same.points, plain.points, atol=1e-14)
    np.testing.assert_allclose(same.volumes, plain.volumes, rtol=1e-13)
    fine = AlignedRaycastQuadrature(grid=[16, 16], points_per_interval=2, transverse_points=2).build(model)
    assert fine.total_volume == pytest.approx(4.0 / 3.0 * np.pi, rel=2e-3)


def _scene_tip_error(slabs: int, fit: str = "shared") -> float:
    """Static tip deflection error of the convergent formulation selected through a scene."""
    from smem_core.scene import load_scene
    from smem_core.simulation import build_system

    scene = load_scene({
        "geometry": {"type": "slab_beam", "slabs": slabs, "degree": 2},
        "kinematics": {"order": 2, "fit": fit, "origins": {"type": "box_cells"}, "weights": WEIGHTS},
        "quadrature": {"type": "raycast_aligned"},
        "materials": [{"type": "linear", "youngs_modulus": 1e8, "poisson_ratio": 0.3, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-6, -1, -1], [1e-6, 1, 1]]}}],
        "coupling": {"error": "own"},
        "integrator": {"type": "quasi_static"},
        "steps": 1,
    })
    system, _ = build_system(scene, cache=False)
    integ = scene.stage("integrator")
    integ.setup(system, 1)
    state = integ.step(system, integ.initial_state(system))
    q0 = system.disc.q0
    q = np.asarray(state.q).reshape(-1, 3)
    tip = np.abs(q0[:, 0] - 1.0) < 1e-9  # the control points of the free end cap
    return float(-(q - q0)[tip, 1].mean() / 14.722e-3 - 1.0)


def test_the_convergent_formulation_is_selectable_from_a_scene():
    # the same formulation through kinematics.fit = shared, origins box_cells, coupling.error = own:
    # from the stiff side, decreasing, within 5 % at 34 parts (3-D reference 14.722 mm, docs/design.md section 13)
    e4, e8 = _scene_tip_error(4), _scene_tip_error(8)
    assert e4 < e8 < 0 and abs(e8) < 0.05


def test_local_corrections_converge_faster_through_a_scene():
    # kinematics.fit = shared_local adds each part's own fit of what the shared quadratic leaves:
    # stiff side, decreasing, and closer to the reference than shared alone (measured -7.3 / -2.2 %
    # at 4 / 8 slabs against -10.2 / -3.9 %; benchmarks/results/cantilever_accuracy)
    e4, e8 = _scene_tip_error(4, "shared_local"), _scene_tip_error(8, "shared_local")
    assert e4 < e8 < 0 and abs(e8) < 0.03
    assert abs(e8) < abs(_scene_tip_error(8, "shared"))


def _twist_energy_ratio(fit: str, slabs: int = 8) -> float:
    """Strain energy of a small static end twist over Saint-Venant's G J theta^2 / (2 L)."""
    import json

    from smem_core.bench.mechanics import Mechanics
    from smem_core.bench.references import Cantilever
    from smem_core.pipeline import build
    from smem_core.scene import load_scene

    data = json.loads((ROOT / "scenes" / "twist.json").read_text())
    data["geometry"]["slabs"] = slabs
    data["kinematics"] = {"order": 2, "fit": fit, "origins": {"type": "box_cells"}, "weights": WEIGHTS}
    data["quadrature"] = {"type": "raycast_aligned", "grid": [2, 2], "transverse_points": 4, "points_per_interval": 8}
    data["coupling"] = {"error": "own"}
    data["materials"] = [{"type": "linear", "youngs_modulus": 1e8, "poisson_ratio": 0.3, "density": 1000.0}]
    data["boundary_conditions"][1].update(angular_velocity=0.01, total_angle=None)
    data.update(integrator={"type": "quasi_static"}, steps=1, output=[])
    scene = load_scene(data)
    energy = Mechanics(scene, build(scene)).values("twist_energy")["twist_energy"]
    return energy / Cantilever.from_scene(scene.data).torsion_energy(0.01)


def test_shared_fits_lock_torsion_and_local_corrections_release_it():
    # one quadratic across a square section cannot warp (the lowest warping mode of a square,
    # y z (y^2 - z^2), is quartic), so the shared fit's twist energy is the unwarped section's:
    # G I_p theta^2 / (2 L), I_p / J = (a^4 / 6) / (0.1406 a^4) = 1.186 (Saint-Venant)
    locked = _twist_energy_ratio("shared")
    assert locked == pytest.approx(1.0 / 6.0 / 0.140577, rel=0.02)
    # the parts' own corrections give the warping back: within 4 % of Saint-Venant at 34 parts
    # (restrained ends add about 0.3 %; measured +2.3 % against the P2 peer)
    assert 1.0 < _twist_energy_ratio("shared_local") < 1.04
