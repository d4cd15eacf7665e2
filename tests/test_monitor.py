"""The run monitor: inversion, stretch and stored energy stop a run as "diverged" (exit 3), frames kept."""
import json
from pathlib import Path

import numpy as np
import pytest

from smem_core.cli import main
from smem_core.errors import SceneError
from smem_core.monitor import RunMonitor
from smem_core.output import RunFolder
from smem_core.scene import load_scene
from smem_core.simulation import DivergedError, SimulationError, build_system, simulate
from smem_core.stages.integrator import State
from small_scenes import frames, isolated_cache, small_box  # noqa: F401 (isolated_cache: autouse fixture)


def scene(**over):
    return small_box(**{"name": "", **over})




_frames = frames


@pytest.fixture(scope="module")
def system():
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        old = os.environ.get("SMEM_CACHE_DIR")
        os.environ["SMEM_CACHE_DIR"] = d
        try:
            return build_system(scene())[0]
        finally:
            if old is None:
                del os.environ["SMEM_CACHE_DIR"]
            else:
                os.environ["SMEM_CACHE_DIR"] = old


def _state(system, A):
    """The state x = A X of the rest positions X (an affine map, which the fits reproduce exactly)."""
    q0 = system.q0.reshape(-1, 3)
    return State(q=q0 @ np.asarray(A, dtype=float).T, v=np.zeros_like(q0), t=0.01, step=1)


def test_a_stretch_of_120_is_measured_exactly_and_trips_the_limit(system):
    rest = State(q=system.q0.reshape(-1, 3), v=np.zeros((system.n_control_points, 3)))
    mon = RunMonitor(system, rest, static=False, limits={"energy_factor": None})
    assert mon.check(_state(system, np.diag([1.5, 1.0, 1.0])), exact=True) is None
    assert mon.max_stretch == pytest.approx(1.5, rel=1e-9)  # F = diag(1.5, 1, 1): the largest singular value
    trip = mon.check(_state(system, np.diag([120.0, 1.0, 1.0])))
    assert trip is not None and trip.quantity == "stretch"
    assert "largest principal stretch is 120 " in trip.message and "monitor.max_stretch = 10" in trip.message
    # a rotation stretches nothing: sigma_max(R) = 1, whatever the Frobenius norm (sqrt 3) says
    c, s = np.cos(1.0), np.sin(1.0)
    loose = RunMonitor(system, rest, static=False, limits={"max_stretch": 1.01, "energy_factor": None})
    assert loose.check(_state(system, [[c, -s, 0], [s, c, 0], [0, 0, 1]])) is None


def test_a_mirrored_state_is_an_inversion(system):
    rest = State(q=system.q0.reshape(-1, 3), v=np.zeros((system.n_control_points, 3)))
    trip = RunMonitor(system, rest, static=False).check(_state(system, np.diag([-1.0, 1.0, 1.0])))
    assert trip.quantity == "inversion" and f"det F <= 0 at {system.disc.n_points} of {system.disc.n_points}" in trip.message
    off = RunMonitor(system, rest, static=False, limits={"inversion": False, "energy_factor": None})
    trip = off.check(_state(system, np.diag([-1.0, 1.0, 1.0])))
    assert trip.quantity == "energy" and "NaN" in trip.message  # neo-Hookean: log(det F) is undefined there
    assert off.min_det == pytest.approx(-1.0)


def test_a_nan_state_is_caught(system):
    rest = State(q=system.q0.reshape(-1, 3), v=np.zeros((system.n_control_points, 3)))
    bad = _state(system, np.eye(3))
    bad.q[3, 1] = np.nan
    assert RunMonitor(system, rest, static=False).check(bad).quantity == "state"


def test_an_energy_over_the_limit_stops_the_run_as_diverged_and_keeps_the_frames(tmp_path, capsys):
    # the energy limit scaled down so that the first step's sag breaks it
    sc = scene(monitor={"energy_factor": 1e-12}, steps_per_frame=1)
    with pytest.raises(DivergedError, match=r"^step 1 \(t = 0\.01 s\): energy: the stored energy .* exceeds "
                                            r"monitor\.energy_factor = 1e-12 x .*frames 0\.\.0 are complete") as err:
        simulate(sc, tmp_path / "run", log=None)
    assert err.value.step == 1 and err.value.quantity == "energy"
    m = json.loads((tmp_path / "run" / "run.json").read_text())
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert m["status"] == s["status"] == "diverged" and "step 1" in s["reason"]
    assert len(_frames(tmp_path / "run")) == 1
    # the command line: exit status 3, the message on stderr, no traceback
    path = tmp_path / "s.json"
    path.write_text(json.dumps(sc))
    assert main(["run", str(path), "--out", str(tmp_path / "cli"), "--no-progress"]) == 3
    err_text = capsys.readouterr().err
    assert "smem: diverged: step 1" in err_text and "energy" in err_text and "Traceback" not in err_text


