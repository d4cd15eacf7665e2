"""Cost of the default formulation against the paper's on a curved multi-part model (issue: accurate on
curved models, item 5): a generated creature (a split sphere and six legs of closed cylinders, overlapping,
not joined: 72 parts, 4,104 DOFs), preprocessed and stepped through the public path (`smem run`, each
formulation in its own process, the same scene otherwise), in one run.

Writes benchmarks/results/creature_cost.json: per formulation the preprocessing seconds per stage, the
mechanical system's build (``MechanicalSystem.build``, after the preprocessing, before the first step), the peak
resident memory, quadrature points and the median step (linearly implicit Euler, neo-Hookean), and the ratios
default / paper.

    python benchmarks/bench_creature.py [--steps 10] [--out benchmarks/results/creature_cost.json]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENE = {
    "name": "creature_cost",
    "geometry": {"type": "creature", "legs": 6, "segments": 4, "body_pieces": 6},
    "materials": [{"type": "neohookean", "youngs_modulus": 1e6, "poisson_ratio": 0.4, "density": 1000.0}],
    "loads": [{"type": "gravity", "acceleration": [0.0, 0.0, -9.8]}],
    "boundary_conditions": [{"type": "pin", "region": {"box": [[-0.15, -0.15, 0.25], [0.15, 0.15, 0.31]]}}],
    "integrator": {"type": "linearly_implicit_euler", "dt": 0.005},
    "output": [],
}


def run(formulation: str, steps: int, folder: Path) -> dict:
    scene = dict(SCENE, steps=steps, kinematics={"formulation": formulation})
    path = folder / f"{formulation}.json"
    path.write_text(json.dumps(scene))
    out = folder / formulation
    env = {"SMEM_CACHE_DIR": str(folder / "cache")}
    import os

    t0 = time.perf_counter()
    # a child process per formulation: its own taichi, and its peak memory measured alone
    code = ("import resource, sys; from smem_core.cli import main; rc = main(['run', sys.argv[1], '--out', sys.argv[2]]);"
            "print('MAXRSS', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)")
    proc = subprocess.run([sys.executable, "-c", code, str(path), str(out)], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=3600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{formulation}: smem run failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}\n{proc.stdout[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    rss = [int(line.split()[1]) for line in proc.stdout.splitlines() if line.startswith("MAXRSS")]
    return {"wall_s": wall, "peak_rss_mib": rss[0] / 1024 if rss else None, "summary": summary}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--out", default="benchmarks/results/creature_cost.json")
    args = ap.parse_args()
    from smem_core.bench.environment import environment

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for formulation in ("paper", "convergent"):
            r = run(formulation, args.steps, Path(tmp))
            s = r["summary"]
            pre = s.get("preprocessing", {})
            results[formulation] = {
                "dofs": s.get("dofs"), "parts": s.get("parts"), "quadrature_points": s.get("quadrature_points"),
                "preprocess_s": pre.get("seconds_this_run"), "preprocess_stages_s": pre.get("stages_s"),
                "system_build_s": s.get("system", {}).get("build_s"),
                "median_step_s": s.get("step_times_s", {}).get("median"),
                "first_step_s": (s.get("step_times_s", {}).get("all") or [None])[0],
                "peak_rss_mib": r["peak_rss_mib"], "wall_s": r["wall_s"], "status": s.get("status")}
    p, c = results["paper"], results["convergent"]
    ratios = {k: (c[k] / p[k] if c.get(k) and p.get(k) else None)
              for k in ("median_step_s", "preprocess_s", "system_build_s", "peak_rss_mib", "wall_s")}
    out = {"benchmark": "creature_cost", "scene": SCENE, "steps": args.steps, "results": results,
           "ratio_default_over_paper": ratios, "environment": environment()}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2, default=str) + "\n")
    print(json.dumps({"results": {k: {x: v[x] for x in ("parts", "dofs", "quadrature_points", "preprocess_s",
                                                         "system_build_s", "first_step_s", "median_step_s",
                                                         "peak_rss_mib", "wall_s")}
                                  for k, v in results.items()},
                      "ratios": ratios}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
