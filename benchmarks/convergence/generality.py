"""Does the convergent formulation generalise beyond the slab cantilever? (docs/convergence.md, "Generality")

Two studies, every number measured here:

1. **Scenes.** Every scene in ``scenes/`` is preprocessed with
   (a) its own settings; (b) the convergent formulation (``kinematics.fit: "shared"``, origins
   ``box_cells``, ``coupling.error: "own"``, weights ``raycast_smooth`` with cutoff 1.0 and
   threshold 0, quadrature ``raycast_aligned``); (c) the same with the scene's own origins
   (``flow`` where the scene gives none); (d) the same with origins ``grouped``;
   (bL), (dL): (b) and (d) with ``kinematics.fit: "shared_local"``.
   For each: origins, DOFs, quadrature points, preprocessing time, whether a rigid and an affine map
   of the rest control points are reproduced exactly at the quadrature points and at other interior
   points (x and F), and, for scenes with an integrator, a few steps of the scene's own integrator:
   finite, energies and the mean and largest control-point displacement, compared with (a).
2. **Cantilever.** The slab beam of docs/convergence.md (reference tip 14.722 mm) at 4, 8 and 16 slabs,
   straight and turned by 30 degrees about z (the same physics: square section, gravity -z, clamped
   at its x' = 0 end; box-based rules are not invariant under the turn), solved statically
   (small strain, linear material) with the own-polynomial error term, for each origin rule / fit,
   through the public path: the kinematic model's ``MechanicalSystem`` (``MechanicalSystem.build``,
   ``error="own"``) with the ``pin`` condition selecting the x' = 0 control points, solved by one
   load step of the ``quasi_static`` integrator.

The quadrature of (b)-(d) is ``raycast_aligned`` with the scene's ray density (grid halved, 2 x 2 rays per
cell) and ``points_per_interval`` 4; on the teapot a grid of 6 x 6 cells and 1 point per piece: its 32 patch
boxes cut each ray into about 12 pieces, and at the scene's density (10 x 10 cells, 4 points per piece)
the rule has 19,384 points (13 times the scene's 1,464) and the smooth weights take 37 s.

The fits and origins are the library's (:func:`smem_core.kinematics.shared_fit.build_shared_fit`, the
registered origins stage ``grouped`` of ``plugins/origins/grouped.py``); the shared fits' two fixes (zeroing
monomial columns that are rounding noise, dropping undetermined directions from the quadratic coefficients
only so affine maps stay exact) and the ``grouped`` rule were found and first written in this study.

Run (about 15 minutes on a shared 2-core machine)::

    python benchmarks/convergence/generality.py [--only scenes|cantilever] [--scenes a,b]

Writes ``benchmarks/results/convergence/generality/results.json`` and ``results.md``.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "benchmarks" / "results" / "convergence" / "generality"

from smem_core.dynamics.time_loop import run_steps  # noqa: E402
from smem_core.errors import SmemError  # noqa: E402
from smem_core.geometry import Model  # noqa: E402
from smem_core.kinematics.deformation import operators  # noqa: E402
from smem_core.kinematics.fitting import build_fit  # noqa: E402
from smem_core.kinematics.rest import build_rest_geometry  # noqa: E402
from smem_core.kinematics.shared_fit import build_shared_fit  # noqa: E402
from smem_core.pipeline import KinematicModel, _stage  # noqa: E402
from smem_core.stages.origins import OriginStrategy  # noqa: E402
from smem_core.stages.quadrature import QuadratureRule  # noqa: E402
from smem_core.stages.weighting import WeightingScheme  # noqa: E402
from smem_plugins.conditions import Pin  # noqa: E402

SCENES = ("cantilever", "twist", "teapot_hang", "mug", "cross", "nested", "teapot")
SMOOTH = {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0}
REF_TIP = 14.722e-3  # m, 3-D reference of the slab cantilever (docs/design.md section 13)
RNG_SEED = 7


# ====================================================================== fits
def fit_function(kind: str):
    """(parts, samples, part_origin, order, offsets=, lengths=) -> (Fit, report): the library's fits
    (``kinematics.fit``: ``per_part``, ``shared``, ``shared_local``)."""
    if kind == "per_part":
        return lambda *a, **k: (build_fit(*a, **k), {"fit": "per_part"})
    if kind in ("shared", "shared_local"):
        return lambda *a, **k: build_shared_fit(*a, **k, local=kind == "shared_local")
    raise ValueError(kind)


# ====================================================================== building
class CachedField:
    """A weight field that remembers its evaluations (the variants of one Prepared evaluate it at the same
    samples and interior points; on the teapot one evaluation costs about 5 ms a point)."""

    def __init__(self, field):
        self._field, self._memo = field, {}

    def evaluate(self, X, gradients: bool = True):
        X = np.ascontiguousarray(X, dtype=float)
        key = (X.shape, hash(X.tobytes()), bool(gradients))
        if key not in self._memo:
            self._memo[key] = self._field.evaluate(X, gradients=gradients)
        return self._memo[key]

    def __getattr__(self, name):
        return getattr(self._field, name)


class Prepared:
    """The expensive, fit-independent preprocessing (samples, rest geometry, quadrature, weights) of a
    model, from which kinematic models with any origins and fit are made cheaply."""

    def __init__(self, model: Model, *, weighting, quadrature, samples_rule="gauss_legendre", samples_extra=1,
                 resolution=8, weight_gradients=True):
        self.model, self.timings = model, {}
        t0 = time.perf_counter()
        self.samples = [p.sample(samples_rule, int(samples_extra)) for p in model.parts]
        self.rest = build_rest_geometry(model, self.samples, int(resolution))
        t1 = time.perf_counter()
        qrule = _stage(quadrature, "quadrature", "quadrature", QuadratureRule)
        self.quad = qrule.build(model, self.rest.caster, mesh=self.rest.mesh)
        t2 = time.perf_counter()
        wscheme = _stage(weighting, "kinematics.weights", "weighting", WeightingScheme)
        field, self.weights = wscheme.prepare(self.rest, self.quad.points, gradients=bool(weight_gradients))
        self.field = CachedField(field)
        t3 = time.perf_counter()
        self.weight_gradients = bool(weight_gradients)
        self.timings = {"geometry": t1 - t0, "quadrature": t2 - t1, "weights": t3 - t2}

    def kinematic_model(self, origins, fit: str = "per_part", order: int = 2) -> KinematicModel:
        t0 = time.perf_counter()
        ostrat = _stage(origins, "kinematics.origins", "origins", OriginStrategy)
        assignment = ostrat.assign(self.rest, self.weights, self.quad.points, self.quad.volumes)
        t1 = time.perf_counter()
        f, rep = fit_function(fit)(self.model.parts, self.samples, assignment.part_origin, int(order),
                                   offsets=self.model.offsets(), lengths=self.rest.lengths)
        Gam, G = operators(f, self.weights, self.quad.points, weight_gradients=self.weight_gradients)
        t2 = time.perf_counter()
        timings = {**self.timings, "origins": t1 - t0, "fit_operators": t2 - t1}
        timings["total"] = float(sum(timings.values()))
        report = {"origins": dict(assignment.report), "fit": {**f.report(), **rep},
                  "quadrature": dict(self.quad.report),
                  "weights": self.weights.report()}
        return KinematicModel(model=self.model, rest=self.rest, q0=self.model.control_points(), quadrature=self.quad,
                              field=self.field, weights=self.weights, origins=assignment, fit=f, Gamma=Gam, G=G,
                              weight_gradients=self.weight_gradients, timings=timings, report=report)


# ====================================================================== checks from mathematics
def _rotation(rng) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def motion_errors(km, seed: int = RNG_SEED, n_interior: int = 40) -> dict:
    """Largest errors of x (relative to the model size) and F when the control points move by a rigid and by
    an affine map ``q = A q0 + t``: the exact answer is ``x = A X + t``, ``F = A`` everywhere (the weights are a
    partition of unity and every origin's polynomial reproduces an affine map)."""
    rng = np.random.default_rng(seed)
    size = float(km.rest.size)
    Xq = km.quadrature_points
    idx = rng.choice(len(Xq), size=min(n_interior, len(Xq)), replace=False)
    Xi = Xq[idx] + rng.uniform(-1e-3, 1e-3, (len(idx), 3)) * size
    t = rng.normal(size=3) * size
    R = _rotation(rng)
    maps = {"rigid": R, "affine": R @ np.diag([1.3, 0.8, 1.1]) + 0.2 * rng.normal(size=(3, 3))}
    from smem_core.kinematics.deformation import gradients, positions

    Gi, Di = km.operators_at(Xi, with_gradient=True)  # once: the weight field's evaluation is the cost
    out = {}
    for name, A in maps.items():
        q = km.q0 @ A.T + t
        Z = km.coefficients(q)
        ex = max(np.abs(km.deform(q) - (Xq @ A.T + t)).max(), np.abs(positions(Gi, Z) - (Xi @ A.T + t)).max())
        eF = max(np.abs(km.deformation_gradient(q) - A).max(), np.abs(gradients(Di, Z) - A).max())
        out[name] = {"x": float(ex / size), "F": float(eF)}
    out["exact"] = bool(all(v["x"] < 1e-9 and v["F"] < 1e-7 for v in out.values()))
    return out


# ====================================================================== scenes
def scene_dict(name: str) -> dict:
    path = ROOT / "scenes" / f"{name}.json"
    d = json.loads(path.read_text())
    if "path" in d.get("geometry", {}):
        d["geometry"]["path"] = str((path.parent / d["geometry"]["path"]).resolve())
    return d


def aligned_quadrature(q: dict, name: str) -> dict:
    """raycast_aligned with the scene's ray density: grid halved, 2 x 2 rays per cell."""
    if q.get("type") == "raycast_aligned":
        return dict(q)  # the scene's own (scenes/cantilever.json now)
    out = {"type": "raycast_aligned", "grid": [max(1, math.ceil(g / 2)) for g in q.get("grid", [16, 16])],
           "transverse_points": 2, "points_per_interval": 4}
    if name.startswith("teapot"):  # 32 curved patch boxes cut every ray into about 12 pieces
        out["grid"], out["points_per_interval"] = [6, 6], 1
    for k in ("axis", "inside_rule"):
        if k in q:
            out[k] = q[k]
    return out


#: variant -> (origins override or None for the scene's own, fit, convergent weights/quadrature/error)
VARIANTS = {
    "a": (None, None, False),  # the scene's own kinematics.fit
    "b": ({"type": "box_cells"}, "shared", True),
    "bL": ({"type": "box_cells"}, "shared_local", True),
    "c": (None, "shared", True),
    "d": ({"type": "grouped"}, "shared", True),
    "dL": ({"type": "grouped"}, "shared_local", True),
}
VARIANT_TEXT = {
    "a": "scene's own settings",
    "b": "convergent (origins box_cells, fit shared, error own, smooth weights, aligned quadrature)",
    "bL": "as b with fit shared_local (scenes/cantilever_convergent.json now)",
    "c": "as b with the scene's own origins (flow where the scene gives none)",
    "d": "as b with origins grouped",
    "dL": "as d with fit shared_local",
}


def scene_variant(name: str, v: str) -> dict:
    d = scene_dict(name)
    org, fit, conv = VARIANTS[v]
    kin = d.setdefault("kinematics", {})
    if conv:
        kin["weights"] = dict(SMOOTH)
        if isinstance(org, dict):
            kin["origins"] = org
        d["quadrature"] = aligned_quadrature(d.get("quadrature", {}), name)
        d.setdefault("coupling", {})["error"] = "own"
    return d


def _prepare_scene(d: dict):
    from smem_core.scene import load_scene

    sc = load_scene(d)
    data = sc.data
    kin = data["kinematics"]
    model = sc.stage("geometry").load()
    prep = Prepared(model, weighting=sc.stage("kinematics.weights"), quadrature=sc.stage("quadrature"),
                    samples_rule=kin["samples"]["rule"], samples_extra=int(kin["samples"]["extra"]),
                    resolution=int(data["tessellation"]["resolution"]), weight_gradients=bool(kin["weight_gradients"]))
    return sc, prep


def discretisation(km):
    """The Discretisation of ``km``, made once per kinematic model (its sample operators and inside tests
    cost seconds on the teapot)."""
    from smem_core.dynamics.discretisation import Discretisation

    d = getattr(km, "_disc", None)
    if d is None:
        d = Discretisation.from_kinematic_model(km)
        object.__setattr__(km, "_disc", d)
    return d


def run_dynamics(sc, km, steps: int) -> dict:
    """A few steps of the scene's integrator on the kinematic model ``km``."""
    from smem_core.simulation import build_system

    t0 = time.perf_counter()
    system, _ = build_system(sc, disc=discretisation(km), cache=False)
    integ = sc.stage("integrator")
    integ.setup(system, int(sc.get("steps")))
    state = integ.initial_state(system)
    q0 = np.asarray(state.q, dtype=float).copy()
    t1 = time.perf_counter()
    energies = []

    def failed(_state, exc):
        return {"error": str(exc)[:200]} if isinstance(exc, SmemError) else None

    def after(done):
        q = np.asarray(done.state.q, dtype=float)
        v = np.asarray(done.state.v, dtype=float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            return "not finite"  # kept as the final state, and the run stops
        energies.append(system.energies(q.reshape(-1), v.reshape(-1)))
        return None

    end = run_steps(integ, system, state, steps, failed=failed, after=after)
    if isinstance(end.reason, dict):
        return {"finite": False, **end.reason, "steps": len(energies)}
    state, finite = end.state, end.reason is None
    t2 = time.perf_counter()
    q = np.asarray(state.q, dtype=float)
    du = np.linalg.norm(q - q0, axis=1)
    detF = np.linalg.det(system.disc.deformation_gradients(q)) if finite else np.array([np.nan])
    return {"finite": bool(finite), "steps": len(energies),
            "deformation_m": _rigid_residual(q0, q) if finite else None,
            "system_s": t1 - t0, "step_s": (t2 - t1) / max(1, len(energies)),
            "mean_disp_m": float(du.mean()), "max_disp_m": float(du.max()),
            "displacement_m": (q - q0).mean(axis=0).tolist(),
            "min_detF": float(np.nanmin(detF)), "energies": energies[-1] if energies else None}


def _rigid_residual(q0: np.ndarray, q: np.ndarray) -> float:
    """RMS distance of q from the best rigid motion of q0 (Kabsch): the deformation, without the swing."""
    a, b = q0 - q0.mean(axis=0), q - q.mean(axis=0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    Rm = U @ D @ Vt
    return float(np.sqrt(np.mean(np.sum((a @ Rm - b) ** 2, axis=1))))


def clamp_matrix(system, mode: str, kappa_held: float = 1e4) -> sp.csr_matrix:
    """Scalar (N, N) error matrix ``E_gamma`` of the own-polynomial error term with the Dirichlet penalty on
    the deformation map (``gamma_D = kappa_held E / l_p``, blended map vs the prescribed surface) applied to

    - ``"parts"``: the samples of the parts whose control points are all prescribed (the pipeline's rule,
      :func:`smem_core.kinematics.coupling.held_parts`);
    - ``"samples"`` (proposed): every sample whose position ``J_s q`` depends on prescribed control points
      only (its row of J has no free control point), on any part;
    - ``"touched"``: every sample whose position depends on a prescribed control point at all.

    The other samples get the own-polynomial term with ``gamma = kappa E / l`` (``system.gamma``)."""
    from smem_core.kinematics.coupling import part_diagonals

    dm = system.disc
    J = sp.csr_matrix(dm.J)
    pres = np.zeros(dm.n_control_points, dtype=bool)
    pres[system.fixed] = True
    a, spart = dm.sample_areas, dm.sample_parts
    nfree = np.add.reduceat(np.r_[(~pres[J.indices]).astype(np.int64), 0], J.indptr[:-1]) * (np.diff(J.indptr) > 0)
    ntouch = np.add.reduceat(np.r_[pres[J.indices].astype(np.int64), 0], J.indptr[:-1]) * (np.diff(J.indptr) > 0)
    if mode == "parts":
        off = dm.part_offsets
        held_p = np.array([bool(pres[off[p]:off[p + 1]].all()) for p in range(off.size - 1)])
        held = held_p[spart]
    elif mode == "samples":
        held = nfree == 0
    elif mode == "touched":
        held = ntouch > 0
    else:
        raise ValueError(mode)
    E_part = system.gamma * system.length / max(system.kappa, 1e-300)
    gH = kappa_held * E_part / part_diagonals(dm.q0, dm.part_offsets)
    D_own = sp.csr_matrix(dm.So - J)
    D_bl = sp.csr_matrix(dm.Sq - J)
    g_own = np.where(held, 0.0, system.gamma[spart]) * a
    g_held = np.where(held, gH[spart], 0.0) * a
    return sp.csr_matrix(D_own.T @ sp.diags(g_own) @ D_own + D_bl.T @ sp.diags(g_held) @ D_bl)


def static_response(d: dict, km, *, clamp: str | None = None, kappa: float | None = None) -> dict:
    """The scene's loads and pins solved statically (small strain: its materials made ``linear`` with the same
    E, nu, rho; one load step of ``quasi_static``): the mean and largest control-point displacement and the
    deformation (RMS distance from the best rigid motion): a stiffness measure to compare the variants by.
    ``clamp``: replace the error term by :func:`clamp_matrix` of that mode; ``kappa``: the error coefficient."""
    from smem_core.dynamics import QuadraticTerm
    from smem_core.scene import load_scene
    from smem_core.simulation import build_system

    s = json.loads(json.dumps(d))
    s["materials"] = [{"type": "linear", **{k: m[k] for k in ("youngs_modulus", "poisson_ratio", "density", "parts")
                                             if k in m}} for m in s["materials"]]
    s["integrator"] = {"type": "quasi_static", "tolerance": 1e-7}  # linear: one Newton step; rounding stalls at ~1e-9
    s["steps"], s["steps_per_frame"] = 1, 1
    s.pop("output", None)
    if kappa is not None:
        s.setdefault("coupling", {})["kappa"] = float(kappa)
    sc = load_scene(s)
    t0 = time.perf_counter()
    try:
        system, _ = build_system(sc, disc=discretisation(km), cache=False)
        if clamp is not None:
            Eg = clamp_matrix(system, clamp)
            system.E_gamma, system.coupling = Eg, QuadraticTerm(2.0 * Eg)
            system._cache.clear()
        integ = sc.stage("integrator")
        integ.setup(system, 1)
        st0 = integ.initial_state(system)
        st = run_steps(integ, system, st0, st0.step + 1).state
    except SmemError as exc:
        return {"error": str(exc)[:200]}
    q0, q = np.asarray(st0.q, dtype=float), np.asarray(st.q, dtype=float)
    du = np.linalg.norm(q - q0, axis=1)
    out = {"mean_disp_m": float(du.mean()), "max_disp_m": float(du.max()), "deformation_m": _rigid_residual(q0, q),
           "energies": system.energies(q.reshape(-1), np.zeros(q.size)), "seconds": time.perf_counter() - t0}
    names = list(system.disc.part_names)
    if "end_xmax" in names:  # the slab cantilever: tip = -u_y, mean over the free end cap's control points
        off = system.disc.part_offsets
        e = names.index("end_xmax")
        out["tip_m"] = float(-(q - q0)[off[e]:off[e + 1], 1].mean())
    return out


def kappa_sweep(d: dict, km, clamps=(None, "samples"), kappas=(0.01, 1.0, 100.0)) -> dict:
    """Static mean displacement for each clamp rule and kappa, and its spread max/min over kappa."""
    out = {}
    for c in clamps:
        vals = [static_response(d, km, clamp=c, kappa=k).get("mean_disp_m", float("nan")) for k in kappas]
        out[c or "pipeline"] = {"kappas": list(kappas), "mean_disp_m": vals,
                                "spread": float(max(vals) / min(vals)) if min(vals) > 0 else float("nan")}
    return out


#: scenes whose loads are prescribed motions only (a static solve says nothing)
NO_STATIC = ("twist",)


#: preprocessing shared by the variants (and scenes) with the same model, quadrature and weights
_PREPARED: dict = {}


def _prepared(d: dict):
    key = json.dumps([d["geometry"], d.get("quadrature"), d["kinematics"].get("weights"),
                      d["kinematics"].get("samples"), d.get("tessellation")], sort_keys=True)
    if key not in _PREPARED:
        t0 = time.perf_counter()
        _PREPARED[key] = _prepare_scene(d)
        _PREPARED[key][1].seconds = time.perf_counter() - t0
    return _PREPARED[key][1]


def scene_kinematic_model(d: dict, v: str):
    """The kinematic model of scene dict ``d`` (made by :func:`scene_variant`) for variant ``v``."""
    from smem_core.scene import load_scene

    sc = load_scene(d)
    fit = VARIANTS[v][1] or sc.data["kinematics"].get("fit", "per_part")
    return _prepared(d).kinematic_model(sc.stage("kinematics.origins"), fit, int(sc.data["kinematics"]["order"]))


def _same_kinematics(done: dict, v: str, km) -> str | None:
    """An earlier convergent variant in ``done`` with the same fit, origins and Pi as ``km`` (variant ``v``):
    its mechanics are those of ``km`` (the same scene settings, quadrature and weights)."""
    if not VARIANTS[v][2]:
        return None
    for u, row in done.items():
        if "_km" not in row or not VARIANTS[u][2] or VARIANTS[u][1] != VARIANTS[v][1]:
            continue
        po, Pi = row["_km"]
        if (np.array_equal(po, km.fit.part_origin) and Pi.shape == km.Pi.shape
                and abs(Pi - km.Pi).max() <= 1e-9 * abs(Pi).max()):
            return u
    return None


def study_scene(name: str, variants=tuple(VARIANTS), steps: int = 5) -> dict:
    from smem_core.scene import load_scene

    out = {}
    for v in variants:
        d = scene_variant(name, v)
        row = {"variant": v}
        t_row = time.perf_counter()
        sc = load_scene(d)
        try:
            prep = _prepared(d)
            km = scene_kinematic_model(d, v)
        except SmemError as exc:
            out[v] = {**row, "error": str(exc)[:300]}
            print(f"  {name} {v}: {str(exc)[:100]}", flush=True)
            continue
        row.update({
            "origins": int(km.fit.n_origins), "parts": len(km.model.parts), "dofs": int(km.n_dofs),
            "quadrature_points": int(len(km.quadrature_points)),
            "build_s": prep.seconds + km.timings["origins"] + km.timings["fit_operators"],
            "timings": {k: round(float(t), 3) for k, t in km.timings.items()},
            "parts_per_point": float(km.weights.report().get("parts_per_point_mean", float("nan"))),
            "volume": float(km.quadrature_volumes.sum()),
            "origin_sizes": sorted(np.bincount(km.fit.part_origin).tolist(), reverse=True),
            "fit": {k: km.report["fit"].get(k) for k in ("worst_rank_ratio", "dropped_directions",
                                                          "origins_with_dropped_directions") if k in km.report["fit"]},
            "motion": motion_errors(km),
        })
        same = _same_kinematics(out, v, km)
        if same is not None:
            row["same_as"] = same  # the same origins, fit and Pi as an earlier variant: the same mechanics
            for k in ("dynamics", "static"):
                if k in out[same]:
                    row[k] = out[same][k]
        elif sc.get("integrator") is not None:
            row["dynamics"] = run_dynamics(sc, km, steps)
            if name not in NO_STATIC:
                row["static"] = static_response(d, km)
        row["_km"] = (km.fit.part_origin, km.Pi)
        row["study_s"] = time.perf_counter() - t_row
        out[v] = row
        dyn = row.get("dynamics", {})
        print(f"  {name} {v}: {row['origins']} origins, {row['quadrature_points']} points, {row['build_s']:.1f} s, "
              f"exact={row['motion']['exact']} (x {row['motion']['rigid']['x']:.1e}), finite={dyn.get('finite')}, "
              f"mean disp {dyn.get('mean_disp_m', float('nan')):.3e} m, "
              f"deformation {dyn.get('deformation_m') or float('nan'):.3e} m, "
              f"static mean {row.get('static', {}).get('mean_disp_m', float('nan')):.3e} m [{row['study_s']:.0f} s]",
              flush=True)
    for row in out.values():
        row.pop("_km", None)
    return out


# ====================================================================== the cantilever, straight and turned
def turned_beam(slabs: int, angle_deg: float) -> tuple[Model, np.ndarray]:
    """The slab beam of docs/convergence.md turned by ``angle_deg`` about z (about the clamped end's
    centre); returns the model and the rotation R (X = R X')."""
    from smem_plugins.geometry.generators import slab_beam
    from smem_plugins.geometry.nurbs import NurbsSurface

    beam = slab_beam(1.0, 0.1, 0.1, int(slabs), 2)
    a = math.radians(angle_deg)
    R = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    if angle_deg == 0:
        return beam, R
    parts = [NurbsSurface(p.degrees, p.knots, p.grid @ R.T, p.weights, p.name) for p in beam.parts]
    return Model(parts=parts, source=f"slab beam turned {angle_deg} deg"), R


class BeamFrameClamp(Pin):
    """The built-in ``pin`` condition (its rest-position motion and :class:`Prescription`) holding the control
    points whose beam-frame coordinate ``x' = (R^T X)_x`` is at most ``tol`` [m]: the clamped end plane of a
    turned beam, which a box region (axis-aligned) cannot select alone."""

    type = "beam_frame_clamp"
    params: dict = {}

    def __init__(self, R: np.ndarray, tol: float = 1e-9):
        super().__init__()
        self.R, self.tol = np.asarray(R, dtype=float), float(tol)

    def select(self, disc, where: str) -> np.ndarray:
        X = (np.asarray(disc.q0, dtype=float) + np.asarray(disc.origin, dtype=float)) * disc.unit  # scene coordinates [m]
        idx = np.flatnonzero(X @ self.R[:, 0] <= self.tol)
        if idx.size == 0:
            raise SmemError(f"{where}: no control point has x' <= {self.tol} m in the beam frame")
        return idx


def _cantilever_stages(axis: int, g: float, E: float, nu: float, rho: float):
    """``(materials, loads, integrator)`` stages of a minimal loaded scene: linear material, gravity ``-g``
    along ``axis``, one quasi-static load step (its own pin is not used)."""
    from smem_core.scene import load_scene

    acc = [0.0, 0.0, 0.0]
    acc[axis] = -float(g)
    sc = load_scene({
        "geometry": {"type": "slab_beam", "slabs": 1, "degree": 2},
        "materials": [{"type": "linear", "youngs_modulus": float(E), "poisson_ratio": float(nu), "density": float(rho)}],
        "loads": [{"type": "gravity", "acceleration": acc}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-6, -1, -1], [1e-6, 1, 1]]}}],
        "integrator": {"type": "quasi_static"},
        "steps": 1,
    })
    return sc.stages("materials"), sc.stages("loads"), sc.stage("integrator")


