"""The run loop: frames and checkpoints, the preprocessing cache, resume, failures, Ctrl-C, the CLI."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from smem_core.cli import main
from smem_core.errors import SmemError
from smem_core.output import RunFolder
from smem_core.simulation import SimulationError, preprocess, preprocess_key, simulate
from smem_core.scene import load_scene
from small_scenes import frames, isolated_cache, small_box  # noqa: F401 (isolated_cache: autouse fixture)

ROOT = Path(__file__).resolve().parents[1]


def scene(**over):
    return small_box(**over)




_frames = frames


def test_a_run_writes_every_frame_and_a_summary(tmp_path):
    sc = scene(output=[{"type": "smem_json"}])
    res = simulate(sc, tmp_path / "run", log=None)
    assert res.status == "finished" and res.frames == 4  # frame 0 and one per 2 of 6 steps
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["dofs"] == 162 and summary["quadrature_points"] == res.system.disc.n_points
    assert summary["preprocessing"]["cached"] is False
    assert {"quadrature", "weights", "fit", "sample_operator"} <= set(summary["preprocessing"]["stages_s"])
    assert summary["step_times_s"]["count"] == 6 and len(summary["step_times_s"]["all"]) == 6
    assert [e["frame"] for e in summary["energies"]] == [0, 1, 2, 3]
    files = sorted(p.name for p in (tmp_path / "run" / "frames" / "smem_json").glob("frame_*.json"))
    assert files == [f"frame_{k:06d}.json" for k in range(4)]
    # frame 0 is the rest state; the beam sags under gravity afterwards
    q = _frames(tmp_path / "run")
    np.testing.assert_array_equal(q[0], res.system.q0)
    assert q[-1][:, 1].mean() < q[0][:, 1].mean()
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    assert manifest["status"] == "finished" and [e["time"] for e in manifest["frames"]] == pytest.approx(
        [0.0, 0.02, 0.04, 0.06])


def test_preprocessing_is_cached_by_exactly_its_inputs(tmp_path):
    logs = []
    simulate(scene(), tmp_path / "a", log=logs.append)
    assert not any("cache" in m for m in logs)
    # another material, load, dt and step count: same key, preprocessing skipped and said so
    other = scene(materials=[{"type": "stvk", "youngs_modulus": 3e5}], steps=2,
                  integrator={"type": "linearly_implicit_euler", "dt": 0.005})
    assert preprocess_key(load_scene(other)) == preprocess_key(load_scene(scene()))
    logs.clear()
    res = simulate(other, tmp_path / "b", log=logs.append)
    assert any("loaded from the cache" in m for m in logs)
    assert res.summary["preprocessing"]["cached"] is True
    # geometry, kinematics, quadrature and tessellation each change the key
    base = preprocess_key(load_scene(scene()))
    for change in ({"quadrature": {"type": "raycast", "grid": [5, 4], "points_per_interval": 6}},
                   {"kinematics": {"order": 1}}, {"tessellation": {"resolution": 6}},
                   {"geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.11], "degree": 2}}):
        assert preprocess_key(load_scene(scene(**change))) != base, change
    # the cached discretisation is the computed one
    a = preprocess(scene(), cache=False).disc
    b = preprocess(scene()).disc
    assert b.n_points == a.n_points and abs(a.G - b.G).max() == 0


def test_a_model_file_changes_the_key_by_its_bytes(tmp_path):
    src = (ROOT / "scenes" / "models" / "mug.json").read_text()
    model = tmp_path / "m.json"
    model.write_text(src)
    sc = {"geometry": {"type": "smem_json", "path": str(model)}}
    k1 = preprocess_key(load_scene(sc))
    model.write_text(src.replace("40.0", "41.0", 1))
    assert preprocess_key(load_scene(sc)) != k1


@pytest.mark.parametrize("material,solver", [("linear", "auto"), ("neohookean", "direct")])
def test_resume_produces_the_frames_of_an_uninterrupted_run(tmp_path, material, solver):
    sc = scene(materials=[{"type": material, "youngs_modulus": 1e5}], steps=8,
               integrator={"type": "linearly_implicit_euler", "dt": 0.01, "solver": solver},
               output=[{"type": "vtu"}])
    full = simulate(sc, tmp_path / "full", log=None)
    part = simulate(sc, tmp_path / "part", stop_after_frame=2, log=None)
    assert part.status == "stopped" and part.frames == 3
    assert json.loads((tmp_path / "part" / "run.json").read_text())["status"] == "stopped"
    with pytest.raises(SmemError, match="holds a previous run; resume it"):
        simulate(sc, tmp_path / "part", log=None)
    done = simulate(sc, tmp_path / "part", resume=True, log=None)
    assert done.status == "finished" and done.frames == full.frames == 5
    for a, b in zip(_frames(tmp_path / "full"), _frames(tmp_path / "part")):
        np.testing.assert_array_equal(a, b)  # bit for bit: the same steps from the same checkpoint
    vtus = sorted(p.name for p in (tmp_path / "part" / "frames" / "vtu").glob("*.vtu"))
    assert vtus == [f"frame_{k:06d}.vtu" for k in range(5)]


def test_a_failed_step_stops_the_run_with_the_step_and_keeps_its_frames(tmp_path):
    sc = scene(integrator={"type": "newton_euler", "dt": 0.05, "max_iterations": 1, "tolerance": 1e-14},
               loads=[{"type": "gravity", "acceleration": [0.0, -200.0, 0.0]}], steps_per_frame=1)
    with pytest.raises(SimulationError, match=r"step 1: .*Newton did not converge.*reduce dt.*frames 0\.\.0 are complete"):
        simulate(sc, tmp_path / "run", log=None)
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    assert manifest["status"] == "failed" and "step 1" in manifest["message"]
    assert len(_frames(tmp_path / "run")) == 1


def test_inverted_material_stops_with_a_message_not_nan(tmp_path):
    sc = scene(materials=[{"type": "neohookean", "youngs_modulus": 1e3}],
               loads=[{"type": "gravity", "acceleration": [0.0, -1e5, 0.0]}], steps=40, steps_per_frame=1,
               integrator={"type": "linearly_implicit_euler", "dt": 0.05, "solver": "direct"})
    with pytest.raises(SimulationError, match=r"step \d+: .*reduce dt"):
        simulate(sc, tmp_path / "run", log=None)
    for q in _frames(tmp_path / "run"):
        assert np.all(np.isfinite(q))


def test_a_static_solve_of_a_free_model_is_refused(tmp_path):
    sc = scene(boundary_conditions=[], integrator={"type": "quasi_static"}, steps=2)
    with pytest.raises(SmemError, match="static problem is singular"):
        simulate(sc, tmp_path / "run", log=None)


def test_a_scene_without_integrator_says_what_to_add(tmp_path):
    sc = scene()
    del sc["integrator"]
    with pytest.raises(SmemError, match=r"\$.integrator: the scene has no integrator"):
        simulate(sc, tmp_path / "run", log=None)


def test_python_api_runs_a_scene_and_exposes_its_system(tmp_path):
    import smem

    res = smem.run(scene(steps=2), tmp_path / "api", log=None)
    assert res.status == "finished" and res.frames == 2 and smem.simulate is smem.run
    system = smem.system(scene())
    assert system.n_dofs == res.system.n_dofs and system.fixed.size == res.system.fixed.size


def test_cli_run_and_errors(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene(steps=2)))
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    assert "finished: 2 frames" in capsys.readouterr().out
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--no-progress", "--overwrite"]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(scene(integrator={"type": "linearly_implicit_euler", "dt": -1.0})))
    assert main(["run", str(bad), "--out", str(tmp_path / "o2"), "--no-progress"]) == 2
    assert "$.integrator.dt" in capsys.readouterr().err


def test_ctrl_c_stops_after_the_current_frame_and_the_run_resumes(tmp_path):
    # a real SIGINT to a running `smem run`: status "stopped", every listed frame complete, then --resume finishes
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene(steps=4000, steps_per_frame=1)))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "smem_core.cli", "run", str(path), "--out", str(out),
                             "--no-progress"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    manifest = out / "run.json"
    deadline = time.time() + 120
    try:
        while time.time() < deadline:
            if manifest.exists():
                try:
                    if json.loads(manifest.read_text())["frames_completed"] >= 3:
                        break
                except (json.JSONDecodeError, KeyError):
                    pass
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr  # stopped, not finished: the conventional status of Ctrl-C
    assert stdout.startswith("stopped")
    m = json.loads(manifest.read_text())
    assert m["status"] == "stopped" and 3 <= m["frames_completed"] < 4001
    frames = _frames(out)
    assert len(frames) == m["frames_completed"] and all(np.all(np.isfinite(q)) for q in frames)
    assert "--resume" in stderr
