"""Step and preprocessing time of a scene of about 3,000 DOFs on the CPU and on the GPU, in one run.

The scene: ``scenes/cantilever.json`` with 27 slabs (110 parts, 2,970 DOFs), the convergent
formulation, linearly implicit Euler. Each backend runs in its own process (taichi starts once
per process), ``SMEM_ARCH`` set to ``cpu``, then ``cuda`` and ``vulkan`` where taichi finds them:

- preprocessing (quadrature, weights, origins, fits; no cache) twice: the first includes the
  kernels' compilation, the second is the steady time, with its stages;
- ``--steps`` time steps (checkpoints only, not flushed to disk); the first two are not counted
  (compilation, factorisation); median and quartiles of the others.

Only the per-point kernels and the ray caster run on the GPU; the sparse solves stay on the
CPU (SciPy), so the step gains less than the kernels. A backend that cannot start (missing,
no f64) is recorded with its error. Results: ``benchmarks/results/gpu/<kind>.json`` (kind:
``--kind``, else the GPU's name from nvidia-smi, else ``cpu-only``), with the machine, devices,
versions and git commit. Runs standalone (``benchmarks/gpu.sh`` installs the package first).

    python benchmarks/bench_gpu.py [--kind nvidia-h100] [--steps 30] [--slabs 27]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def scene(slabs: int, steps: int) -> dict:
    sc = json.loads((ROOT / "scenes" / "cantilever.json").read_text(encoding="utf-8"))
    sc["geometry"] = {**sc["geometry"], "slabs": int(slabs)}
    sc.update(steps=int(steps), steps_per_frame=int(steps), output=[], name=f"cantilever_{slabs}_slabs")
    return sc


def measure(arch: str, slabs: int, steps: int) -> dict:
    """One backend, in this process (SMEM_ARCH must name it before taichi starts)."""
    import numpy as np

    from smem_core import runtime
    from smem_core.simulation import preprocess, simulate

    sc = scene(slabs, steps)
    out: dict = {"arch_requested": arch}
    try:
        runtime.ensure_taichi()
    except Exception as exc:  # noqa: BLE001 - record why the backend cannot run
        return {**out, "error": str(exc)}
    out["arch"] = runtime.current_arch()
    t0 = time.perf_counter()
    first = preprocess(sc, cache=False)
    out["preprocess_first_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    second = preprocess(sc, cache=False)
    out["preprocess_s"] = time.perf_counter() - t0
    out["preprocess_stages_s"] = {k: float(v) for k, v in second.disc.timings.items()}
    out["dofs"] = int(second.disc.n_dofs)
    out["quadrature_points"] = int(second.disc.n_points)
    del first
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["SMEM_CACHE_DIR"] = str(Path(tmp) / "cache")
        res = simulate(sc, Path(tmp) / "run", progress=False, log=None, sync=False)
        times = np.asarray(res.summary["step_times_s"]["all"][2:])
        out["first_steps_s"] = res.summary["step_times_s"]["all"][:2]
        out["step_s"] = {"median": float(np.median(times)), "p25": float(np.percentile(times, 25)),
                         "p75": float(np.percentile(times, 75)), "n": int(times.size)}
        out["max_abs_q_last_frame"] = float(np.abs(res.state.q).max())  # the runs should agree across backends
    return out


def _gpu_name() -> str | None:
    if not shutil.which("nvidia-smi"):
        return None
    try:
        r = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                           capture_output=True, text=True, timeout=30)
        return r.stdout.strip().splitlines()[0] if r.returncode == 0 and r.stdout.strip() else None
    except (OSError, subprocess.SubprocessError):
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="", help="name of the results file (default: the GPU's name, else cpu-only)")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--slabs", type=int, default=27, help="slabs of the beam (27: 2,970 DOFs)")
    ap.add_argument("--archs", default="cpu,cuda,vulkan")
    ap.add_argument("--results", default=str(HERE / "results" / "gpu"), help="folder of <kind>.json")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure this arch here, print JSON
    args = ap.parse_args(argv)
    if args.one:
        print("SMEM-RESULT " + json.dumps(measure(args.one, args.slabs, args.steps)))
        return 0

    results = {}
    for arch in [a.strip() for a in args.archs.split(",") if a.strip()]:
        env = {**os.environ, "SMEM_ARCH": arch, "SMEM_THREADS": os.environ.get("SMEM_THREADS", str(os.cpu_count()))}
        print(f"bench_gpu: {arch} ...", file=sys.stderr, flush=True)
        r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--one", arch, "--steps", str(args.steps),
                            "--slabs", str(args.slabs)], capture_output=True, text=True, env=env, cwd=tempfile.gettempdir())
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("SMEM-RESULT ")]
        results[arch] = json.loads(lines[-1][12:]) if lines else {"arch_requested": arch, "error": (
            f"exit {r.returncode}: " + (r.stderr.strip().splitlines() or ["no output"])[-1])}
        print(f"bench_gpu: {arch}: {json.dumps({k: v for k, v in results[arch].items() if k != 'preprocess_stages_s'})}",
              file=sys.stderr, flush=True)

    from smem_core.bench.environment import git_commit, machine, versions

    gpu = _gpu_name()
    kind = args.kind or (re.sub(r"[^a-z0-9]+", "-", gpu.split(",")[0].lower()).strip("-") if gpu else "cpu-only")
    cpu = results.get("cpu", {})
    speedups = {}
    for arch, r in results.items():
        if arch != "cpu" and "error" not in r and "error" not in cpu:
            speedups[arch] = {"step": cpu["step_s"]["median"] / r["step_s"]["median"],
                              "preprocess": cpu["preprocess_s"] / r["preprocess_s"]}
    out = {
        "benchmark": "gpu",
        "description": f"scenes/cantilever.json with {args.slabs} slabs: preprocessing (twice, no cache; the first "
                       f"compiles the kernels) and {args.steps} linearly implicit Euler steps (first two not counted) "
                       "per backend, each in its own process; sparse solves on the CPU on every backend",
        "kind": kind, "gpu": gpu, "results": results, "speedup_over_cpu": speedups,
        "cpu_threads": os.environ.get("SMEM_THREADS", str(os.cpu_count())),
        "machine": machine(), "versions": versions(), "git_commit": git_commit(ROOT),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    path = Path(args.results) / f"{kind}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps({"file": str(path), "speedup_over_cpu": speedups,
                      "errors": {a: r["error"] for a, r in results.items() if "error" in r}}, indent=1))
    return 0 if "error" not in cpu else 1


if __name__ == "__main__":
    sys.exit(main())