def static_tip(km, R: np.ndarray, *, E=1e8, nu=0.3, rho=1000.0, g=9.8, kappa=1.0, kappa_held=1e4,
               axis: int = 2) -> dict:
    """Small-strain static solve of the cantilever (beam frame X' = R^T X: clamped where x' = 0, gravity
    along -``axis``, default z; R turns about z, so the beam frame's z is the model's) through the public path:
    the :class:`~smem_core.dynamics.system.MechanicalSystem` of ``km`` with the linear material and the
    own-polynomial error term (``error="own"``: Dirichlet penalty ``kappa_held`` on the parts whose control
    points are all held), solved by one ``quasi_static`` load step. Returns the tip deflection -u_z as the mean
    over the free end cap's control points and as the deformation map at the end's centre."""
    from smem_core.dynamics.system import MechanicalSystem

    t0 = time.perf_counter()
    materials, loads, integ = _cantilever_stages(axis, g, E, nu, rho)
    system = MechanicalSystem.build(discretisation(km), materials, loads, [BeamFrameClamp(R)], kappa=kappa,
                                    error="own", kappa_held=kappa_held)
    integ.setup(system, 1)
    state = integ.step(system, integ.initial_state(system))
    U = np.asarray(state.q, dtype=float).reshape(-1, 3) - km.q0
    off = km.model.offsets()
    names = [p.name for p in km.model.parts]
    e = names.index("end_xmax")
    cap = U[off[e]:off[e + 1]]
    centre = (R @ np.array([1.0, 0.0, 0.0]))[None, :]
    uc = km.deform(km.q0 + U, centre)[0] - centre[0]
    tip_cp, tip_field = float(-cap[:, axis].mean()), float(-uc[axis])
    return {"tip_cp": tip_cp, "tip_field": tip_field, "solve_s": time.perf_counter() - t0,
            "error_cp": tip_cp / REF_TIP - 1.0, "error_field": tip_field / REF_TIP - 1.0,
            "fixed_control_points": int(system.fixed.size)}


