"""A/B of the stencil assembly: the group-by-group sum into the (n, n) blocks (now) against holding every group's
blocks at once and summing them with one bincount per pair (before), on the same system, in one run.

Models: the cantilever of 8 and 16 slabs (default formulation, scenes/cantilever.json's quadrature) and the
creature of benchmarks/bench_creature.py. Per model: the median of ``--repeats`` assemblies of each way, their
ratio (the two ways alternated), the peak extra memory each way needs (the before way's sum_g 6 s_g^2 doubles, computed, not allocated
where it would not fit) and the largest difference of the two matrices (they must agree to rounding).
Results: benchmarks/results/assembly_ab.json.

    python benchmarks/bench_assembly.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from smem_core.dynamics.assembly import CHUNK_BYTES, _PAIRS


def before(asm, A):
    """The assembly as it was: every group's pair blocks concatenated, then one bincount per pair."""
    A5 = np.asarray(A, dtype=float).reshape(-1, 3, 3, 3, 3)
    ci = np.array([c for c, _ in _PAIRS])
    ei = np.array([e for _, e in _PAIRS])
    pieces, targets = [], []
    for pts, cols, g in asm.groups:
        m, s = g.shape[0], g.shape[2]
        Ag = A5[pts][:, ci, :, ei, :]
        T = np.matmul(Ag.transpose(1, 0, 2, 3).reshape(m, 18, 3), g)
        T = T.reshape(m, 6, 3, s).transpose(0, 2, 1, 3).reshape(3 * m, 6 * s)
        Kg = g.reshape(3 * m, s).T @ T
        pieces.append(Kg.reshape(s, 6, s).transpose(1, 0, 2).reshape(6, s * s))
        targets.append((cols[:, None] * asm.n + cols[None, :]).reshape(-1))
    vals, tg = np.concatenate(pieces, axis=1), np.concatenate(targets)
    n = asm.n
    blocks = [np.bincount(tg, weights=vals[p], minlength=n * n).reshape(n, n) for p in range(6)]
    K = np.empty((n, 3, n, 3))
    for p, (c, e) in enumerate(_PAIRS):
        K[:, c, :, e] = blocks[p]
        if c != e:
            K[:, e, :, c] = blocks[p].T
    return K.reshape(3 * n, 3 * n)


def measure(name, scene, repeats):
    from smem_core.dynamics.assembly import StencilAssembler
    from smem_core.scene import load_scene
    from smem_core.simulation import build_system, preprocess

    sc = load_scene(scene)
    disc = preprocess(sc).disc
    system, _ = build_system(sc, disc)
    Dq = system.elastic.Dq if hasattr(system.elastic, "Dq") else None
    asm = StencilAssembler(Dq, system.free)
    rng = np.random.default_rng(0)
    A = rng.standard_normal((disc.n_points, 9, 9))
    A = A + A.transpose(0, 2, 1)
    held = 8 * 6 * sum(len(c) ** 2 for _, c, _ in asm.groups)
    out = {"model": name, "free_control_points": int(asm.n), "groups": asm.n_groups,
           "before_extra_bytes": int(held), "now_extra_bytes": int(8 * 6 * asm.n ** 2 + min(held * 7 / 6, CHUNK_BYTES))}
    asm.assemble(A)  # untimed: first touches of the memory, for both ways alike
    if held < 4e9:
        before(asm, A)
    t_now, t_before = [], []
    for _ in range(repeats):  # alternated, so drifts of the shared machine's load hit both ways alike
        t0 = time.perf_counter(); K1 = asm.assemble(A); t_now.append(time.perf_counter() - t0)
        if held < 4e9:
            t0 = time.perf_counter(); K0 = before(asm, A); t_before.append(time.perf_counter() - t0)
    out["now_s"] = statistics.median(t_now)
    if held < 4e9:
        out["before_s"] = statistics.median(t_before)
        out["ratio_now_over_before"] = out["now_s"] / out["before_s"]
        out["max_difference_relative"] = float(np.abs(K1 - K0).max() / np.abs(K0).max())
    else:
        out["before_s"] = None
        out["note"] = "the before way would need more memory than this machine has; not run"
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/results/assembly_ab.json")
    args = ap.parse_args()
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "benchmarks"))
    from bench_creature import SCENE as CREATURE
    from smem_core.bench.environment import environment

    base = json.loads((root / "scenes" / "cantilever.json").read_text())
    base["output"] = []
    rows = []
    for slabs in (8, 16):
        sc = json.loads(json.dumps(base))
        sc["geometry"]["slabs"] = slabs
        sc["materials"] = [{"type": "neohookean", "youngs_modulus": 1e7, "poisson_ratio": 0.3, "density": 1000.0}]
        rows.append(measure(f"cantilever, {slabs} slabs", sc, args.repeats))
        print(json.dumps(rows[-1]), flush=True)
    rows.append(measure("creature", dict(CREATURE, steps=1), args.repeats))
    print(json.dumps(rows[-1]), flush=True)
    Path(args.out).write_text(json.dumps({"benchmark": "assembly_ab", "rows": rows, "environment": environment()},
                                         indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
