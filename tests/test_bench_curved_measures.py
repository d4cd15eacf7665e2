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
    # (coupling.kappa_mass null = 0.1 kappa): those motions' frequencies stay where they are and the rest of the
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