#: candidate -> (origins, fit)
CANDIDATES = {
    "box_cells+shared (convergent)": ({"type": "box_cells"}, "shared"),
    "box_cells+shared_local (convergent scene now)": ({"type": "box_cells"}, "shared_local"),
    "grouped+shared": ({"type": "grouped"}, "shared"),
    "grouped+shared_local": ({"type": "grouped"}, "shared_local"),
    "flow+shared": ({"type": "flow"}, "shared"),
    "flow+shared_local": ({"type": "flow"}, "shared_local"),
    "per_part+shared": ({"type": "per_part"}, "shared"),
    "per_component+shared": ({"type": "per_component"}, "shared"),
    "box_cells+per_part fit": ({"type": "box_cells"}, "per_part"),
}
#: the candidates run on the turned beam (per_component is the one-origin row there too, as is box_cells)
TURNED = ("box_cells+shared (convergent)", "box_cells+shared_local (convergent scene now)",
          "grouped+shared", "grouped+shared_local", "flow+shared")
#: quadrature of the cantilever study: scenes/cantilever_convergent.json's (raycast_aligned, its defaults)
CANTILEVER_QUADRATURE = {"type": "raycast_aligned"}


def study_cantilever(slabs=(4, 8, 16), angles=(0.0, 30.0)) -> list[dict]:
    rows = []
    for angle in angles:
        candidates = tuple(CANDIDATES) if angle == 0 else TURNED
        for n in slabs:
            model, R = turned_beam(n, angle)
            t0 = time.perf_counter()
            prep = Prepared(model, weighting=SMOOTH, quadrature=CANTILEVER_QUADRATURE)
            prep_s = time.perf_counter() - t0
            print(f"  N={n} {angle:g} deg: {len(prep.quad.points)} points, prepared in {prep_s:.1f} s "
                  f"{ {k: round(v, 1) for k, v in prep.timings.items()} }", flush=True)
            for name in candidates:
                org, fit = CANDIDATES[name]
                row = {"candidate": name, "slabs": n, "parts": 4 * n + 2, "angle_deg": angle,
                       "quadrature_points": int(len(prep.quad.points)), "volume": float(prep.quad.volumes.sum()),
                       "prepare_s": prep_s}
                try:
                    km = prep.kinematic_model(org, fit)
                except SmemError as exc:
                    row["error"] = str(exc)[:200]
                    rows.append(row)
                    print(f"  N={n} {angle:g} deg {name}: {row['error'][:90]}", flush=True)
                    continue
                row.update({"origins": int(km.fit.n_origins), "dofs": int(km.n_dofs),
                            "fit_s": km.timings["origins"] + km.timings["fit_operators"],
                            "dropped_directions": km.report["fit"].get("dropped_directions"),
                            "motion_exact": motion_errors(km)["exact"]})
                row.update(static_tip(km, R))
                rows.append(row)
                print(f"  N={n} {angle:g} deg {name}: {row['origins']} origins, tip {1e3 * row['tip_cp']:.3f} mm "
                      f"({100 * row['error_cp']:+.2f} %), field {100 * row['error_field']:+.2f} %, "
                      f"exact={row['motion_exact']}", flush=True)
    return rows


