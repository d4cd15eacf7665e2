"""The curved study's modal and twist measures through ``smem bench`` (the path the published tables take).

Expected values: mathematics (Saint-Venant torsion of a round bar is exact; a round section's two bending
planes have one frequency; linear elasticity's energy is quadratic in the angle) and the P2 peer's
extrapolated third frequency of the cylinder (26.804 Hz, benchmarks/results/cylinder_convergence).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from smem_core.bench.harness import run_suite
from smem_core.bench.measures import make_reference
from smem_core.errors import SmemError

ROOT = Path(__file__).resolve().parents[1]


def _suite(name: str, sweep: dict, **changes) -> dict:
    data = json.loads((ROOT / "benchmarks" / "suites" / f"{name}.json").read_text())
    data["scene"] = str((ROOT / "benchmarks" / "suites" / data["scene"]).resolve())
    data.update(sweep=sweep, plots=[], warmup=0, peers=[], **changes)
    return data


def test_the_cylinder_twist_suite_compares_with_saint_venant(tmp_path):
    suite = _suite("cylinder_twist", {"zip": {"geometry.refine.u": [4, 4],
                                              "boundary_conditions.1.angular_velocity": [0.001, 0.002]}})
    # the suite's number is G J theta^2 / (2 L) (mathematics)
    E, nu, R, L, theta = 1e8, 0.3, 0.05, 1.0, 0.001
    exact = E / (2 * (1 + nu)) * math.pi * R ** 4 / 2 * theta ** 2 / (2 * L)
    assert suite["reference"]["twist_energy"] == pytest.approx(exact, rel=1e-12)
    small, large = run_suite(suite, tmp_path, plots=False, log=lambda *a: None)["rows"]
    assert small["status"] == large["status"] == "ok"
    # the default at 4 segments: -0.025 % (benchmarks/results/cylinder_twist); a locked or a hinged section
    # would be tens of per cent off
    assert abs(small["errors"]["twist_energy_signed"]) < 0.005
    # quadratic in the angle: the linear material's spurious strain from the rotation, theta^2 / 2, adds a
    # theta^2-relative part (+0.88 % at 0.01 rad, so about 4e-4 at 0.002 rad)
    assert large["values"]["twist_energy"] == pytest.approx(4.0 * small["values"]["twist_energy"], rel=1e-3)


def test_three_frequencies_of_the_cylinder(tmp_path):
    suite = _suite("cylinder_convergence", {"cartesian": {"geometry.refine.u": [8]}},
                   measures=["first_frequency", "second_frequency", "third_frequency"],
                   reference={"type": "closed_form", "third_frequency": 26.8041})
    (row,) = run_suite(suite, tmp_path, plots=False, log=lambda *a: None)["rows"]
    v = row["values"]
    assert v["first_frequency"] <= v["second_frequency"] <= v["third_frequency"]
    # a round section bends alike in both planes
    assert v["second_frequency"] == pytest.approx(v["first_frequency"], rel=1e-3)
    # the second bending mode, against the P2 peer (+2.07 % measured at N = 8)
    assert abs(row["errors"]["third_frequency_signed"]) < 0.03


def test_a_closed_form_reference_takes_numbers_only():
    ref = make_reference({"type": "closed_form", "twist_energy": 1.5})
    assert ref.values({}) == {"twist_energy": 1.5}
    with pytest.raises(SmemError, match="twist_energy.*numbers"):
        make_reference({"type": "closed_form", "twist_energy": "peer"}).values({})


def test_kappa_moves_neither_the_deflection_nor_the_three_frequencies(tmp_path):
    # the default's error term acts on the motions the fits do not see, and its mass follows its stiffness
    # (coupling.kappa_mass null = 0.001 kappa with the kernel error term): those motions' frequencies stay where they are and the rest of the
    # system does not see them. With kappa_mass fixed at 0.1, kappa = 0.01 brought a motion held by the error
    # term alone down to 15.8 Hz, below the cylinder's second bending mode (third frequency -41 %, measured).
    # Issue target: less than 0.5 % over kappa 0.01 ... 100.
    suite = _suite("cylinder_convergence", {"cartesian": {"geometry.refine.u": [4], "coupling.kappa": [0.01, 1.0, 100.0]}},
                   measures=["end_deflection", "first_frequency", "second_frequency", "third_frequency"],
                   reference={"type": "none"})
    rows = run_suite(suite, tmp_path, plots=False, log=lambda *a: None)["rows"]
    assert [r["status"] for r in rows] == ["ok"] * 3
    for key in ("end_deflection", "first_frequency", "second_frequency", "third_frequency"):
        vals = [r["values"][key] for r in rows]
        assert max(vals) - min(vals) <= 1e-6 * abs(vals[1]), (key, vals)


def _mechanics(scene: dict):
    from smem_core.bench.harness import build_level

    art, _ = build_level(scene, ROOT / "scenes", "mechanics")
    return art["mechanics"]


def _squeezed(refine: dict, **coupling) -> dict:
    scene = json.loads((ROOT / "scenes" / "squeezed_sphere.json").read_text())
    scene["geometry"]["refine"] = refine
    scene["output"] = []
    if coupling:
        scene["coupling"] = coupling
    return scene


def test_reaction_force_of_a_box_pressed_without_lateral_strain_converges_to_the_exact_force(tmp_path, monkeypatch):
    # nu = 0: the bonded plates then hold nothing sideways, u = -delta z / H e_z is the exact solution and the
    # force is E A delta / H = 1e6 * 0.02 * 1e-4 / 0.1 = 20 N (mathematics). The default reproduces that affine
    # field (patch test), but it is not the discrete equilibrium: the volumetric field near the plates also
    # depends on free control points (the map does not interpolate the surface), so the force converges
    # instead: -2.2e-4 / -1.1e-4 / -6.1e-5 at 1 / 2 / 4 divisions per face (measured; the paper's formulation
    # -27 % at 2)
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path))

    def force(divisions: int, velocity: float) -> float:
        scene = {
            "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "divisions": divisions,
                         "degree": 2},
            "materials": [{"type": "linear", "youngs_modulus": 1e6, "poisson_ratio": 0.0, "density": 1000.0}],
            "boundary_conditions": [
                {"type": "pin", "region": {"box": [[-1, -1, -1e-9], [1, 1, 1e-9]]}},
                {"type": "prescribed_translation", "region": {"box": [[-1, -1, 0.1 - 1e-9], [1, 1, 0.1 + 1e-9]]},
                 "velocity": [0.0, 0.0, velocity]},
            ],
            "integrator": {"type": "quasi_static"}, "steps": 1, "output": [],
        }
        return _mechanics(scene).values("reaction_force")["reaction_force"]

    errors = [abs(force(d, -1e-4) / 20.0 - 1.0) for d in (1, 2, 4)]
    assert errors[0] > errors[1] > errors[2] and errors[0] < 3e-4
    # pulled instead of pressed: the plate then pulls along its motion (linear: the same force)
    assert force(1, 1e-4) == pytest.approx(force(1, -1e-4), rel=1e-9)


def test_reaction_force_is_twice_the_energy_over_the_displacement(tmp_path, monkeypatch):
    # Clapeyron's theorem for a linear static solve with prescribed displacements and no loads: F delta = 2 W
    # (the force from the gradient at the held points, the energy from the potential: two computations)
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path))
    mech = _mechanics(_squeezed({"u": 2, "parts": ["zone"]}))
    force = mech.values("reaction_force")["reaction_force"]
    energy = mech.values("twist_energy")["twist_energy"]  # the potential energy after the static solve
    assert force > 0
    assert force * 1e-4 == pytest.approx(2.0 * energy, rel=1e-8)


def test_reaction_force_needs_a_moving_condition(tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path))
    scene = _squeezed({"u": 1, "parts": ["zone"]})
    scene["boundary_conditions"][1]["velocity"] = [0.0, 0.0, 0.0]
    with pytest.raises(SmemError, match="reaction_force: no held control point moves"):
        _mechanics(scene).values("reaction_force")


def test_the_squeezed_balls_lowest_modes_are_not_the_error_terms(tmp_path, monkeypatch):
    # the default's error term holds the motions the fits do not see, with frequencies
    # sqrt(kappa E / (kappa_mass rho)) / l; its default mass (0.001 kappa) keeps them above this stocky body's
    # first modes, so lowering it further moves nothing. At 0.1 kappa they were the lowest three modes, all at
    # 1036 Hz, below the ball's first mode (about 1300 Hz by the P2 peer; measured).
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path))
    refine = {"u": 2, "parts": ["zone"]}
    default = _mechanics(_squeezed(refine)).values("first_frequency")
    lighter = _mechanics(_squeezed(refine, kappa_mass=1e-5)).values("first_frequency")
    for key in ("first_frequency", "second_frequency", "third_frequency"):
        assert default[key] == pytest.approx(lighter[key], rel=1e-6)
    heavy = _mechanics(_squeezed(refine, kappa_mass=0.1)).values("first_frequency")
    assert heavy["first_frequency"] < 0.75 * default["first_frequency"]


def test_the_dense_fallback_of_the_eigen_solve_takes_a_singular_mass():
    # K x = lam M x with K = diag(1, 4, 9, 16, 25) and M = diag(1, 1, 1, 0, 1): the eigenvalues are 1, 4, 9, 25
    # (and an infinite one where M is zero), the lowest three 1, 4, 9 (mathematics)
    import numpy as np

    from smem_core.bench.mechanics import _dense_lowest

    K = np.diag([1.0, 4.0, 9.0, 16.0, 25.0])
    M = np.diag([1.0, 1.0, 1.0, 0.0, 1.0])
    assert np.sort(_dense_lowest(K, M, 3, RuntimeError("test"))) == pytest.approx([1.0, 4.0, 9.0], rel=1e-12)
    with pytest.raises(SmemError, match="not positive definite"):
        _dense_lowest(np.diag([1.0, -1.0, 2.0, 3.0, 4.0]), np.eye(5), 3, RuntimeError("test"))


def test_the_dense_eigen_solve_sets_aside_motions_neither_stiffness_nor_mass_sees():
    # K = diag(0, 1, 4, 9, 16), M = diag(0, 1, 1, 1, 1): the first direction has no stiffness and no mass (a
    # motion the model cannot tell from rest); the modes of the rest are 1, 4, 9 (mathematics). With M = I it
    # is a free motion instead (frequency zero): the model is not held
    import numpy as np

    from smem_core.bench.mechanics import _dense_lowest

    K = np.diag([0.0, 1.0, 4.0, 9.0, 16.0])
    lowest = _dense_lowest(K, np.diag([0.0, 1.0, 1.0, 1.0, 1.0]), 3, RuntimeError("test"))
    assert np.sort(lowest) == pytest.approx([1.0, 4.0, 9.0], rel=1e-9)
    with pytest.raises(SmemError, match="not held"):
        _dense_lowest(K, np.eye(5), 3, RuntimeError("test"))
