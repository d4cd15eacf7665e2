"""Throughput of a batch of runs on a 2-worker Dask LocalCluster against the same runs one after another.

The batch: ``--scenes`` (20) copies of ``scenes/cantilever.json`` (918 DOFs, linearly implicit
Euler, ``--steps`` steps), each with its own Young's modulus (1e7 .. 1e8 Pa) so no two runs are
alike, writing only checkpoints. Measured in one run of this script:

1. **serial**: :func:`smem_core.batch.run_batch` with the serial executor, every run in this
   process, one after another (taichi and BLAS on 1 thread, as each worker);
2. **dask**: the same scenes on a ``LocalCluster`` of ``--workers`` single-threaded worker
   processes (started before the clock starts; its start-up time is reported on its own).

Each mode has its own empty preprocessing cache (both pay the preprocessing of the shared
geometry: once serially, once per worker that meets it first); taichi's kernel cache is
warmed first by a 1-step run in this process and in each worker (taichi started, kernels
loaded; untimed, each with its own cache), so both modes are timed in the steady state. The last frame
of every run is checked to be equal in both modes. Throughput is runs per second of wall
time; the ratio is dask / serial. The machine's load average before and after goes into the
results: other work on the cores lowers the ratio.

    python benchmarks/bench_batch.py [--scenes 20] [--steps 120] [--workers 2] [--out benchmarks/results/batch.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "batch.json"))
    args = ap.parse_args(argv)

    from smem_core.bench.environment import limit_threads

    limit_threads(1, override=True)  # before numpy and taichi load: one thread, as each worker has
    import numpy as np

    from smem_core.batch import DaskExecutor, SerialExecutor, run_batch
    from smem_core.bench.environment import git_commit, machine, thread_report, versions
    from smem_core.simulation import simulate

    base = json.loads((ROOT / "scenes" / "cantilever.json").read_text(encoding="utf-8"))
    base["geometry"] = dict(base["geometry"])
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="smem-bench-batch-") as tmp:
        tmp = Path(tmp)
        paths = []
        for i, e in enumerate(np.geomspace(1e7, 1e8, args.scenes)):
            sc = json.loads(json.dumps(base))
            sc.update(name=f"cantilever_{i:02d}", steps=args.steps, steps_per_frame=max(args.steps // 10, 1),
                      output=[])
            sc["materials"][0]["youngs_modulus"] = float(e)
            p = tmp / "scenes" / f"cantilever_{i:02d}.json"
            p.parent.mkdir(exist_ok=True)
            p.write_text(json.dumps(sc))
            paths.append(p)
        # warm taichi's kernel cache (shared on disk with the workers)
        os.environ["SMEM_CACHE_DIR"] = str(tmp / "cache-warmup")
        warm = json.loads(paths[0].read_text())
        warm["steps"] = 1
        simulate(warm, tmp / "warmup", progress=False, log=None)

        os.environ["SMEM_CACHE_DIR"] = str(tmp / "cache-serial")
        t0 = time.perf_counter()
        serial = run_batch(paths, tmp / "serial", SerialExecutor())
        t_serial = time.perf_counter() - t0
        print(f"serial: {args.scenes} runs in {t_serial:.1f} s", file=sys.stderr)

        os.environ["SMEM_CACHE_DIR"] = str(tmp / "cache-dask")
        t0 = time.perf_counter()
        with DaskExecutor(n_workers=args.workers) as ex:
            t_start = time.perf_counter() - t0
            # each worker starts taichi and loads the kernels as this process did in its warm-up
            ex.client.run(_warm_up, warm, str(tmp / "warmup-workers"))
            t0 = time.perf_counter()
            dask = run_batch(paths, tmp / "dask", ex)
            t_dask = time.perf_counter() - t0
        print(f"dask: {args.scenes} runs in {t_dask:.1f} s (+ {t_start:.1f} s cluster start)", file=sys.stderr)
        load_after = os.getloadavg()

        equal = []
        for r in serial["runs"]:
            a = np.load(tmp / "serial" / r["name"] / "state" / f"frame_{r['frames'] - 1:06d}.npz")["q"]
            b = np.load(tmp / "dask" / r["name"] / "state" / f"frame_{r['frames'] - 1:06d}.npz")["q"]
            equal.append(bool(np.array_equal(a, b)))

    def per_run(result):
        return [{k: r.get(k) for k in ("name", "status", "frames", "dofs", "step_median_s", "run_wall_s",
                                       "preprocess_cached", "machine")} for r in result["runs"]]

    ok = all(r["status"] == "finished" for r in serial["runs"] + dask["runs"])
    out = {
        "benchmark": "batch",
        "description": f"{args.scenes} runs of scenes/cantilever.json (918 DOFs, {args.steps} steps of linearly "
                       f"implicit Euler, Young's modulus 1e7..1e8 Pa) one after another in one process against a "
                       f"{args.workers}-worker Dask LocalCluster (1 thread per worker), measured in the same run",
        "scenes": args.scenes, "steps": args.steps, "workers": args.workers,
        "serial_wall_s": t_serial, "dask_wall_s": t_dask, "dask_cluster_start_s": t_start,
        "serial_runs_per_s": args.scenes / t_serial, "dask_runs_per_s": args.scenes / t_dask,
        "throughput_ratio": t_serial / t_dask,
        "throughput_ratio_with_cluster_start": t_serial / (t_dask + t_start),
        "all_finished": ok, "last_frames_equal": all(equal),
        # per-step time inside a run, dask over serial: near 1 on free cores; about 2 x workers / cores
        # (or more) when other work holds the cores, which is then what limits the throughput ratio
        "step_median_ratio_dask_over_serial": float(np.median([r["step_median_s"] for r in dask["runs"]])
                                                    / np.median([r["step_median_s"] for r in serial["runs"]])),
        "dask_processes": sorted({r["machine"]["pid"] for r in dask["runs"]}),
        "executor": dask["executor"],
        "load_average_before": list(load_before), "load_average_after": list(load_after),
        "note": "load averages are (1, 5, 15 min); the machine's cores are shared with other work, which "
                "lowers the ratio (2 workers on 2 cores need both cores free)",
        "machine": machine(), "versions": {**versions(), "distributed": _version("distributed")},
        "threads": thread_report(), "git_commit": git_commit(),
        "runs": {"serial": per_run(serial), "dask": per_run(dask)},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    print(json.dumps({k: out[k] for k in ("serial_wall_s", "dask_wall_s", "throughput_ratio", "last_frames_equal",
                                          "step_median_ratio_dask_over_serial",
                                          "load_average_before", "load_average_after")}, indent=1))
    return 0 if ok and all(equal) else 1


def _warm_up(scene: dict, folder: str) -> None:
    """A 1-step run in a worker (own cache and folder): taichi started, kernels loaded."""
    from smem_core.simulation import simulate

    old = os.environ.get("SMEM_CACHE_DIR")
    os.environ["SMEM_CACHE_DIR"] = f"{folder}/cache-{os.getpid()}"
    simulate(scene, f"{folder}/{os.getpid()}", progress=False, log=None)
    if old is not None:
        os.environ["SMEM_CACHE_DIR"] = old


def _version(dist: str) -> str | None:
    import importlib.metadata

    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


if __name__ == "__main__":
    sys.exit(main())