# ====================================================================== shared fit per part vs the paper's fit
def per_part_equivalence(seed: int = RNG_SEED) -> list[dict]:
    """Is the shared fit with one origin per part the paper's per-part fit? On single curved parts (a sphere,
    a torus: their samples determine an affine fit) both reproduce affine maps; for a random (non-affine)
    motion of the control points, the largest difference of the two deformation maps at the quadrature
    points relative to the largest displacement. (Planar parts: neither can be fitted alone.)"""
    from smem_plugins.geometry import generators

    rng = np.random.default_rng(seed)
    out = []
    for name, model in (("sphere", generators.sphere(0.8, (0.2, -0.1, 0.3))), ("torus", generators.torus(1.0, 0.3))):
        prep = Prepared(model, weighting=SMOOTH, quadrature={"type": "raycast", "grid": [10, 10]})
        kp = prep.kinematic_model({"type": "per_part"}, "per_part")
        ks = prep.kinematic_model({"type": "per_part"}, "shared")
        du = 0.01 * model_size(model) * rng.normal(size=kp.q0.shape)
        q = kp.q0 + du
        diff = np.abs(kp.deform(q) - ks.deform(q)).max() / np.abs(kp.deform(q) - kp.quadrature_points).max()
        out.append({"model": name, "dropped_directions": ks.report["fit"]["dropped_directions"],
                    "paper_exact": motion_errors(kp)["exact"], "shared_exact": motion_errors(ks)["exact"],
                    "random_motion_difference": float(diff)})
        print(f"  per-part fits on the {name}: {out[-1]}", flush=True)
    return out


