"""The taichi backend: SMEM_ARCH and the scene's runtime.arch, missing backends, f64, GPU runs (skipped without one)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smem_core import runtime
from smem_core.errors import SceneError, SmemError
from smem_core.scene import load_scene
from small_scenes import frames, isolated_cache, small_box  # noqa: F401 (isolated_cache: autouse fixture)

ROOT = Path(__file__).resolve().parents[1]


def scene(**over):
    return small_box(**{"name": "arch", "steps": 4, "output": [], **over})


def _smem(args, tmp_path, **env):
    e = {k: v for k, v in os.environ.items() if k != "SMEM_ARCH"}
    e.update(SMEM_CACHE_DIR=str(tmp_path / "cache"), **env)
    return subprocess.run([sys.executable, "-m", "smem_core.cli", *args], capture_output=True, text=True,
                          env=e, timeout=240)


def test_the_environment_wins_over_the_scene_and_cpu_is_the_default(monkeypatch):
    monkeypatch.delenv("SMEM_ARCH", raising=False)
    assert runtime.requested_arch(None) == "cpu"
    assert runtime.requested_arch("cuda") == "cuda"
    monkeypatch.setenv("SMEM_ARCH", "Vulkan")
    assert runtime.requested_arch("cuda") == "vulkan"


def test_an_unknown_arch_is_an_error_naming_the_variable_and_the_choices(monkeypatch):
    monkeypatch.setenv("SMEM_ARCH", "metal")
    with pytest.raises(SmemError, match=r"SMEM_ARCH='metal'.*cpu, cuda, vulkan"):
        runtime.requested_arch(None)


def test_the_scene_key_is_validated():
    assert load_scene(scene(runtime={"arch": "cuda"})).get("runtime.arch") == "cuda"
    assert load_scene(scene()).get("runtime.arch") is None
    with pytest.raises(SceneError, match=r"runtime\.arch"):
        load_scene(scene(runtime={"arch": "metal"}))


def test_a_second_arch_in_one_process_is_refused(monkeypatch):
    # the test session started taichi on the CPU (conftest); it cannot switch
    monkeypatch.delenv("SMEM_ARCH", raising=False)
    assert runtime.current_arch() == "cpu"
    runtime.ensure_taichi("cpu")  # the same arch: nothing to do
    with pytest.raises(SmemError, match=r"runtime.arch='cuda': taichi already runs on cpu"):
        runtime.ensure_taichi("cuda")


@pytest.mark.parametrize("arch", ["cuda", "vulkan"])
def test_an_arch_the_machine_lacks_exits_2_naming_it_and_what_is_available(arch, tmp_path):
    if arch in runtime.available_archs():
        pytest.skip(f"this machine has {arch}; the missing-backend error cannot be reproduced")
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene(runtime={"arch": arch})))
    r = _smem(["run", str(path), "--out", str(tmp_path / "run"), "--no-progress"], tmp_path)
    assert r.returncode == 2, r.stderr
    assert f"arch '{arch}'" in r.stderr and "taichi finds: cpu" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "run" / "run.json").exists()  # refused before the run folder is started


def _gpu_or_skip(arch):
    if arch not in runtime.available_archs():
        pytest.skip(f"no {arch} backend on this machine (taichi finds: {', '.join(runtime.available_archs())})")


@pytest.mark.parametrize("arch", ["cuda", "vulkan"])
def test_a_run_on_the_gpu_matches_the_cpu_run(arch, tmp_path):
    _gpu_or_skip(arch)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene()))
    frames = {}
    for a in ("cpu", arch):
        out = tmp_path / a
        r = _smem(["run", str(path), "--out", str(out), "--no-progress"], tmp_path / a, SMEM_ARCH=a)
        if r.returncode == 2 and "double precision" in r.stderr:
            pytest.skip(f"{arch} device without f64: {r.stderr.strip()}")
        assert r.returncode == 0, r.stderr
        frames[a] = np.load(out / "state" / "frame_000002.npz")["q"]
    # the same f64 arithmetic in another order (parallel sums): agreement to rounding
    np.testing.assert_allclose(frames[arch], frames["cpu"], rtol=1e-9, atol=1e-12)


def test_the_gpu_benchmark_runs_on_a_machine_without_a_gpu_and_records_why(tmp_path):
    # a small beam (2 slabs) and 4 steps: the script's flow, not its timings
    archs = "cpu,cuda"
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_gpu.py"), "--kind", "t", "--archs", archs,
                        "--slabs", "2", "--steps", "4", "--results", str(tmp_path)],
                       capture_output=True, text=True, timeout=300,
                       env={k: v for k, v in os.environ.items() if k != "SMEM_ARCH"})
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "t.json").read_text())
    cpu = out["results"]["cpu"]
    assert cpu["arch"] == "cpu" and cpu["dofs"] == 270 and cpu["step_s"]["n"] == 2  # 10 parts x 27 DOFs
    assert cpu["preprocess_s"] > 0 and "quadrature" in cpu["preprocess_stages_s"]
    if "cuda" in runtime.available_archs():
        assert out["results"]["cuda"]["arch"] == "cuda" and "cuda" in out["speedup_over_cpu"]
    else:
        assert "no usable cuda backend" in out["results"]["cuda"]["error"] and out["speedup_over_cpu"] == {}
