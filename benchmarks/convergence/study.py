"""Cantilever convergence study: tip error vs number of slabs for the paper's formulation, its
variants, the diagnosis runs and the convergent formulation (docs/convergence.md).

    /tmp/venv/bin/python benchmarks/convergence/study.py [--only NAME ...] [--slabs 2 4 8 16 32]

Every configuration is built at every slab count and at two quadrature levels (A and B, the
second finer in every direction); each build is solved for every error coefficient kappa of
its sweep. Results are appended to ``benchmarks/results/convergence/runs.jsonl`` (one JSON
object per solve; a configuration/slabs/level already there is skipped, so the study resumes).
``tables.py`` turns them into the tables and plots.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import REF_TIP, StaticCantilever, kinematics, refit  # noqa: E402

OUT = HERE.parents[1] / "benchmarks" / "results" / "convergence" / "runs.jsonl"
KAPPAS = (0.01, 0.1, 1.0, 10.0, 100.0)


def raycast(level: str, slabs: int) -> dict:
    """The pipeline's ray-cast rule (one Gauss-Legendre interval over the beam's length, midpoint cells
    across): A = 8 x 8 rays, 8 points per slab length; B = 12 x 12 rays, 16 per slab length."""
    g, m = (8, 8) if level == "A" else (12, 16)
    return {"type": "raycast", "grid": [g, g], "points_per_interval": m * slabs}


def aligned(level: str, slabs: int) -> object:
    """Ray-cast rule aligned with the parts (plugins/quadrature/raycast_aligned.py): 2 x 2 cells across,
    Gauss points per cell and direction, Gauss points per slab piece. A = 4 x 4 x 8, B = 6 x 6 x 12."""
    from smem_plugins.quadrature.raycast_aligned import AlignedRaycastQuadrature

    tp, m = (4, 8) if level == "A" else (6, 12)
    return AlignedRaycastQuadrature(grid=[2, 2], transverse_points=tp, points_per_interval=m)


def gauss_slab(level: str, slabs: int) -> object:
    """The first dense prototype's rule (docs/convergence.md, "Quadrature levels"): a tensor Gauss rule per slab, A = 4^3, B = 8^3."""
    from smem_plugins.quadrature.raycast_aligned import AlignedRaycastQuadrature

    n = 4 if level == "A" else 8
    return AlignedRaycastQuadrature(grid=[1, 1], transverse_points=n, points_per_interval=n, align_cells=False)


QUAD = {"raycast": raycast, "aligned": aligned, "gauss_slab": gauss_slab}

LINEAR = {"type": "raycast_linear"}  # the paper's weights, cutoff 0.5 x median part diagonal
SMOOTH1 = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}


def box_cells():
    from smem_plugins.origins.cells import BoxCellOrigins

    return BoxCellOrigins(tolerance=1e-6)


#: the paper's formulation as the study's first dense prototype ran it
PAPER = dict(degree=2, order=2, weighting=LINEAR, origins="slab", weight_gradients=True, fit="part",
             quad="raycast", solve=dict(error="blend", clamp="surface", gamma_length="model"))
#: the convergent formulation found here
CONVERGENT = dict(degree=2, order=2, weighting=SMOOTH1, origins="slab", weight_gradients=True, fit="shared",
                  quad="aligned", solve=dict(error="own", clamp="field", gamma_length="model", clamp_kappa=1e4))


def variant(base: dict, note: str, **over) -> dict:
    cfg = {**base, **{k: v for k, v in over.items() if k != "solve"}}
    cfg["solve"] = {**base["solve"], **over.get("solve", {})}
    cfg["note"] = note
    return cfg


CONFIGS: dict[str, dict] = {
    # ---- the paper's formulation and one-factor variations (measurement, work plan step 2)
    "paper": variant(PAPER, "paper: biquadratic parts, quadratic fits, with grad w, linear weights, per-slab origins"),
    "paper_gauss_slab": variant(PAPER, "paper, the prototype's per-slab tensor Gauss rule (4^3 / 8^3)",
                                quad="gauss_slab"),
    "paper_no_grad_w": variant(PAPER, "paper without grad w in F", weight_gradients=False),
    "paper_smooth": variant(PAPER, "paper with smooth weights (smoothstep ramp, smooth min)",
                            weighting={"type": "raycast_smooth"}),
    "paper_order1": variant(PAPER, "paper with linear fits", order=1),
    "paper_bilinear_order1": variant(PAPER, "bilinear parts, linear fits", degree=1, order=1),
    "paper_bilinear_order2": variant(PAPER, "bilinear parts, quadratic fits", degree=1),
    "paper_flow": variant(PAPER, "paper with the flow origins", origins="flow"),
    "paper_gamma_part": variant(PAPER, "paper with gamma_p = kappa E / l_p (part size)",
                                solve={"gamma_length": "part"}),
    # ---- diagnosis
    "diag_field_clamp": variant(PAPER, "paper + clamp on the deformation map (strong error term on the pinned cap)",
                                solve={"clamp": "field", "clamp_kappa": 1e4}),
    "diag_field_clamp_own": variant(PAPER, "paper + field clamp + error against each part's own polynomial",
                                    solve={"clamp": "field", "clamp_kappa": 1e4, "error": "own"}),
    "diag_part_fit_smooth": variant(CONVERGENT, "convergent but the paper's per-part fits", fit="part"),
    # ---- the convergent formulation and its ablations
    "convergent": variant(CONVERGENT, "shared fits per origin, field clamp, own-polynomial error, smooth weights "
                          "(cutoff = median part diagonal, no dropped weights), part-aligned Gauss quadrature"),
    "conv_surface_clamp": variant(CONVERGENT, "convergent, clamp by the pinned control points only",
                                  solve={"clamp": "surface"}),
    "conv_blend_error": variant(CONVERGENT, "convergent, the paper's blended-map error", solve={"error": "blend"}),
    "conv_linear_weights": variant(CONVERGENT, "convergent, the paper's linear weights (cutoff 0.5, threshold 1e-4)",
                                   weighting=LINEAR),
    "conv_linear_ramp": variant(CONVERGENT, "convergent, linear ramp (cutoff 1.0, threshold 0)",
                                weighting={"type": "raycast_linear", "cutoff_scale": 1.0, "threshold": 0.0}),
    "conv_smooth_cutoff05": variant(CONVERGENT, "convergent, smooth weights with cutoff 0.5",
                                    weighting={"type": "raycast_smooth", "threshold": 0.0}),
    "conv_smooth_cutoff15": variant(CONVERGENT, "convergent, smooth weights with cutoff 1.5",
                                    weighting={"type": "raycast_smooth", "cutoff_scale": 1.5, "threshold": 0.0}),
    "conv_threshold": variant(CONVERGENT, "convergent, small weights dropped (threshold 1e-4, the default)",
                              weighting={"type": "raycast_smooth", "cutoff_scale": 1.0}),
    "conv_raycast_quadrature": variant(CONVERGENT, "convergent, the pipeline's ray-cast quadrature",
                                       quad="raycast"),
    "conv_no_grad_w": variant(CONVERGENT, "convergent without grad w", weight_gradients=False),
    "conv_flow": variant(CONVERGENT, "convergent with the flow origins", origins="flow"),
    "conv_box_cells": variant(CONVERGENT, "convergent with the box_cells origins (plugins/origins/cells.py)",
                              origins="box_cells"),
    "conv_bilinear": variant(CONVERGENT, "convergent on bilinear parts", degree=1),
    "conv_order1": variant(CONVERGENT, "convergent with linear fits", order=1),
}

