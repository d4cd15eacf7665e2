"""How well the block on the slope sticks: scenes/slope_stick.json (friction 0.6 on 30 degrees) through the public
path (`smem run`, each run in its own process) for several IPC friction_velocity values (eps_v), against the
target of issue 10: the block drifts less than 1e-4 of its length (0.1 m) over 10 s.

IPC's smoothed static friction reaches mu N only at the sliding speed eps_v, so the held block creeps at a speed
below eps_v. Per value: the drift of the mass-weighted centre along the downhill tangent from 0.2 s (after the
landing slip) to the end, drift / block length against 1e-4, the creep speed (least-squares slope of the drift
over the second half of the window: the steady part), Newton iterations per step, the median step and whether
the run finished. A run shorter than 10 s (--seconds) also gives the drift over 0.2 ... 10 s extrapolated at its
steady creep speed, marked as such.

Writes benchmarks/results/stiction.json.

    python benchmarks/bench_stiction.py [--seconds 10] [--dt 0.01] [--factors 1 0.1 0.01] [--max-iterations N]
                                        [--timeout 900] [--append]

--append adds the rows to those of --out (each row keeps the command that made it). Below 0.01 x the default, the
first steps (landing) and the step where the slip stops need more than the scene's 50 Newton iterations.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "slope_stick.json"
TARGET = 1e-4  # drift over 10 s / block length (issue 10)
BLOCK_LENGTH = 0.1  # m, the block's extent along the slope
HORIZON = 10.0  # s, the target's time
LANDED = 0.2  # s: before this the block slips while the lagged normal force builds up (tests/test_contact_scenes.py)
TH = np.radians(30.0)
DOWNHILL = np.array([np.cos(TH), 0.0, -np.sin(TH)])  # the plane's downhill unit tangent (normal (sin, 0, cos))
FRAME_S = 0.1  # s of simulated time between checkpoints
MU = 0.6
# ipctk's smoothed friction force is mu N f1(v / eps_v), f1(u) = 2u - u^2 below eps_v: holding the weight's
# downhill share m g sin 30 = (tan 30 / mu) mu N takes f1(u) = tan 30 / mu, so the block creeps at u eps_v
CREEP_OVER_EPS_V = 1.0 - float(np.sqrt(1.0 - np.tan(TH) / MU))  # 0.8057


def scene_for(base: dict, eps_v: float | None, dt: float, seconds: float, max_iterations: int | None) -> dict:
    """The stick scene run for ``seconds`` at step ``dt`` [s] with friction_velocity ``eps_v`` [m/s] (None: the
    default) and Newton's ``max_iterations`` (None: the scene's), writing checkpoints only, one every FRAME_S."""
    scene = json.loads(json.dumps(base))
    steps = int(round(seconds / dt))
    spf = max(1, int(round(FRAME_S / dt)))
    scene.update(steps=steps, steps_per_frame=spf, output=[])
    scene["integrator"] = dict(scene["integrator"], dt=dt)
    if max_iterations is not None:
        scene["integrator"]["max_iterations"] = max_iterations
    term = scene["terms"][0]
    if eps_v is None:
        term.pop("friction_velocity", None)
    else:
        term["friction_velocity"] = eps_v
    return scene


def default_eps_v(scene: dict) -> tuple[float, object, float]:
    """IPC's eps_v [m/s] of the scene as the term binds it (its default: 1e-3 model lengths per second), the
    lumped scalar mass matrix (n, n) of the system (for the centre of mass) and the metres per model unit."""
    from smem_core.simulation import build_system

    system, _ = build_system(dict(scene, output=[]), cache=True)
    return float(system.terms.terms[0].eps_v), system.mass_scalar, float(system.unit)


def run(scene: dict, folder: Path, name: str, timeout: float) -> tuple[dict, Path, float]:
    """``smem run`` of ``scene`` into folder/name; the summary (None if the run left none), the run folder and the
    wall time [s]. A run past ``timeout`` seconds is stopped; its complete frames stay readable."""
    path = folder / f"{name}.json"
    path.write_text(json.dumps(scene))  # generated geometry only: a copy runs from any folder
    out = folder / name
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "smem_core.cli", "run", str(path), "--out", str(out),
                               "--no-progress"], capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                              env={**os.environ, "SMEM_CACHE_DIR": str(folder / "cache")})
        failed = proc.returncode != 0 and proc.stderr[-2000:]
    except subprocess.TimeoutExpired:
        failed = f"stopped after the benchmark's timeout of {timeout:.0f} s"
    wall = time.perf_counter() - t0
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    if failed:
        summary["benchmark_failure"] = failed
    return summary, out, wall


def drift_curve(out: Path, mass, unit: float) -> tuple[np.ndarray, np.ndarray]:
    """(times [s], drift [m]) of the complete frames from LANDED on: the mass-weighted centre's displacement
    along DOWNHILL since the frame at LANDED."""
    frames = json.loads((out / "run.json").read_text())["frames"]
    t, x = [], []
    m = np.asarray(mass.sum(axis=1)).reshape(-1)
    for f in frames:
        if f["time"] < LANDED - 1e-9:
            continue
        with np.load(out / "state" / f"frame_{f['frame']:06d}.npz") as data:
            q = data["q"].reshape(-1, 3)  # model units, scene coordinates
        t.append(f["time"])
        x.append((m @ q) / m.sum() @ DOWNHILL * unit)
    t, x = np.array(t), np.array(x)
    return t, x - x[0] if x.size else x


def measure(summary: dict, t: np.ndarray, drift: np.ndarray, wall: float, eps_v: float) -> dict:
    """The row of one run at friction_velocity ``eps_v`` [m/s]: drift, creep speed, Newton iterations, step
    time, status."""
    info = (summary.get("integrator") or {}).get("info") or {}
    steps = (summary.get("step_times_s") or {}).get("all") or []
    row = {"status": summary.get("status", "no summary"), "finished": summary.get("status") == "finished",
           "steps_done": len(steps), "simulated_s": float(t[-1]) if t.size else 0.0, "wall_s": wall,
           "median_step_s": statistics.median(steps) if steps else None,
           "newton_iterations_per_step": info["newton_iterations"] / len(steps) if steps and
           "newton_iterations" in info else None}
    if "benchmark_failure" in summary:
        row["failure"] = summary["benchmark_failure"]
    if t.size < 4:
        return row
    half = t >= t[0] + 0.5 * (t[-1] - t[0])  # the steady part
    first = ~half | (t == t[half][0])
    speed = float(np.polyfit(t[half], drift[half], 1)[0])
    row.update(window_s=[float(t[0]), float(t[-1])], drift_m=float(drift[-1]),
               drift_over_length=float(abs(drift[-1]) / BLOCK_LENGTH), creep_speed_m_per_s=speed,
               creep_over_friction_velocity=speed / eps_v,
               creep_speed_first_half_m_per_s=float(np.polyfit(t[first], drift[first], 1)[0]),
               drift_curve={"time_s": [float(v) for v in t[::5]], "drift_m": [float(v) for v in drift[::5]]})
    if t[-1] < HORIZON - 1e-9:
        ten = float(drift[-1] + speed * (HORIZON - t[-1]))
        row.update(extrapolated=True, drift_10s_m=ten)
    else:
        row.update(extrapolated=False, drift_10s_m=float(drift[-1]))
    row["drift_10s_over_length"] = abs(row["drift_10s_m"]) / BLOCK_LENGTH
    row["meets_target"] = row["drift_10s_over_length"] < TARGET
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=HORIZON, help="simulated time per run [s]")
    ap.add_argument("--dt", type=float, default=0.01, help="time step [s]")
    ap.add_argument("--factors", type=float, nargs="+", default=[1.0, 0.1, 0.01],
                    help="friction_velocity as multiples of the default eps_v")
    ap.add_argument("--max-iterations", type=int, default=None,
                    help="Newton iterations per step before the run fails (default: the scene's)")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall-time limit per run [s]")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "stiction.json"))
    ap.add_argument("--append", action="store_true", help="add the rows to those already in --out")
    args = ap.parse_args()
    from smem_core.bench.environment import environment

    how = " ".join(["python benchmarks/bench_stiction.py", *sys.argv[1:]])
    base = json.loads(SCENE.read_text())
    base["terms"][0].pop("friction_velocity", None)
    eps0, mass, unit = default_eps_v(base)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for k in args.factors:
            eps_v = None if k == 1.0 else k * eps0
            scene = scene_for(base, eps_v, args.dt, args.seconds, args.max_iterations)
            summary, out, wall = run(scene, folder, f"eps_{k:g}", args.timeout)
            t, drift = drift_curve(out, mass, unit)
            frames = json.loads((out / "run.json").read_text())["frames"]
            landing = sum(f["wall_s"] for f in frames[1:] if f["time"] <= LANDED + 1e-9)
            row = {"how": how, "load_average_1min_after": os.getloadavg()[0], "factor": k,
                   "friction_velocity_m_per_s": k * eps0, "dt_s": args.dt, "seconds": args.seconds,
                   "max_iterations": scene["integrator"].get("max_iterations", 50),
                   **measure(summary, t, drift, wall, k * eps0), "wall_first_0.2s_s": landing}
            rows.append(row)
            d = row.get("drift_10s_over_length")
            print(f"eps_v {k:g} x default ({k * eps0:.3g} m/s), dt {args.dt:g}: {row['status']}, "
                  f"{row['steps_done']} steps in {wall:.0f} s, "
                  f"median step {1e3 * (row['median_step_s'] or float('nan')):.0f} ms, "
                  f"{row['newton_iterations_per_step'] or float('nan'):.2f} Newton iterations/step; creep "
                  f"{row.get('creep_speed_m_per_s', float('nan')):.3g} m/s, drift over 10 s / length "
                  f"{d if d is not None else float('nan'):.3g}{' (extrapolated)' if row.get('extrapolated') else ''}"
                  f" (target {TARGET:g})", flush=True)
    previous = json.loads(Path(args.out).read_text())["results"] if args.append and Path(args.out).is_file() else []
    rows = previous + rows
    doc = {"benchmark": "bench_stiction", "how": list(dict.fromkeys(r["how"] for r in rows)),
           "scene": "scenes/slope_stick.json", "target_drift_over_length_10s": TARGET,
           "block_length_m": BLOCK_LENGTH, "default_friction_velocity_m_per_s": eps0,
           "predicted_creep_over_friction_velocity": CREEP_OVER_EPS_V,
           "creep_speed_window": "least-squares slope of the drift over the second half of the run after 0.2 s",
           **environment(), "results": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
