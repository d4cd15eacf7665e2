"""Near-massless, near-stiffless motions of a free body: the spectra of the mass and stiffness matrices.

For each scene (its boundary conditions, contact terms and output removed; a linear material with the
scene's Young's modulus, nu = 0.3, rho = 1000 kg/m^3), the default formulation and the paper's
(``kinematics.formulation: "paper"``, the scene's other kinematics keys dropped) are built through
``smem_core.simulation.build_system``, and the script reports, on the free DOFs at the rest state:

- ``mass_ratio``: the smallest over the largest eigenvalue of the mass matrix M (the error term's mass
  included);
- ``stiffness_ratio``: the seventh smallest (the first after the six rigid motions) over the largest
  eigenvalue of the stiffness K;
- ``surface_ratio_counts``: how many motions of the free control points have a mass below 1e-4, 1e-3 and
  1e-2 of their surface's, relative to a translation's: the generalised eigenvalues r of
  ``(M_scalar, B)``, ``B = J' diag(a) J`` the surface samples' area-weighted Gram, divided by
  ``mass / area`` (r = 1 for a translation; a motion with r = 1e-4 moves the inside a hundredth as far as
  its surface, in the RMS sense), with the smallest r.

A motion with almost no mass and no stiffness is one the deformation map barely carries: contact and
friction, which act on the surface, then meet nothing that resists them (docs/convergence.md, "What is
not settled").

    python benchmarks/free_modes.py [SCENE ...]     # default: the scenes below; about a minute

Writes ``benchmarks/results/free_modes/results.json``.
"""
from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("slope_stick", "ball_drop", "cylinder_cantilever", "tube_cantilever", "torus_arc_cantilever", "cantilever")


def _scene(name: str, formulation: str) -> dict:
    data = json.loads((ROOT / "scenes" / f"{name}.json").read_text())
    for key in ("boundary_conditions", "terms", "output"):
        data.pop(key, None)
    E = float(data["materials"][0].get("youngs_modulus", 1e6))
    data["materials"] = [{"type": "linear", "youngs_modulus": E, "poisson_ratio": 0.3, "density": 1000.0}]
    if formulation == "paper":
        data["kinematics"] = {"formulation": "paper"}
        data.pop("quadrature", None)
    else:
        data.pop("kinematics", None)
    data["integrator"] = {"type": "quasi_static"}
    return data


def spectra(data: dict) -> dict:
    """The two ratios of a scene dict (generated geometry: relative paths would resolve against the current folder)."""
    from smem_core.scene import load_scene
    from smem_core.simulation import build_system

    system, _ = build_system(load_scene(copy.deepcopy(data)), cache=False)
    fd = system.free_dofs
    K = system.stiffness_free(system.q0.reshape(-1), fmt="dense")
    M = system.mass_matrix().toarray()[np.ix_(fd, fd)]
    k = np.linalg.eigvalsh(K)
    m = np.linalg.eigvalsh(M)
    r = surface_ratios(system)
    return {"free_dofs": int(fd.size), "quadrature_points": int(system.report["quadrature_points"]),
            "mass_ratio": float(m[0] / m[-1]), "stiffness_ratio": float(k[6] / k[-1]),
            "surface_ratio_min": float(r[0]),
            "surface_ratio_counts": {f"{t:g}": int((r < t).sum()) for t in SURFACE_THRESHOLDS}}


SURFACE_THRESHOLDS = (1e-4, 1e-3, 1e-2)


def surface_ratios(system) -> np.ndarray:
    """(n,) ascending r of every motion of the free control points (see the module docs)."""
    import scipy.linalg
    import scipy.sparse as sp

    dm = system.disc
    pts = np.unique(np.asarray(system.free_dofs).reshape(-1) // 3)
    J = sp.csr_matrix(dm.J)[:, pts]
    a = np.asarray(dm.sample_areas, dtype=float)
    B = (J.T @ sp.diags(a) @ J).toarray()
    Ms = sp.csr_matrix(system.mass_scalar)[pts][:, pts].toarray()
    lam = scipy.linalg.eigh(Ms, B, eigvals_only=True)
    return np.sort(lam) / (float(system.report["mass_kg"]) / float(a.sum()))


def main(argv: list[str]) -> int:
    names = argv or list(SCENES)
    rows = []
    for name in names:
        for form in ("convergent", "paper"):
            r = {"scene": name, "formulation": form, **spectra(_scene(name, form))}
            rows.append(r)
            counts = " / ".join(str(c) for c in r["surface_ratio_counts"].values())
            print(f"{name:22s} {form:10s} DOFs {r['free_dofs']:5d}  M min/max {r['mass_ratio']:.1e}  "
                  f"K 7th/max {r['stiffness_ratio']:.1e}  r < 1e-4 / 1e-3 / 1e-2: {counts}", flush=True)
    out = ROOT / "benchmarks" / "results" / "free_modes" / "results.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