#: extra sweeps of single configurations: name -> (solve keyword, values)
SWEEPS = {"convergent": ("clamp_kappa", (1e2, 1e3, 1e4, 1e5, 1e6))}


def done_keys() -> set:
    if not OUT.exists():
        return set()
    keys = set()
    for line in OUT.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            keys.add((r["config"], r["slabs"], r["level"]))
    return keys


def run_one(name: str, cfg: dict, slabs: int, level: str) -> list[dict]:
    t0 = time.perf_counter()
    org = box_cells() if cfg["origins"] == "box_cells" else cfg["origins"]
    km = kinematics(slabs, degree=cfg["degree"], order=cfg["order"], weighting=cfg["weighting"],
                    quadrature=QUAD[cfg["quad"]](level, slabs), origins=org,
                    weight_gradients=cfg["weight_gradients"])
    km = refit(km, cfg["fit"])
    build_s = time.perf_counter() - t0
    sc = StaticCantilever(km)
    rows = []
    solves = [dict(cfg["solve"], kappa=k) for k in KAPPAS]
    if name in SWEEPS:
        key, values = SWEEPS[name]
        solves += [dict(cfg["solve"], kappa=1.0, **{key: v}) for v in values if v != cfg["solve"].get(key)]
    for opts in solves:
        sol = sc.solve(**opts)
        rows.append({
            "config": name, "note": cfg["note"], "slabs": slabs, "parts": sol.info["parts"], "level": level,
            "quadrature": cfg["quad"], "solve": opts, "degree": cfg["degree"], "order": cfg["order"],
            "weighting": cfg["weighting"], "origins": cfg["origins"] if isinstance(cfg["origins"], str) else "?",
            "origins_count": int(km.fit.n_origins), "fit": cfg["fit"], "weight_gradients": cfg["weight_gradients"],
            "tip_m": sol.tip_field_center, "error": sol.tip_field_center / REF_TIP - 1.0,
            "errors": sol.errors(), "points": sol.info["points"], "dofs": sol.info["dofs"],
            "residual": sol.info["residual"], "volume": sol.info["volume"], "cutoff": float(km.weights.cutoff),
            "parts_per_point": km.report["weights"]["parts_per_point_mean"],
            "build_s": build_s, "setup_s": sol.info["setup_s"], "solve_s": sol.info["solve_s"],
        })
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="configurations to run (default: all)")
    ap.add_argument("--slabs", nargs="*", type=int, default=[2, 4, 8, 16, 32])
    ap.add_argument("--levels", nargs="*", default=["A", "B"])
    args = ap.parse_args(argv)
    names = args.only or list(CONFIGS)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    done = done_keys()
    for name in names:
        cfg = CONFIGS[name]
        for slabs in args.slabs:
            for level in args.levels:
                if (name, slabs, level) in done:
                    continue
                t0 = time.perf_counter()
                try:
                    rows = run_one(name, cfg, slabs, level)
                except Exception as exc:  # record and go on: a failing variant is a result too
                    rows = [{"config": name, "slabs": slabs, "level": level, "failed": f"{type(exc).__name__}: {exc}",
                             "note": cfg["note"]}]
                    traceback.print_exc()
                with OUT.open("a") as f:
                    for r in rows:
                        f.write(json.dumps(r) + "\n")
                best = [r for r in rows if "error" in r and r["solve"].get("kappa") == 1.0]
                msg = f"{100 * best[0]['error']:+.3f}%" if best else rows[0].get("failed", "")
                print(f"{name:28s} N={slabs:3d} {level} kappa=1: {msg}  ({time.perf_counter() - t0:.1f} s)",
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