def test_a_soft_beam_pulled_to_many_times_its_length_diverges_unless_the_limit_is_off(tmp_path):
    # linear material, static: the displacement is linear in the load; rho g L / E = 1000 * 5e4 * 0.2 / 1e3 = 1e4
    # times the strain of 1 at the root is far beyond a stretch of 10
    sc = scene(materials=[{"type": "linear", "youngs_modulus": 1e3, "density": 1000.0}],
               loads=[{"type": "gravity", "acceleration": [5e4, 0.0, 0.0]}],
               integrator={"type": "quasi_static"}, steps=2, steps_per_frame=1,
               monitor={"inversion": False})  # such a stretch inverts points too: watch the stretch alone
    with pytest.raises(DivergedError, match=r"step 1 \(t = 0\.5\): strain: the largest principal stretch is \d+") as err:
        simulate(sc, tmp_path / "a", log=None)
    assert err.value.quantity == "stretch"
    res = simulate({**sc, "monitor": {"max_stretch": None, "energy_factor": None, "inversion": False}},
                   tmp_path / "b", log=None)
    assert res.status == "finished" and res.summary["monitor"]["max_stretch"] > 10


def test_an_inverting_run_is_diverged_with_its_frames_finite(tmp_path):
    sc = scene(materials=[{"type": "neohookean", "youngs_modulus": 1e3}],
               loads=[{"type": "gravity", "acceleration": [0.0, -1e5, 0.0]}], steps=40, steps_per_frame=1,
               integrator={"type": "linearly_implicit_euler", "dt": 0.05, "solver": "direct"})
    with pytest.raises(SimulationError, match=r"step \d+:? .*reduce dt") as err:
        simulate(sc, tmp_path / "run", log=None)
    assert isinstance(err.value, DivergedError) and err.value.quantity in ("inversion", "stretch", "energy")
    frames = _frames(tmp_path / "run")
    assert len(frames) == err.value.step and all(np.all(np.isfinite(q)) for q in frames)


def test_an_ordinary_run_is_not_stopped_and_reports_what_it_watched(tmp_path):
    res = simulate(scene(monitor={"every": "step"}), tmp_path / "run", log=None)
    mon = res.summary["monitor"]
    assert res.status == "finished" and mon["checks"] == 6 and 1.0 <= mon["max_stretch"] < 1.1
    assert 0 < mon["max_stored_ratio"] < 1 and mon["min_det"] > 0.5
    every_frame = simulate(scene(monitor={"every": "frame"}), tmp_path / "f", log=None)
    assert every_frame.summary["monitor"]["checks"] == 3


def test_auto_checks_every_step_only_while_that_is_cheap(system):
    rest = State(q=system.q0.reshape(-1, 3), v=np.zeros((system.n_control_points, 3)))
    mon = RunMonitor(system, rest, static=False)
    assert mon.every == "auto" and mon.per_step(0.01)  # nothing measured yet
    mon.checks, mon.seconds = 10, 10 * 0.0005  # 0.5 ms a check, steps of 10 ms: 5 %
    assert mon.per_step(0.01)
    mon.seconds = 10 * 0.005  # 5 ms a check: 50 % of a step
    assert not mon.per_step(0.01)
    assert RunMonitor(system, rest, static=False, limits={"every": "step"}).per_step(1.0)
    assert not RunMonitor(system, rest, static=False, limits={"every": "frame"}).per_step(1e-9)


@pytest.mark.parametrize("monitor,path", [({"max_stretch": 0.5}, "$.monitor.max_stretch"),
                                          ({"every": "minute"}, "$.monitor.every"),
                                          ({"energy": 1}, "$.monitor.energy")])
def test_monitor_limits_are_validated(monitor, path):
    with pytest.raises(SceneError, match=path.replace("$", r"\$").replace(".", r"\.")):
        load_scene(scene(monitor=monitor))
