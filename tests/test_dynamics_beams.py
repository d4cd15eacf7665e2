"""Beams: the cantilever against its analytic references, and the 360-degree twist (docs/design.md section 13)."""
import json
from pathlib import Path

import numpy as np
import pytest

from smem_core.linalg import blas_threads
from smem_core.output import RunFolder
from smem_core.scene import load_scene
from smem_core.simulation import build_system, simulate

ROOT = Path(__file__).resolve().parents[1]
#: converged 3-D linear-elastic tip deflection of the cantilever at E = 1e8 Pa [m] (docs/design.md section 13)
TIP_3D = 14.722e-3


@pytest.fixture(autouse=True, scope="module")
def _env(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("SMEM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
    with blas_threads(1):
        yield
    mp.undo()


def _cantilever(**over) -> dict:
    data = json.loads((ROOT / "scenes" / "cantilever.json").read_text())
    data.pop("output", None)
    data["integrator"] = {"type": "quasi_static"}
    data["steps"] = 1
    data.update(over)
    return data


def _static_tip(data) -> tuple[float, object]:
    """-u_y at the free end (the mean over the end face's control points) [m]."""
    sc = load_scene(data)
    system, _ = build_system(sc)
    integ = sc.stage("integrator")
    integ.setup(system, int(sc.get("steps")))
    st = integ.initial_state(system)
    while st.step < int(sc.get("steps")):
        st = integ.step(system, st)
    end = system.q0[:, 0] > system.q0[:, 0].max() - 1e-9
    return float(-(st.q[end, 1] - system.q0[end, 1]).mean()), system


def test_cantilever_tip_deflection_is_within_25_percent_of_the_3d_reference():
    # the scene's own discretisation, solved statically: a sanity bound on the method (docs/design.md section 13, docs/convergence.md)
    tip, _ = _static_tip(_cantilever())
    assert abs(tip - TIP_3D) <= 0.25 * TIP_3D, f"tip {1e3 * tip:.3f} mm, reference {1e3 * TIP_3D:.3f} mm"


def test_linear_cantilever_deflection_is_proportional_to_load_and_compliance():
    # linear elasticity: u is linear in f and in 1/E (coarser beam for speed; exact proportionality)
    coarse = {"geometry": {"type": "slab_beam", "length": 1.0, "width": 0.1, "height": 0.1, "slabs": 4, "degree": 2},
              "quadrature": {"type": "raycast", "grid": [6, 6], "points_per_interval": 16}}
    base, _ = _static_tip(_cantilever(**coarse))
    double_g, _ = _static_tip(_cantilever(**coarse, loads=[{"type": "gravity", "acceleration": [0.0, -19.6, 0.0]}]))
    stiffer, _ = _static_tip(_cantilever(**coarse, materials=[
        {"type": "linear", "youngs_modulus": 4e8, "poisson_ratio": 0.3, "density": 1000.0}]))
    assert base > 0
    assert double_g == pytest.approx(2.0 * base, rel=1e-9)
    assert stiffer == pytest.approx(0.25 * base, rel=1e-9)
    # a tip force instead of gravity: also linear in the force
    tipf = [{"type": "point_force", "region": {"box": [[0.999999, -1, -1], [1.000001, 1, 1]]}, "force": [0, -5.0, 0]}]
    a, _ = _static_tip(_cantilever(**coarse, loads=tipf))
    tipf[0]["force"] = [0, -15.0, 0]
    b, _ = _static_tip(_cantilever(**coarse, loads=tipf))
    assert b == pytest.approx(3.0 * a, rel=1e-9) and a > 0


def test_twist_turns_the_free_end_a_full_turn_without_inverting(tmp_path):
    data = json.loads((ROOT / "scenes" / "twist.json").read_text())
    data.pop("output", None)
    res = simulate(data, tmp_path / "twist", log=None)
    assert res.status == "finished"
    run = RunFolder(tmp_path / "twist")
    run._manifest = json.loads((tmp_path / "twist" / "run.json").read_text())
    system = res.system
    rot = system.prescriptions[1]
    assert rot.label.endswith("[1]")
    worst = np.inf
    for f in range(run.last_complete_frame() + 1):
        st = run.load_state(f)
        q = st["state_q"]
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(st["state_v"]))
        F = system.disc.deformation_gradients(q)
        worst = min(worst, float(np.linalg.det(F).min()))
    assert worst > 0, f"an inverted quadrature point: min det F = {worst}"
    # after 360 degrees the end is back where it started; the beam in between is twisted (it stores energy)
    qf = run.load_state(run.last_complete_frame())["state_q"]
    np.testing.assert_allclose(qf[rot.points], rot.rest, atol=1e-12)
    mid = np.abs(system.q0[:, 0] - 0.5) < 1e-9
    turned = np.abs(qf[mid, 1:] - system.q0[mid, 1:]).max()
    assert turned > 0.02, "the middle of the beam did not turn"
    assert res.summary["energies"][-1]["elastic"] > 1.0
