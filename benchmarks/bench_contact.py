"""What contact costs per step: the public path (`smem run`) on the contact scenes, each against the same scene
without its contact term (free fall: the baseline, measured in the same run), as ratios.

Scenes: scenes/torus_drop.json (IPC against the floor), scenes/two_bodies.json (IPC between two bodies), the
torus drop with penalty_planes and the linearly implicit Euler, and scenes/creature_drop.json (1,638 DOFs, in the
1,000-4,000 DOF range of the contact issue's speed target: a contact step within 3x the contact-free one). Per run: the median step, Newton iterations,
the contact pairs and the closest distance of the last frame, and the ratio to the run without contact.

Writes benchmarks/results/contact.json.

    python benchmarks/bench_contact.py [--steps 40] [--out benchmarks/results/contact.json]
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def variants(steps: int) -> dict[str, tuple[dict, dict]]:
    """name -> (scene with contact, the same scene without its terms)."""
    drop = json.loads((ROOT / "scenes" / "torus_drop.json").read_text())
    two = json.loads((ROOT / "scenes" / "two_bodies.json").read_text())
    creature = json.loads((ROOT / "scenes" / "creature_drop.json").read_text())
    penalty = copy.deepcopy(drop)
    penalty["terms"] = [{"type": "penalty_planes", "planes": drop["terms"][0]["planes"]}]
    penalty["integrator"] = {"type": "linearly_implicit_euler", "dt": 0.005}
    out = {}
    for name, scene in (("torus_drop ipc", drop), ("two_bodies ipc", two), ("torus_drop penalty", penalty),
                        ("creature_drop ipc", creature)):
        scene = dict(scene, steps=steps, steps_per_frame=steps, output=[])
        if "geometry" in scene:
            scene["geometry"] = dict(scene["geometry"])
        free = dict(scene, terms=[])
        out[name] = (scene, free)
    return out


def run(scene: dict, folder: Path, name: str) -> dict:
    path = folder / f"{name}.json"
    # the contact scenes use generated geometry only: a copy runs from any folder
    path.write_text(json.dumps(scene))
    out = folder / name
    proc = subprocess.run([sys.executable, "-m", "smem_core.cli", "run", str(path), "--out", str(out)],
                          capture_output=True, text=True, timeout=3600, cwd=ROOT,
                          env={**os.environ, "SMEM_CACHE_DIR": str(folder / "cache")})
    if proc.returncode != 0:
        raise SystemExit(f"{name}: smem run failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    s = json.loads((out / "summary.json").read_text())
    steps = s["step_times_s"]["all"]
    info = s["integrator"]["info"]
    last = (s.get("terms") or [{}])[-1]
    return {"dofs": s["dofs"], "median_step_s": statistics.median(steps), "steps": len(steps),
            "newton_iterations": info.get("newton_iterations"), "last_frame_terms": last}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "contact.json"))
    args = ap.parse_args()
    from smem_core.bench.environment import environment

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, (scene, free) in variants(args.steps).items():
            key = name.replace(" ", "_")
            with_contact = run(scene, folder, key)
            without = run(free, folder, key + "_free")
            results[name] = {"contact": with_contact, "free": without,
                             "step_ratio": with_contact["median_step_s"] / without["median_step_s"]}
            print(f"{name}: {with_contact['median_step_s'] * 1e3:.1f} ms/step with contact, "
                  f"{without['median_step_s'] * 1e3:.1f} ms without: {results[name]['step_ratio']:.2f}x", flush=True)
    doc = {"benchmark": "bench_contact", "how": " ".join(["python benchmarks/bench_contact.py", *sys.argv[1:]]),
           "steps": args.steps, **environment(), "results": results}
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