def model_size(model) -> float:
    boxes = np.stack([p.bounding_box() for p in model.parts])
    return float(np.linalg.norm(boxes[:, 1].max(axis=0) - boxes[:, 0].min(axis=0)))


# ====================================================================== report
#: scenes and variants whose static answer is swept over kappa (the teapot is left out for time)
SWEEP = {"mug": ("a", "b", "d"), "nested": ("a", "d"), "cross": ("a", "d"), "teapot_hang": ("d",)}


def _pct(x):
    return "" if x is None or not np.isfinite(x) else f"{100 * x:+.2f} %"


def _sci(x, unit=""):
    return "" if x is None or not np.isfinite(x) else f"{x:.3g}{unit}"


def markdown(res: dict) -> str:
    L = ["# Generality of the convergent formulation (benchmarks/convergence/generality.py)", "",
         f"Machine: {res['machine']}; run time {res['seconds']:.0f} s. Variants:", ""]
    for v, t in VARIANT_TEXT.items():
        L.append(f"- **{v}**: {t}")
    L += ["", "Fits and origins are the library's: `kinematics.fit` shared / shared_local "
          "(smem_core/kinematics/shared_fit.py) and origins `grouped` (plugins/origins/grouped.py). The shared fits "
          "include two fixes found by this study: monomial columns that vanish on the samples are zeroed instead of "
          "being scaled up from rounding noise (a planar part alone is refused), and undetermined directions are "
          "dropped from the quadratic coefficients only, so affine maps stay exact (before, box_cells + shared went "
          "non-finite on the nested scene). (= x): the same origins, fit and Pi as variant x, so its mechanics are "
          "copied.", ""]
    if "scenes" in res:
        L += ["## Scenes", "",
              "exact: rigid and affine maps of q0 reproduced at the quadrature points and at other interior points "
              "(x to 1e-9 of the model size, F to 1e-7); rigid x error relative to the model size. dyn: the scene's "
              "integrator, mean control-point displacement after the steps and the deformation (RMS distance from "
              "the best rigid motion), relative to (a). static: linear material, one quasi-static load step, "
              "kappa = 1: mean displacement relative to (a).", "",
              "| scene | variant | origins (largest) | DOFs | points | preprocess s | exact | rigid x err | dyn finite | dyn mean disp | dyn deformation | static mean disp | static vs a |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, rows in res["scenes"].items():
            a = rows.get("a", {})
            for v, r in rows.items():
                if "error" in r:
                    L.append(f"| {name} | {v} | error: {r['error'][:80]} | | | | | | | | | | |")
                    continue
                dy, st = r.get("dynamics", {}), r.get("static", {})
                ady, ast = a.get("dynamics", {}), a.get("static", {})
                rel = lambda x, y: "" if not x or not y else f"{x / y:.3f}"  # noqa: E731
                L.append(f"| {name} | {v}{' (= ' + r['same_as'] + ')' if r.get('same_as') else ''} | {r['origins']} ({r['origin_sizes'][0]}) | {r['dofs']} | {r['quadrature_points']} | "
                         f"{r['build_s']:.1f} | {'yes' if r['motion']['exact'] else '**no**'} | {r['motion']['rigid']['x']:.1e} | "
                         f"{dy.get('finite', '')} | {_sci(dy.get('mean_disp_m'), ' m')} ({rel(dy.get('mean_disp_m'), ady.get('mean_disp_m'))}) | "
                         f"{_sci(dy.get('deformation_m'), ' m')} ({rel(dy.get('deformation_m'), ady.get('deformation_m'))}) | "
                         f"{_sci(st.get('mean_disp_m'), ' m')} | {rel(st.get('mean_disp_m'), ast.get('mean_disp_m'))} |")
        L.append("")
        tips = [(v, r["static"]["tip_m"]) for v, r in res["scenes"].get("cantilever", {}).items() if "tip_m" in r.get("static", {})]
        if tips:
            L += ["Static tip of the cantilever scene (8 slabs; reference 14.722 mm): " +
                  ", ".join(f"{v} {1e3 * t:.3f} mm ({_pct(t / REF_TIP - 1)})" for v, t in tips), ""]
        if res.get("sweeps"):
            L += ["### Error coefficient kappa, static (mean displacement at kappa = 0.01 / 1 / 100)", "",
                  "pipeline: the variant's own error term (a: the scene's, the paper's blended map except on the "
                  "cantilever; b-d: own polynomial, Dirichlet penalty on the parts whose control points are all "
                  "pinned); samples: own polynomial, the penalty on every sample whose position depends on pinned "
                  "control points only (equal to pipeline where no sample is fully pinned: the mug's handle, the "
                  "cross's centre line and the teapot's knob pin only some control points of each part).", "",
                  "| scene | variant | error term | kappa 0.01 | 1 | 100 | spread max/min |", "|---|---|---|---|---|---|---|"]
            for name, rows in res["sweeps"].items():
                for v, sw in rows.items():
                    for c, r in sw.items():
                        m = r["mean_disp_m"]
                        L.append(f"| {name} | {v} | {c} | {m[0]:.3g} | {m[1]:.3g} | {m[2]:.3g} | {r['spread']:.4g} |")
            L.append("")
    if "cantilever" in res:
        L += ["## Slab cantilever: static tip error vs the 3-D reference 14.722 mm", "",
              "Mean over the free end cap's control points (the deformation map at the end's centre agrees to 0.2 %). "
              "Quadrature raycast_aligned with its defaults (8 x 8 cells, 2 x 2 rays per cell, 4 points per piece); weights raycast_smooth "
              "cutoff 1.0, threshold 0; error term own polynomial + Dirichlet penalty on the clamped cap. Turned: the "
              "same beam turned by 30 degrees about z (gravity -z, clamp at x' = 0).", ""]
        rows = res["cantilever"]
        slabs = sorted({r["slabs"] for r in rows})
        for angle in sorted({r["angle_deg"] for r in rows}):
            L += [f"### {'straight' if angle == 0 else f'turned {angle:g} deg'}", "",
                  "| candidate | " + " | ".join(f"N={n}: origins, tip error" for n in slabs) + " | affine exact |",
                  "|---|" + "---|" * len(slabs) + "---|"]
            for name in dict.fromkeys(r["candidate"] for r in rows if r["angle_deg"] == angle):
                cells, exact = [], set()
                for n in slabs:
                    r = next((r for r in rows if r["candidate"] == name and r["slabs"] == n and r["angle_deg"] == angle), None)
                    if r is None:
                        cells.append("")
                    elif "error" in r:
                        cells.append("fails: affine fit not determined" if "affine" in r["error"] else "fails")
                    else:
                        cells.append(f"{r['origins']}, {_pct(r['error_cp'])}")
                        exact.add(r["motion_exact"])
                L.append(f"| {name} | " + " | ".join(cells) + f" | {', '.join('yes' if e else '**no**' for e in sorted(exact, reverse=True))} |")
            pts = {n: next(r["quadrature_points"] for r in rows if r["slabs"] == n and r["angle_deg"] == angle) for n in slabs}
            L += ["", "quadrature points: " + ", ".join(f"N={n}: {p}" for n, p in pts.items()), ""]
    if res.get("per_part"):
        L += ["## Shared fit with one origin per part vs the paper's per-part fit", "",
              "Single curved parts (their samples determine an affine fit). Difference of the two deformation maps "
              "for a random control-point motion, relative to the largest displacement.", "",
              "| model | dropped quadratic directions (shared) | paper fit exact | shared fit exact | difference |",
              "|---|---|---|---|---|"]
        for r in res["per_part"]:
            L.append(f"| {r['model']} | {r['dropped_directions']} | {r['paper_exact']} | {r['shared_exact']} | "
                     f"{r['random_motion_difference']:.3g} |")
        L.append("")
    return "\n".join(L) + "\n"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=("scenes", "cantilever"), default=None)
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scene names")
    ap.add_argument("--steps", type=int, default=5, help="integrator steps per scene (teapot_hang: at most 2)")
    ap.add_argument("--slabs", default="4,8,16")
    ap.add_argument("--no-sweep", action="store_true", help="skip the kappa sweeps")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)

    from smem_core.linalg import blas_threads
    from smem_core.runtime import ensure_taichi

    ensure_taichi("cpu")
    t0 = time.perf_counter()
    res: dict = {"machine": f"{platform.processor() or platform.machine()}, {platform.python_version()}"}
    with blas_threads(1):
        if args.only in (None, "scenes"):
            res["scenes"], res["sweeps"] = {}, {}
            for name in args.scenes.split(","):
                print(f"scene {name}", flush=True)
                steps = min(args.steps, 2) if name.startswith("teapot") else args.steps
                res["scenes"][name] = study_scene(name, steps=steps)
                if not args.no_sweep and SWEEP.get(name):
                    res["sweeps"][name] = {}
                    for v in SWEEP[name]:
                        d = scene_variant(name, v)
                        km = scene_kinematic_model(d, v)
                        res["sweeps"][name][v] = kappa_sweep(d, km)
                        print(f"  {name} {v} kappa sweep: " + ", ".join(f"{c} spread {r['spread']:.4g}"
                                                                     for c, r in res["sweeps"][name][v].items()), flush=True)
        if args.only in (None, "cantilever"):
            print("cantilever", flush=True)
            res["cantilever"] = study_cantilever(slabs=tuple(int(s) for s in args.slabs.split(",")))
            res["per_part"] = per_part_equivalence()
    res["seconds"] = time.perf_counter() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(res, indent=1,
                                                 default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
    (out / "results.md").write_text(markdown(res))
    print(f"wrote {out / 'results.json'} and results.md in {res['seconds']:.0f} s")
    return res


if __name__ == "__main__":
    main()
