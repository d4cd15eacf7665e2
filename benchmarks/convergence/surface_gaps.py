"""The output surfaces: the slabs' parts are unjoined, so their deformed surfaces can open along the
shared edges. Largest and mean gap over all interface edges, as a fraction of the tip deflection, for the
paper's formulation (``kinematics.formulation: "paper"``) and the default one (``convergent``), on the
slab cantilever of docs/convergence.md (N = 4, 8, 16, 32 slabs; the paper's with the ray-cast rule at
level A, see :func:`quadrature`).

Every number comes from the path a user runs: the scene is preprocessed by
:func:`smem_core.pipeline.build`, its :class:`~smem_core.dynamics.system.MechanicalSystem` is built by
:func:`smem_core.simulation.build_system` and solved by the scene's ``quasi_static`` integrator (one load
step; linear material, so one Newton step).

    python benchmarks/convergence/surface_gaps.py

Writes ``benchmarks/results/convergence/surface_gaps.json`` (one row per formulation and slab count:
config, slabs, error (tip of the deformation map at (L, 0, 0) against the 3-D reference), max_gap_over_tip,
mean_gap_over_tip of the control points as solved, and written_max_gap_over_tip, written_mean_gap_over_tip
of the surface the writers write, ``coupling.surface``) and prints the table.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "benchmarks" / "results" / "convergence" / "surface_gaps.json"
REF_TIP = 14.722e-3  # m, converged 3-D tip deflection of the slab cantilever (docs/design.md section 13)
L = 1.0  # m, beam length (the slab_beam generator's default)
SLABS = (4, 8, 16, 32)
#: row name -> the scene's kinematics block (None: the default formulation, "convergent")
FORMULATIONS = {"paper": {"formulation": "paper"}, "convergent": None}


def quadrature(name: str, slabs: int) -> dict | None:
    """The scene's quadrature block: the formulation's own (None) for the default formulation; for the paper's,
    its ray-cast rule at the study's level A (8 x 8 rays, 8 points per slab length). The ray-cast rule's
    defaults put 4 points along the whole 1 m beam (1,024 points at any N), too few for the beam's length:
    measured +35 / +330 / +935 / +2,900 % tip error at N = 4 / 8 / 16 / 32 with them."""
    if name != "paper":
        return None
    return {"type": "raycast", "grid": [8, 8], "points_per_interval": 8 * int(slabs)}


def scene(slabs: int, kinematics: dict | None, quad: dict | None = None) -> dict:
    """The slab cantilever scene: clamped at x = 0, gravity -9.8 m/s^2 along y, linear material."""
    d = {
        "geometry": {"type": "slab_beam", "slabs": int(slabs), "degree": 2},
        "materials": [{"type": "linear", "youngs_modulus": 1e8, "poisson_ratio": 0.3, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-6, -1, -1], [1e-6, 1, 1]]}}],
        "integrator": {"type": "quasi_static"},
        "steps": 1,
    }
    if kinematics is not None:
        d["kinematics"] = dict(kinematics)
    if quad is not None:
        d["quadrature"] = dict(quad)
    return d


def solve(d: dict):
    """``(km, q, qs)``: the scene's kinematic model, its solved control points (N, 3) [m] (model-local) and
    those of the surface the writers write (``coupling.surface``: the same for the paper's formulation, each
    part's fit of the deformation map for the default)."""
    from smem_core.dynamics.discretisation import Discretisation
    from smem_core.pipeline import build
    from smem_core.scene import load_scene
    from smem_core.simulation import build_system

    sc = load_scene(d)
    km = build(sc)
    system, _ = build_system(sc, disc=Discretisation.from_kinematic_model(km), cache=False)
    integ = sc.stage("integrator")
    integ.setup(system, 1)
    state = integ.step(system, integ.initial_state(system))
    q = np.asarray(state.q, dtype=float).reshape(-1, 3)
    return km, q, np.asarray(system.surface_points(q), dtype=float)


def interface_gaps(parts, offsets, q0: np.ndarray, q: np.ndarray, n: int = 11) -> dict:
    """Largest and mean distance between the deformed surfaces of neighbouring slabs along their shared
    edges, as a fraction of the tip deflection (the slabs' parts are unjoined: the output surfaces may open).

    parts: the model's parts (``KinematicModel.model.parts``, named ``slab{k}_{face}`` and ``end_x...``);
    offsets: (P + 1,) their control-point offsets; q0, q: (N, 3) rest and solved control points in the
    parts' frame [m] (``KinematicModel.q0``, the integrator's state).
    For every slab face and its namesake on the next slab, ``n`` points of the rest edge at the interface
    plane are projected onto each rest surface (closest points) and evaluated on both deformed surfaces.
    The tip deflection is -u_y averaged over the last part's (the free end cap's) control points."""
    names = [p.name for p in parts]
    worst, mean = 0.0, []
    t = np.linspace(0.0, 1.0, n)
    for i, nm in enumerate(names):
        if not nm.startswith("slab"):
            continue
        k, face = nm.split("_")
        nxt = f"slab{int(k[4:]) + 1}_{face}"
        if nxt not in names:
            continue
        j = names.index(nxt)
        box = parts[i].bounding_box()
        P = box[0][None, :] + t[:, None] * (box[1] - box[0])[None, :]
        P[:, 0] = box[1, 0]  # the part's rest edge at its x = max end
        a = parts[i].with_control_points(q[offsets[i]:offsets[i + 1]])
        b = parts[j].with_control_points(q[offsets[j]:offsets[j + 1]])
        _, pa = parts[i].closest_points(P)
        _, pb = parts[j].closest_points(P)
        d = np.linalg.norm(a.evaluate(pa[:, 0], pa[:, 1]) - b.evaluate(pb[:, 0], pb[:, 1]), axis=1)
        worst = max(worst, float(d.max()))
        mean.append(float(d.mean()))
    end = slice(int(offsets[-2]), int(offsets[-1]))
    tip = float(-(q[end, 1] - q0[end, 1]).mean())
    return {"max_gap_over_tip": worst / tip, "mean_gap_over_tip": float(np.mean(mean)) / tip}


def main() -> int:
    rows = []
    for name, kin in FORMULATIONS.items():
        for n in SLABS:
            km, q, qs = solve(scene(n, kin, quadrature(name, n)))
            centre = np.array([[L, 0.0, 0.0]]) - np.asarray(km.origin, dtype=float)
            u_c = km.deform(q, centre)[0] - centre[0]
            g = interface_gaps(km.model.parts, km.model.offsets(), km.q0, q)
            w = interface_gaps(km.model.parts, km.model.offsets(), km.q0, qs)
            rows.append({"config": name, "slabs": n, "error": float(-u_c[1] / REF_TIP - 1.0), **g,
                         **{f"written_{k}": v for k, v in w.items()}})
            print(f"{name:10s} N={n:2d} tip {100 * rows[-1]['error']:+6.2f} %  solved: gap max "
                  f"{100 * g['max_gap_over_tip']:.2f} %  mean {100 * g['mean_gap_over_tip']:.2f} %; written: max "
                  f"{100 * w['max_gap_over_tip']:.2f} %  mean {100 * w['mean_gap_over_tip']:.2f} % of the tip",
                  flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
