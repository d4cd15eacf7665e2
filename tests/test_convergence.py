"""The cantilever converges under refinement with the convergent formulation (docs/convergence.md).

Small sizes only (2, 4, 8 slabs: 10, 18, 34 parts); the full study is the suites
benchmarks/suites/cantilever_ablations.json and cantilever_paper_ablations.json. Every solve goes through a scene, as a user runs it. Reference: the
converged 3-D tip deflection 14.722 mm.
"""
from pathlib import Path

import numpy as np
import pytest

from smem_core.kinematics.coupling import held_parts
from smem_core.pipeline import build
from smem_core.scene import load_scene
from smem_plugins.quadrature.raycast_aligned import AlignedRaycastQuadrature

ROOT = Path(__file__).resolve().parents[1]
REF_TIP = 14.722e-3  # m, the converged 3-D tip deflection (docs/design.md section 13)
WEIGHTS = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}


def _cantilever(slabs: int, level: str = "A", kappa: float = 1.0, paper: bool = False, fit: str = "shared"):
    """The scene of the reference cantilever (docs/design.md section 13) on a slab beam of ``slabs`` slabs:
    L = 1 m, 0.1 x 0.1 m section, the x = 0 end pinned, linear material E = 1e8 Pa, nu = 0.3,
    rho = 1000 kg/m^3, gravity 9.8 m/s^2 along -y, one static step. The convergent formulation
    (``fit`` on box-cell origins, the own error term) with the aligned quadrature of ``level``
    A (4 transverse points, 8 per interval) or B (6, 12); ``paper``: the paper's formulation on the
    plain ray-cast rule (8 x 8 rays, 32 points per interval)."""
    if paper:
        kinematics = {"order": 2, "formulation": "paper"}
        quadrature = {"type": "raycast", "grid": [8, 8], "points_per_interval": 32}
        coupling = {"kappa": kappa}
    else:
        tp, m = (4, 8) if level == "A" else (6, 12)
        kinematics = {"order": 2, "fit": fit, "origins": {"type": "box_cells"}, "weights": WEIGHTS}
        quadrature = {"type": "raycast_aligned", "grid": [2, 2], "transverse_points": tp, "points_per_interval": m}
        coupling = {"error": "own", "kappa": kappa}
    return load_scene({
        "geometry": {"type": "slab_beam", "slabs": slabs, "degree": 2},
        "kinematics": kinematics,
        "quadrature": quadrature,
        "materials": [{"type": "linear", "youngs_modulus": 1e8, "poisson_ratio": 0.3, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-6, -1, -1], [1e-6, 1, 1]]}}],
        "coupling": coupling,
        "integrator": {"type": "quasi_static"},
        "steps": 1,
        "output": [],
    })


def _tip(scene, kin=None) -> float:
    """Static tip deflection [m] of a scene: the bench measure ``tip_deflection`` (-u_y of the
    deformation map at the free end's centre (L, 0, 0), after the scene's quasi-static solve).
    ``kin``: the scene's kinematic model when already built (the coupling is no input of it)."""
    from smem_core.bench.mechanics import Mechanics

    return Mechanics(scene, build(scene) if kin is None else kin).values("tip_deflection")["tip_deflection"]


@pytest.fixture(scope="module")
def errors():
    return {n: _tip(_cantilever(n)) / REF_TIP - 1.0 for n in (2, 4, 8)}


def test_tip_error_decreases_monotonically_from_the_stiff_side(errors):
    e = [errors[n] for n in (2, 4, 8)]
    assert all(x < 0 for x in e), f"errors {e}: the Ritz solution should be stiffer than the reference"
    # each doubling of the slabs cuts the error by more than half (measured: -26.9, -10.1, -3.9 %,
    # ratios 2.65 and 2.62)
    assert abs(e[1]) < 0.45 * abs(e[0]) and abs(e[2]) < 0.45 * abs(e[1]), e
    assert abs(e[2]) <= 0.05, f"34 parts: {100 * e[2]:.2f} % (target: within 5 %)"


def test_result_is_stable_under_quadrature_refinement():
    # measured: 13.228 and 13.257 mm (0.20 % of the reference apart)
    a = _tip(_cantilever(4, "A"))
    b = _tip(_cantilever(4, "B"))
    assert abs(a - b) <= 0.005 * REF_TIP, (a, b)


def test_error_coefficient_needs_no_tuning():
    # measured: the three tips within 2e-8 m (1e-6 of the reference)
    kin = build(_cantilever(4))
    tips = [_tip(_cantilever(4, kappa=k), kin) for k in (0.01, 1.0, 100.0)]
    assert max(tips) - min(tips) <= 0.002 * REF_TIP, tips


def test_paper_error_term_decides_the_answer():
    # the diagnosis: with the paper's error term and clamp the answer follows kappa
    # (measured: +226 % at kappa = 0.01, -77 % at kappa = 100)
    kin = build(_cantilever(4, paper=True))
    soft = _tip(_cantilever(4, kappa=0.01, paper=True), kin) / REF_TIP - 1.0
    stiff = _tip(_cantilever(4, kappa=100.0, paper=True), kin) / REF_TIP - 1.0
    assert soft > 1.0 and stiff < -0.5, (soft, stiff)


def _quadratic_motion(km):
    """Control points of the surfaces moved by a quadratic displacement, and the displacement."""
    from smem_core.testing import control_points_for, quadratic_displacement

    return control_points_for(km, quadratic_displacement), quadratic_displacement


@pytest.mark.parametrize("fit", ["shared", "shared_local"])
def test_shared_fits_reproduce_quadratic_displacements(fit):
    # exact: the shared polynomial of a slab is determined by its four faces, and the local
    # corrections fit a residual that is zero for a quadratic motion
    km = build(_cantilever(2, fit=fit))
    q, u = _quadratic_motion(km)
    X = km.quadrature_points
    np.testing.assert_allclose(km.deform(q), X + u(X), atol=1e-12)
    # the paper's per-part fits do not (a planar part does not see how the motion varies across it)
    km0 = build(_cantilever(2, fit="per_part"))
    np.testing.assert_allclose(km0.quadrature_points, X, atol=1e-14)
    q0, _ = _quadratic_motion(km0)
    assert np.abs(km0.deform(q0) - (X + u(X))).max() > 1e-5


def test_box_cells_give_one_origin_per_slab_and_aligned_quadrature_integrates_the_beam():
    km = build(_cantilever(4))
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
    return float(-(q - q0)[tip, 1].mean() / REF_TIP - 1.0)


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
