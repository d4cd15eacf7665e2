"""However a run ends (finished, stopped, diverged, failed, an exception, a full disk, a signal), its folder
gets a summary.json with a status and a reason, and run.json never stays "running"."""
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from smem_core.errors import SmemError
from smem_core.simulation import SimulationError, simulate
from small_scenes import frames, isolated_cache, small_box  # noqa: F401 (isolated_cache: autouse fixture)

ROOT = Path(__file__).resolve().parents[1]


def scene(**over):
    return small_box(**over)




def _ended(out: Path) -> tuple[dict, dict]:
    manifest = json.loads((out / "run.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert manifest["status"] == summary["status"] != "running"
    assert manifest["message"] == summary["reason"]
    assert not (out / ".smem-run.lock").exists()  # the lock went with the run
    return manifest, summary


def test_finished_and_stopped_runs_write_a_summary_with_status_and_reason(tmp_path):
    simulate(scene(), tmp_path / "a", log=None)
    _m, s = _ended(tmp_path / "a")
    assert s["status"] == "finished" and s["reason"] == "" and s["frames"] == 4
    res = simulate(scene(), tmp_path / "b", stop_after_frame=1, log=None)
    m, s = _ended(tmp_path / "b")
    assert res.status == s["status"] == "stopped" and "after frame 1" in s["reason"]
    assert s["frames"] == 2 == m["frames_completed"]


def test_a_failed_step_writes_a_summary(tmp_path):
    sc = scene(integrator={"type": "newton_euler", "dt": 0.05, "max_iterations": 1, "tolerance": 1e-14},
               loads=[{"type": "gravity", "acceleration": [0.0, -200.0, 0.0]}], steps_per_frame=1)
    with pytest.raises(SimulationError, match="Newton did not converge"):
        simulate(sc, tmp_path / "run", log=None)
    m, s = _ended(tmp_path / "run")
    assert s["status"] == "failed" and "step 1" in s["reason"] and s["frames"] == 1


def test_an_unexpected_exception_in_the_loop_marks_the_run_failed(tmp_path, monkeypatch):
    from smem_plugins.integrators import LinearlyImplicitEuler

    calls = {"n": 0}
    real = LinearlyImplicitEuler.step

    def step(self, system, state):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("a bug in a plugin")
        return real(self, system, state)

    monkeypatch.setattr(LinearlyImplicitEuler, "step", step)
    with pytest.raises(RuntimeError, match="a bug in a plugin"):
        simulate(scene(), tmp_path / "run", log=None)
    m, s = _ended(tmp_path / "run")
    assert s["status"] == "failed" and "RuntimeError: a bug in a plugin" in s["reason"]
    assert m["frames_completed"] == 2  # frames 0 and 1 (after step 2) are kept


def test_a_full_disk_during_a_frame_is_a_clear_error_and_the_run_is_marked_failed(tmp_path, monkeypatch):
    import smem_core.output as output

    real = output.atomic_write

    def atomic_write(path, write, sync=True):
        if Path(path).name == "frame_000002.npz":  # the checkpoint of frame 2
            def write(tmp, _write=write):
                _write(tmp)
                raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, write, sync)

    monkeypatch.setattr(output, "atomic_write", atomic_write)
    with pytest.raises(SmemError, match=r"run: cannot write the run's files: .*No space left on device.*frames 0\.\.1"):
        simulate(scene(), tmp_path / "run", log=None)
    m, s = _ended(tmp_path / "run")
    assert s["status"] == "failed" and m["frames_completed"] == 2
    assert not [p for p in (tmp_path / "run" / "state").iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_run_with_status_stopped_and_exit_130(tmp_path, sig):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene(steps=4000, steps_per_frame=1)))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "smem_core.cli", "run", str(path), "--out", str(out),
                             "--no-progress"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    try:
        while time.time() < deadline and proc.poll() is None:
            try:
                if json.loads((out / "run.json").read_text())["frames_completed"] >= 2:
                    break
            except (OSError, json.JSONDecodeError, KeyError):
                pass
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and stdout.startswith("stopped")
    m, s = _ended(out)
    name = "Ctrl-C" if sig == signal.SIGINT else "SIGTERM"
    assert s["status"] == "stopped" and name in s["reason"] and 2 <= m["frames_completed"] < 4001
