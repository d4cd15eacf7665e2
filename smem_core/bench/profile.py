"""Where a time step spends its time, by stage, and what the skips save (measured with and without).

Usage::

    python -m smem_core.bench.profile --out benchmarks/results/profile [--steps 5] [scenes/*.json]

For every scene (default: ``scenes/*.json``):

1. **Stage profile.** The scene runs through :func:`smem_core.simulation.simulate`
   (a warm-up run of one step first, so taichi's kernels are compiled) for
   ``steps`` steps with a frame every step, with a :class:`~smem_core.timing.Recorder`
   installed for the run: it times the stages the core marks with
   :func:`smem_core.timing.stage` (the profiler is a client: it patches nothing).
   Times are *exclusive*: a marked call inside another is subtracted from the
   outer one, so the stages of a step add up to the step's time; what no mark
   covers is ``integrator_other`` (the integrator's own array work). Inclusive
   times (a stage with what it calls) are kept too. Stages inside a step:

   - ``kinematics``: deformation gradients ``F = G Pi q`` (and ``dF`` of Hessian products)
   - ``material``: the taichi kernels for psi, P, dP/dF
   - ``gradient_assembly``: ``G^T P`` products and the potential's gradient
   - ``coupling``: the error term's value and gradient (``gamma eps``)
   - ``loads``: the external force vector
   - ``inertia``: products with the mass matrix
   - ``energy_values``: the potential's value (Newton's line search)
   - ``hessian_assembly``: stiffness assembly (stencil groups or sparse), PSD projection, ``a M + b K``
   - ``hessian_products``: matrix-free products with ``a M + b K`` (conjugate gradients, lifting of
     prescribed motions)
   - ``factorisation``: :func:`smem_core.linalg.factorize`, and the equality check that decides
     whether a kept factorisation can be reused
   - ``solve``: triangular solves with a factorisation, conjugate gradients' own work
   - ``constraints``: positions of the prescribed control points
   - ``lifting``: the product ``(M + dt^2 K) u`` that moves a prescribed motion to the right-hand side

   Per frame (outside the steps): ``writer:<type>`` (each writer's ``write_frame``,
   ``open`` and ``close``), ``checkpoint`` (the frame's state file and manifest),
   ``energy_report`` (the energies a run records per frame). Setup:
   ``preprocess`` (the cache lookup or the preprocessing) and ``system_build``.

   The step time that :func:`simulate` itself measures (``summary.json``'s
   ``step_times_s``) is reported next to the stages' sum.

2. **Skip report.** For each scene, each skip of docs/design.md section 14
   is measured by running with and without it, in the same process:

   - ``preprocessing_cache``: the preprocessing with an empty cache folder, then again (served
     from the cache);
   - ``closed_form_weights``: the weights' normalisation with the closed form vs the QP
     (``raycast_qp``, the same parameters; the normalisation timed by its stage mark
     ``weights_normalisation``), the cache disabled;
   - ``constant_factorisation`` (linear materials): linearly implicit Euler as shipped (factor
     once) vs the factorisation dropped before every step, vs the stiffness too;
   - ``lagged_factorisation`` (other materials): the lagged solver (CG preconditioned with a kept
     factorisation) vs ``solver: direct`` (factor every step);
   - ``material_evaluation_reuse``: the per-``q`` cache of psi/P/dP/dF vs the cache cleared
     before every evaluation (kernel launches and step time);
   - ``error_term``: the coupling stage's time per step with the scene's ``kappa`` and with
     ``kappa = kappa_mass = 0`` (whether a vanishing error term is skipped);
   - ``gravity``: the loads stage with and without gravity;
   - ``constraints``: the prescribed motions' stage, and the lifting product that a moving
     prescription needs and a pin skips.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import cProfile
import glob
import io
import json
import os
import pstats
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable

from ..timing import Recorder, recording, stage

STEP_STAGES = ("kinematics", "material", "gradient_assembly", "coupling", "loads", "inertia", "energy_values",
               "hessian_assembly", "hessian_products", "factorisation", "solve", "constraints", "lifting",
               "integrator_other")


# ---------------------------------------------------------------------- the recorder
class StepRecorder(Recorder):
    """A :class:`~smem_core.timing.Recorder` whose marks outside the steps and the setup count as
    ``"frame"``, and which keeps every step's profiled time and the step context's cumulative
    exclusive times after each step (per-step stage times by difference)."""

    def __init__(self):
        super().__init__(outside="frame", on_context_end=self._context_ended)
        self.step_totals: list[float] = []
        self.step_snapshots: list[dict[str, float]] = []

    def _context_ended(self, context: str, seconds: float) -> None:
        if context == "step":
            self.step_totals.append(seconds)
            self.step_snapshots.append({n: t for (c, n), t in self.self_time.items() if c == "step"})


def _timer_overhead(n: int = 20000) -> float:
    """Seconds one marked call adds while a recorder is installed (measured on an empty function)."""

    def f():
        return None

    g = stage("x")(f)
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    base = time.perf_counter() - t0
    with recording(Recorder()):
        t0 = time.perf_counter()
        for _ in range(n):
            g()
        marked = time.perf_counter() - t0
    return max((marked - base) / n, 0.0)


# ---------------------------------------------------------------------- helpers
@contextlib.contextmanager
def cache_folder(path: str | Path | None):
    """Point ``$SMEM_CACHE_DIR`` at ``path`` for the block (None: leave it)."""
    if path is None:
        yield
        return
    old = os.environ.get("SMEM_CACHE_DIR")
    os.environ["SMEM_CACHE_DIR"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("SMEM_CACHE_DIR", None)
        else:
            os.environ["SMEM_CACHE_DIR"] = old


def _scene_dict(path_or_dict) -> tuple[dict, Path]:
    if isinstance(path_or_dict, dict):
        return copy.deepcopy(path_or_dict), Path.cwd()
    p = Path(path_or_dict).resolve()
    return json.loads(p.read_text()), p.parent


def _load(scene: dict, folder: Path):
    from ..scene import load_scene

    with contextlib.chdir(folder):
        return load_scene(scene)


def _median(xs):
    import numpy as np

    return float(np.median(xs)) if len(xs) else None


def _timed_steps(sc, steps: int, *, integrator: dict | None = None, before_step: Callable | None = None,
                 system=None) -> dict:
    """Build the system (from the cache) and time ``steps`` steps of the scene's integrator
    (or ``integrator``, a replacement config); ``before_step(system, integ)`` runs untimed before each."""
    from ..dynamics.time_loop import run_steps
    from ..linalg import blas_threads
    from ..simulation import build_system

    with blas_threads(1):
        if system is None:
            system, _ = build_system(sc)
        if integrator:
            from ..scene import load_scene

            d = copy.deepcopy(sc.data)
            d["integrator"] = {**d["integrator"], **integrator}
            sc = load_scene(d)
        integ = sc.stage("integrator")
        integ.setup(system, steps)
        times: list[float] = []

        def untimed(_state):
            before_step(system, integ)

        state = run_steps(integ, system, integ.initial_state(system), steps, before=untimed if before_step else None,
                          times=times).state
    info = integ.info(system)
    return {"step_s": times, "median_s": _median(times[1:] if len(times) > 2 else times),
            "first_s": times[0] if times else None,
            "info": {k: v for k, v in info.items() if not isinstance(v, (list, dict))}, "state": state,
            "system": system}


# ---------------------------------------------------------------------- stage profile
def profile_scene(scene, steps: int = 5, *, warmup: bool = True, keep: str | Path | None = None,
                  with_cprofile: bool = False) -> dict:
    """Profile a few steps of one scene (see the module docs); returns the scene's profile record."""
    from ..simulation import simulate

    data, folder = _scene_dict(scene)
    name = data.get("name") or (Path(scene).stem if not isinstance(scene, dict) else "scene")
    rec: dict[str, Any] = {"scene": name, "source": str(scene) if not isinstance(scene, dict) else "<dict>"}
    if data.get("integrator") is None:
        rec["note"] = "no integrator: preprocessing only"
        return rec
    data["steps"] = int(steps)
    data["steps_per_frame"] = 1
    sc = _load(data, folder)
    with tempfile.TemporaryDirectory(prefix="smem-profile-") as tmp:
        if warmup:
            w = copy.deepcopy(data)
            w["steps"] = 1
            simulate(_load(w, folder), Path(tmp) / "warmup", progress=False, log=None)
        prof = StepRecorder()
        out = Path(keep) if keep else Path(tmp) / "run"
        t0 = time.perf_counter()
        with recording(prof):
            res = simulate(sc, out, progress=False, log=None, overwrite=True)
        wall = time.perf_counter() - t0
        cprof_text = None
        if with_cprofile:
            pr = cProfile.Profile()
            pr.enable()
            simulate(sc, Path(tmp) / "cprofile", progress=False, log=None)
            pr.disable()
            buf = io.StringIO()
            pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(25)
            cprof_text = buf.getvalue()
    summary = res.summary
    measured = summary["step_times_s"]["all"]
    step_tab = prof.table("step")
    named = {k: v for k, v in step_tab.items() if k != "integrator_other"}
    n = max(len(measured), 1)
    stages = {}
    for k in [*[s for s in STEP_STAGES if s in step_tab], *[s for s in step_tab if s not in STEP_STAGES]]:
        v = step_tab[k]
        stages[k] = {"seconds_total": v["seconds"], "ms_per_step": 1e3 * v["seconds"] / n,
                     "inclusive_ms_per_step": 1e3 * v["inclusive_seconds"] / n, "calls_per_step": v["calls"] / n}
    total_profiled = sum(v["seconds"] for v in step_tab.values())
    for v in stages.values():
        v["fraction"] = v["seconds_total"] / total_profiled if total_profiled > 0 else None
    # the first step pays one-off work (the first assembly and factorisation); the others are the steady state
    snaps = prof.step_snapshots
    first = dict(snaps[0]) if snaps else {}
    later_n = len(snaps) - 1
    later = {k: (snaps[-1].get(k, 0.0) - first.get(k, 0.0)) for k in snaps[-1]} if later_n > 0 else {}
    later_total = sum(later.values())
    for k, v in stages.items():
        v["first_step_ms"] = 1e3 * first.get(k, 0.0)
        if later_n > 0:
            v["later_ms_per_step"] = 1e3 * later.get(k, 0.0) / later_n
            v["later_fraction"] = later.get(k, 0.0) / later_total if later_total > 0 else None
    frames = summary["frames"]
    frame_tab: dict[str, dict] = {}
    for k, v in prof.table("frame").items():
        # what the per-frame energy record calls (material, kinematics, ...) counts as energy_report
        key = k if (k.startswith("writer:") or k == "checkpoint") else "energy_report"
        agg = frame_tab.setdefault(key, {"seconds": 0.0, "calls": 0})
        agg["seconds"] += v["seconds"]
        agg["calls"] += v["calls"] if key == k else 0
    per_frame = {k: {"seconds_total": v["seconds"], "ms_per_frame": 1e3 * v["seconds"] / frames, "calls": v["calls"]}
                 for k, v in frame_tab.items()}
    setup_tab = {k: v["seconds"] for k, v in prof.table("setup").items()}
    calls_total = sum(c for (ctx, _), c in prof.calls.items() if ctx == "step")
    overhead = _timer_overhead()
    rec.update({
        "dofs": summary["dofs"], "free_dofs": summary["free_dofs"], "quadrature_points": summary["quadrature_points"],
        "parts": summary["parts"], "integrator": summary["integrator"]["type"],
        "integrator_info": {k: v for k, v in summary["integrator"]["info"].items() if not isinstance(v, (list, dict))},
        "materials": [m["type"] for m in summary["system"]["materials"]],
        "constant_stiffness": bool(res.system.elastic.has_constant_hessian),
        "steps": len(measured), "frames": frames,
        "step_measured_s": {"total": float(sum(measured)), "median": _median(measured), "all": measured},
        "step_profiled_s": {"total": float(sum(prof.step_totals)), "all": prof.step_totals},
        "first_step_s": float(sum(first.values())) if first else None,
        "later_steps_s": {"count": later_n, "mean": later_total / later_n if later_n > 0 else None},
        "stages_sum_s": float(total_profiled),
        "named_stages_sum_s": float(sum(v["seconds"] for v in named.values())),
        "stages": stages,
        "per_frame": per_frame,
        "setup_s": setup_tab,
        "timer_overhead": {"per_call_s": overhead, "calls_in_steps": calls_total,
                           "estimate_s": overhead * calls_total},
        "preprocessing": {"cached": summary["preprocessing"]["cached"],
                          "stages_s": summary["preprocessing"]["stages_s"]},
        "run_wall_s": wall,
    })
    if cprof_text is not None:
        rec["cprofile_top"] = cprof_text
    return rec


# ---------------------------------------------------------------------- skip report
@contextlib.contextmanager
def timed_normalisation(acc: dict):
    """Time the weighting schemes' normalisation (the closed form or the QP; the stage
    ``weights_normalisation`` with what it calls), summed into ``acc["s"]``."""
    rec = Recorder()
    try:
        with recording(rec):
            yield acc
    finally:
        acc["s"] = acc.get("s", 0.0) + sum(t for (_, name), t in rec.inclusive.items()
                                           if name == "weights_normalisation")


def _qp_weights(sc_data: dict) -> dict | None:
    w = copy.deepcopy((sc_data.get("kinematics") or {}).get("weights") or {"type": "raycast_linear"})
    if w.get("type", "raycast_linear") != "raycast_linear":
        return None
    w["type"] = "raycast_qp"
    return w


def skip_report(scene, steps: int = 10, *, qp: bool = True, qp_max_points: int = 20000) -> dict:
    """Measure, for one scene, what each skip saves (see the module docs)."""
    from ..simulation import preprocess

    data, folder = _scene_dict(scene)
    name = data.get("name") or (Path(scene).stem if not isinstance(scene, dict) else "scene")
    rec: dict[str, Any] = {"scene": name, "items": []}
    items = rec["items"]
    sc = _load(data, folder)

    # -- preprocessing cache: an empty cache folder (a miss), the same again (a hit), then once more
    # without the cache, so that the time compared is not the first one of this process (which
    # also compiles the preprocessing kernels)
    with tempfile.TemporaryDirectory(prefix="smem-cache-") as tmp, cache_folder(tmp):
        first = preprocess(sc)
        second = preprocess(sc)
    closed: dict = {}
    with timed_normalisation(closed):
        warm = preprocess(sc, cache=False)
    items.append({
        "item": "preprocessing_cache", "applies": True,
        "what": "a second preprocessing of the same scene (same geometry, kinematics, quadrature) served from the cache",
        "first_cached": first.cached, "second_cached": second.cached, "first_s": first.seconds,
        "without_s": warm.seconds, "with_s": second.seconds, "saved_s": warm.seconds - second.seconds,
        "preprocessing_stages_s": warm.disc.timings,
        "quadrature_points": warm.disc.n_points, "control_points": warm.disc.n_control_points,
    })
    disc = warm.disc

    # -- closed-form weights vs QP
    wq = _qp_weights(data)
    if wq is None:
        items.append({"item": "closed_form_weights", "applies": False,
                      "what": "the scene's weighting has no QP form (not raycast_linear)"})
    elif not qp or disc.n_points > qp_max_points:
        items.append({"item": "closed_form_weights", "applies": True, "measured": False,
                      "what": f"QP not run ({disc.n_points} points; limit {qp_max_points})",
                      "with_s": disc.timings.get("weights")})
    else:
        d2 = copy.deepcopy(data)
        d2.setdefault("kinematics", {})["weights"] = wq
        try:
            qpn: dict = {}
            with timed_normalisation(qpn):
                pq = preprocess(_load(d2, folder), cache=False)
            with_s, without_s = closed.get("s", 0.0), qpn.get("s", 0.0)
            items.append({"item": "closed_form_weights", "applies": True, "measured": True,
                          "what": "the weights' normalisation: closed form w = theta / sum theta vs the per-point QP "
                                  "(proxqp through qpsolvers); the whole weights stage for reference",
                          "with_s": with_s, "without_s": without_s, "saved_s": without_s - with_s,
                          "weights_stage_s": {"closed_form": disc.timings.get("weights"),
                                              "qp": pq.disc.timings.get("weights")},
                          "points": disc.n_points,
                          "qp_us_per_point": 1e6 * without_s / max(disc.n_points, 1),
                          "closed_form_us_per_point": 1e6 * with_s / max(disc.n_points, 1)})
        except Exception as exc:  # noqa: BLE001 - a missing QP backend is reported, not fatal
            items.append({"item": "closed_form_weights", "applies": True, "measured": False,
                          "what": f"QP weights failed: {type(exc).__name__}: {exc}"})

    if data.get("integrator") is None:
        for it in ("factorisation", "material_evaluation_reuse", "error_term", "gravity", "constraints"):
            items.append({"item": it, "applies": False, "what": "no integrator: preprocessing only"})
        return rec
    integ_type = data["integrator"]["type"]

    try:
        _dynamic_skips(sc, data, folder, steps, integ_type, items)
    except Exception as exc:  # noqa: BLE001 - recorded, the other scenes go on
        items.append({"item": "dynamic_skips", "applies": True, "measured": False,
                      "what": f"the step measurements failed: {type(exc).__name__}: {exc}"})
    return rec


def _dynamic_skips(sc, data: dict, folder: Path, steps: int, integ_type: str, items: list) -> None:  # noqa: C901
    """The skip measurements that step the scene (see :func:`skip_report`)."""
    # -- factorisation reuse
    base = _timed_steps(sc, steps)
    system = base["system"]
    constant = bool(system.elastic.has_constant_hessian)
    if integ_type == "linearly_implicit_euler" and constant:
        def drop_factor(system_, integ):
            integ.workspace(system_).data.pop("direct", None)

        def drop_all(system_, integ):
            integ.workspace(system_).data.pop("direct", None)
            for key in [k for k in system_._cache
                        if (isinstance(k, tuple) and k[0] == "K_free") or k == "linear_stiffness"]:
                del system_._cache[key]

        refac = _timed_steps(sc, steps, before_step=drop_factor)
        reasm = _timed_steps(sc, steps, before_step=drop_all)
        items.append({"item": "constant_factorisation", "applies": True,
                      "what": "linear material: M + dt^2 K factored once (as shipped) vs refactored every step, "
                              "vs re-assembled and refactored every step",
                      "with_s": base["median_s"], "without_s": refac["median_s"],
                      "without_reassembly_s": reasm["median_s"], "saved_s": refac["median_s"] - base["median_s"],
                      "saved_with_assembly_s": reasm["median_s"] - base["median_s"],
                      "factorizations": {"with": base["info"].get("factorizations"),
                                         "without": refac["info"].get("factorizations"),
                                         "without_reassembly": reasm["info"].get("factorizations")},
                      "per": "step"})
    elif integ_type == "linearly_implicit_euler":
        direct = _timed_steps(sc, steps, integrator={"solver": "direct"})
        items.append({"item": "lagged_factorisation", "applies": True,
                      "what": "non-linear material: lagged solver (CG preconditioned with a kept factorisation) "
                              "vs solver: direct (assemble and factor every step)",
                      "with_s": base["median_s"], "without_s": direct["median_s"],
                      "saved_s": direct["median_s"] - base["median_s"],
                      "factorizations": {"with": base["info"].get("factorizations"),
                                         "without": direct["info"].get("factorizations")},
                      "cg_iterations": base["info"].get("cg_iterations"), "per": "step"})
    else:
        items.append({"item": "factorisation", "applies": False, "what": f"integrator {integ_type}: Newton factors "
                      "every iteration"})

    # -- material evaluation reuse
    from ..dynamics.energies import ElasticTerm

    launches = {"n": 0}
    orig_eval = ElasticTerm.evaluate

    def counting(self, q, order=2):
        launches["n"] += 0 if (self._cache is not None and self._cache_order >= order
                               and __import__("numpy").array_equal(q, self._cache_q)) else len(self.assignments)
        return orig_eval(self, q, order)

    def uncached(self, q, order=2):
        self._cache = None
        launches["n"] += len(self.assignments)
        return orig_eval(self, q, order)

    try:
        ElasticTerm.evaluate = counting
        launches["n"] = 0
        with_c = _timed_steps(sc, steps)
        n_with = launches["n"]
        ElasticTerm.evaluate = uncached
        launches["n"] = 0
        without_c = _timed_steps(sc, steps)
        n_without = launches["n"]
    finally:
        ElasticTerm.evaluate = orig_eval
    items.append({"item": "material_evaluation_reuse", "applies": n_without > n_with,
                  "what": "psi, P and dP/dF kept for the last q (one launch serves value, gradient and tangent) vs "
                          "the kept values cleared before every evaluation",
                  "with_s": with_c["median_s"], "without_s": without_c["median_s"],
                  "saved_s": without_c["median_s"] - with_c["median_s"],
                  "kernel_launches_per_step": {"with": n_with / steps, "without": n_without / steps}, "per": "step"})

    # -- error term, gravity, constraints: stage times from profiled steps with and without
    def staged(d: dict, calls: dict | None = None) -> tuple[dict, Any]:
        prof = StepRecorder()
        with recording(prof):
            r = _timed_steps(_load(d, folder), steps)
        tab = prof.table("step")
        if calls is not None:
            calls.update({k: v["calls"] for k, v in tab.items()})
            calls.update({"inclusive:" + k: v["inclusive_seconds"] / steps for k, v in tab.items()})
        return {k: v["seconds"] / steps for k, v in tab.items()}, r

    calls_k: dict = {}
    tab_k, r_k = staged(data, calls_k)
    d0 = copy.deepcopy(data)
    c = data.get("coupling") or {}
    # kappa_mass kept at the scene's resolved value (its default follows kappa, which this zeroes)
    d0["coupling"] = {**c, "kappa": 0.0, "kappa_mass": float(r_k["system"].kappa_mass)}
    try:
        tab_0, r_0 = staged(d0)
        H = r_0["system"].coupling.H
        items.append({"item": "error_term", "applies": True, "measured": True,
                      "what": "coupling stage (the error term's value and gradient) per step with kappa = 0 "
                              "(kappa_mass kept: with both zero M + dt^2 K is singular) and with the scene's kappa",
                      "with_kappa_s": tab_k.get("coupling", 0.0), "kappa_zero_s": tab_0.get("coupling", 0.0),
                      "kappa_zero_matrix_nnz": int(H.nnz),
                      "kappa_zero_matrix_max": float(abs(H).max()) if H.nnz else 0.0,
                      "step_with_kappa_s": r_k["median_s"], "step_kappa_zero_s": r_0["median_s"],
                      "saved_s": tab_k.get("coupling", 0.0) - tab_0.get("coupling", 0.0), "per": "step"})
    except Exception as exc:  # noqa: BLE001 - recorded
        items.append({"item": "error_term", "applies": True, "measured": False,
                      "what": f"with kappa = 0 the run fails: {type(exc).__name__}: {exc}",
                      "with_kappa_s": tab_k.get("coupling", 0.0)})
    has_gravity = any(ld.get("type") == "gravity" for ld in data.get("loads") or [])
    dg = copy.deepcopy(data)
    if has_gravity:
        dg["loads"] = [ld for ld in data["loads"] if ld.get("type") != "gravity"]
    else:
        dg["loads"] = list(data.get("loads") or []) + [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}]
    tab_g, _ = staged(dg)
    with_g, without_g = (tab_k, tab_g) if has_gravity else (tab_g, tab_k)
    items.append({"item": "gravity", "applies": has_gravity,
                  "what": "loads stage per step with gravity and without (the force is assembled once at build; "
                          "a step only scales it)",
                  "with_gravity_s": with_g.get("loads", 0.0), "without_gravity_s": without_g.get("loads", 0.0),
                  "per": "step"})
    system = r_k["system"]
    moving = any(bc.get("type") != "pin" for bc in data.get("boundary_conditions") or [])
    items.append({"item": "constraints", "applies": bool(system.fixed.size),
                  "what": "prescribed positions and, for a moving prescription, the lifting product (a M + b K) u "
                          "(linearly implicit Euler; with pins only the velocities are zero and the product is "
                          "skipped)",
                  "fixed_control_points": int(system.fixed.size), "moving": moving,
                  "constraints_s": tab_k.get("constraints", 0.0), "lifting_s": calls_k.get("inclusive:lifting", 0.0),
                  "lifting_calls_per_step": calls_k.get("lifting", 0) / steps, "per": "step"})


# ---------------------------------------------------------------------- the command
def default_scenes() -> list[str]:
    root = Path(__file__).resolve().parents[2] / "scenes"
    return sorted(glob.glob(str(root / "*.json")))


def run_profile(scenes: list | None = None, out: str | Path = "benchmarks/results/profile", *, steps: int = 5,
                skip_steps: int = 10, with_cprofile: bool = True, qp: bool = True, quiet: bool = False,
                write: bool = True) -> dict:
    """Profile and skip-report every scene; write results.json, results.md (and cProfile listings)."""
    from ..runtime import ensure_taichi
    from .environment import environment, limit_threads

    limit_threads(1)
    ensure_taichi()
    if qp:
        import importlib

        for mod in ("qpsolvers", "proxsuite"):  # imported here, not inside the timed weights stage
            with contextlib.suppress(ImportError):
                importlib.import_module(mod)
    say = (lambda m: None) if quiet else (lambda m: print(f"profile: {m}", file=sys.stderr, flush=True))
    scenes = list(scenes) if scenes else default_scenes()
    env = environment()
    t0 = time.perf_counter()
    profiles, skips = [], []
    for s in scenes:
        label = Path(s).stem if not isinstance(s, dict) else s.get("name", "scene")
        say(f"{label}: stage profile")
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*frames not drawn.*")
                profiles.append(profile_scene(s, steps, with_cprofile=with_cprofile))
        except Exception as exc:  # noqa: BLE001 - one scene's failure is recorded, the others go on
            profiles.append({"scene": label, "error": f"{type(exc).__name__}: {exc}"})
        say(f"{label}: skip report")
        try:
            skips.append(skip_report(s, skip_steps, qp=qp))
        except Exception as exc:  # noqa: BLE001
            skips.append({"scene": label, "error": f"{type(exc).__name__}: {exc}", "items": []})
    result = {"benchmark": "profile", "environment": env, "steps": steps, "skip_steps": skip_steps,
              "scenes": [str(s) if not isinstance(s, dict) else "<dict>" for s in scenes],
              "profiles": profiles, "skips": skips, "wall_s": time.perf_counter() - t0,
              "load_average_end": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    if write:
        write_results(result, out)
    say(f"done in {result['wall_s']:.0f} s")
    return result


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_results(result: dict, out) -> Path:
    """``results.json``, ``results.md`` and one ``cprofile_<scene>.txt`` per profiled scene into ``out``,
    each written atomically (:func:`smem_core.bench.report.write_text`)."""
    from .report import write_text  # here: importing this module loads no numpy

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    slim = copy.deepcopy(result)
    for p in slim["profiles"]:
        text = p.pop("cprofile_top", None)
        if text:
            write_text(out / f"cprofile_{p['scene'].replace(' ', '_')}.txt", text)
            p["cprofile_file"] = f"cprofile_{p['scene'].replace(' ', '_')}.txt"
    write_text(out / "results.json", json.dumps(slim, indent=1, default=_json_default) + "\n")
    write_text(out / "results.md", markdown(slim))
    return out


def _ms(v) -> str:
    return "" if v is None else f"{1e3 * v:.3g}"


def markdown(result: dict) -> str:
    env = result["environment"]
    m = env["machine"]
    lines = ["# Step profile and skip report", "",
             f"- date: {env['date']}; git commit: `{env['git_commit']}`",
             f"- machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, {m['platform']}, Python {m['python']}; "
             f"load average {m['load_average_1min']:.2f} at the start, {(result.get('load_average_end') or 0):.2f} "
             "at the end (the machine is shared: times are indicative)",
             "- versions: " + ", ".join(f"{k} {x}" for k, x in env["versions"].items() if x),
             f"- threads: {env['threads'].get('SMEM_THREADS')} taichi, {env['threads'].get('SMEM_BLAS_THREADS')} BLAS; "
             f"{result['steps']} profiled steps per scene (after a one-step warm-up run), a frame every step; "
             f"skip measurements over {result['skip_steps']} steps (median, first step excluded); wall time "
             f"{result['wall_s']:.0f} s",
             "", "## Where a step spends its time", "",
             "Exclusive times in ms (a timed call inside another is subtracted from it); `other` is the "
             "integrator's own work that no timer covers. `measured` is the mean step time `simulate` itself "
             "records over all profiled steps, `sum` the stages' sum over the same steps (below it by "
             "construction); the stage columns are the mean over the steps after the first (the steady state), "
             "`first` the first step, which also assembles and factors for the first time.", ""]
    stage_cols = [s for s in STEP_STAGES if any(s in p.get("stages", {}) for p in result["profiles"])]
    short = {"gradient_assembly": "gradient", "hessian_assembly": "Hessian asm", "hessian_products": "Hessian prod",
             "factorisation": "factor", "energy_values": "energy", "integrator_other": "other",
             "kinematics": "F", "constraints": "constr.", "lifting": "lift"}
    lines.append("| scene | DOFs (free) | points | integrator | material | measured | sum | first | later | "
                 + " | ".join(short.get(s, s) for s in stage_cols) + " |")
    lines.append("|---|---|---|---|---|---|---|---|---|" + "---|" * len(stage_cols))
    for p in result["profiles"]:
        if "stages" not in p:
            lines.append(f"| {p['scene']} | | | | | | | " + " | ".join("" for _ in stage_cols)
                         + f" |  <!-- {p.get('note') or p.get('error')} -->")
            continue
        n = max(p["steps"], 1)
        key = "later_ms_per_step" if p["later_steps_s"]["count"] else "ms_per_step"
        cells = [f"{p['stages'][s][key]:.3g}" if s in p["stages"] else "" for s in stage_cols]
        later = p["later_steps_s"]["mean"]
        lines.append(f"| {p['scene']} | {p['dofs']} ({p['free_dofs']}) | {p['quadrature_points']} | {p['integrator']} | "
                     f"{'+'.join(p['materials'])} | {1e3 * p['step_measured_s']['total'] / n:.3g} | "
                     f"{1e3 * p['stages_sum_s'] / n:.3g} | {1e3 * (p['first_step_s'] or 0):.3g} | "
                     f"{'' if later is None else f'{1e3 * later:.3g}'} | " + " | ".join(cells) + " |")
    lines += ["", "Shares of the steady-state step (%, the steps after the first):", ""]
    lines.append("| scene | " + " | ".join(short.get(s, s) for s in stage_cols) + " |")
    lines.append("|---|" + "---|" * len(stage_cols))
    for p in result["profiles"]:
        if "stages" not in p:
            continue
        fk = "later_fraction" if p["later_steps_s"]["count"] else "fraction"
        lines.append(f"| {p['scene']} | " + " | ".join(
            f"{100 * p['stages'][s][fk]:.1f}" if s in p["stages"] and p["stages"][s].get(fk) is not None
            else "" for s in stage_cols) + " |")
    lines += ["", "Per frame (outside the steps), ms per frame, and setup (s):", ""]
    lines.append("| scene | frames | per frame | setup |")
    lines.append("|---|---|---|---|")
    for p in result["profiles"]:
        if "per_frame" not in p:
            note = p.get("note") or p.get("error") or ""
            lines.append(f"| {p['scene']} | | {note} | |")
            continue
        pf = ", ".join(f"{k} {v['ms_per_frame']:.3g}" for k, v in sorted(p["per_frame"].items()))
        st = ", ".join(f"{k} {v:.3g}" for k, v in p["setup_s"].items())
        lines.append(f"| {p['scene']} | {p['frames']} | {pf} | {st} |")
    notes = [p for p in result["profiles"] if "timer_overhead" in p]
    if notes:
        o = max(p["timer_overhead"]["per_call_s"] for p in notes)
        lines += ["", f"Timer overhead: about {1e6 * o:.2f} µs per timed call; the largest estimate over the "
                      "profiled steps of a scene is "
                      f"{1e3 * max(p['timer_overhead']['estimate_s'] / max(p['steps'], 1) for p in notes):.3g} ms "
                      "per step."]
    lines += ["", "## Skip report", "",
              "Each skip measured with and without it, in the same process (s; per step where marked).", ""]
    lines.append("| scene | skip | applies | with | without | saved | notes |")
    lines.append("|---|---|---|---|---|---|---|")
    for s in result["skips"]:
        if s.get("error"):
            lines.append(f"| {s['scene']} | | | | | | {s['error']} |")
        for it in s["items"]:
            lines.append("| " + " | ".join(_skip_cells(s["scene"], it)) + " |")
    lines += ["", "Columns: `with` is the run as shipped (the skip taken), `without` the same with the skip "
              "defeated; `saved` their difference.", ""]
    return "\n".join(lines) + "\n"


def _fmt_s(v) -> str:
    if v is None:
        return ""
    if abs(v) < 1e-3:
        return f"{1e6 * v:.3g} µs"
    if abs(v) < 1:
        return f"{1e3 * v:.3g} ms"
    return f"{v:.3g} s"


def _skip_cells(scene: str, it: dict) -> list[str]:
    try:
        return _skip_cells_measured(scene, it)
    except KeyError:  # an item that was not measured: its note only
        return [scene, it["item"], "yes" if it.get("applies") else "no", "", "", "", it.get("what", "")]


def _skip_cells_measured(scene: str, it: dict) -> list[str]:
    name = it["item"]
    applies = "yes" if it.get("applies") else "no"
    w = wo = saved = ""
    notes = it.get("what", "")
    if name == "preprocessing_cache":
        w, wo, saved = _fmt_s(it["with_s"]), _fmt_s(it["without_s"]), _fmt_s(it["saved_s"])
        notes = (f"second run served from the cache: {it['second_cached']} (first: {it['first_cached']}, "
                 f"{_fmt_s(it['first_s'])}); {it['quadrature_points']} points; without: the cache disabled")
    elif name == "closed_form_weights" and it.get("measured"):
        w, wo, saved = _fmt_s(it["with_s"]), _fmt_s(it["without_s"]), _fmt_s(it["saved_s"])
        ws = it["weights_stage_s"]
        notes = (f"normalisation of {it['points']} points: QP {it['qp_us_per_point']:.3g} µs, closed form "
                 f"{it['closed_form_us_per_point']:.3g} µs per point; whole weights stage (closest points, rays, "
                 f"normalisation) {_fmt_s(ws['closed_form'])} vs {_fmt_s(ws['qp'])}")
    elif name == "preprocessing_cache":
        pass
    elif name in ("constant_factorisation", "lagged_factorisation", "material_evaluation_reuse"):
        w, wo, saved = _fmt_s(it["with_s"]), _fmt_s(it["without_s"]), _fmt_s(it["saved_s"])
        if name == "constant_factorisation":
            notes = (f"per step; factorisations {it['factorizations']['with']} vs {it['factorizations']['without']}; "
                     f"re-assembling too: {_fmt_s(it['without_reassembly_s'])} per step")
        elif name == "lagged_factorisation":
            notes = (f"per step; factorisations {it['factorizations']['with']} vs {it['factorizations']['without']}, "
                     f"{it.get('cg_iterations')} CG iterations")
        else:
            kl = it["kernel_launches_per_step"]
            notes = f"per step; kernel launches per step {kl['with']:.3g} vs {kl['without']:.3g}"
    elif name == "error_term" and not it.get("measured", True):
        w = _fmt_s(it["with_kappa_s"])
    elif name == "error_term":
        w, wo = _fmt_s(it["kappa_zero_s"]), _fmt_s(it["with_kappa_s"])
        saved = _fmt_s(it["with_kappa_s"] - it["kappa_zero_s"])
        notes = (f"coupling stage per step with kappa = 0 / with the scene's kappa: no code path skips the term, "
                 f"but with kappa = 0 its matrix has {it['kappa_zero_matrix_nnz']} stored entries, so its products "
                 f"cost almost nothing; step {_fmt_s(it['step_kappa_zero_s'])} vs {_fmt_s(it['step_with_kappa_s'])} "
                 "(kappa_mass = 0 as well makes M + dt^2 K singular)")
    elif name == "gravity":
        w, wo = _fmt_s(it["with_gravity_s"]), _fmt_s(it["without_gravity_s"])
        saved = _fmt_s(it["with_gravity_s"] - it["without_gravity_s"])
        notes = "loads stage per step with / without gravity"
    elif name == "constraints":
        w = _fmt_s(it["constraints_s"] + it["lifting_s"])
        notes = (f"{it['fixed_control_points']} prescribed control points ({'moving' if it['moving'] else 'pinned'}); "
                 f"per step: positions {_fmt_s(it['constraints_s'])}, lifting product {_fmt_s(it['lifting_s'])} "
                 f"({it['lifting_calls_per_step']:.3g} calls; a pin's zero velocities skip it)")
    return [scene, name, applies, w, wo, saved, notes.replace("|", "\\|")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m smem_core.bench.profile", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="*", help="scene files (default: scenes/*.json)")
    ap.add_argument("--out", default="benchmarks/results/profile")
    ap.add_argument("--steps", type=int, default=5, help="profiled steps per scene")
    ap.add_argument("--skip-steps", type=int, default=10, help="steps per variant of the skip measurements")
    ap.add_argument("--no-cprofile", action="store_true", help="skip the cProfile listing per scene")
    ap.add_argument("--no-qp", action="store_true", help="skip the QP-weights preprocessing")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    from smem_core.bench.profile import run_profile as _run

    result = _run(args.scenes or None, args.out, steps=args.steps, skip_steps=args.skip_steps,
                  with_cprofile=not args.no_cprofile, qp=not args.no_qp, quiet=args.quiet)
    print(json.dumps({"out": str(args.out), "scenes": len(result["profiles"]), "wall_s": round(result["wall_s"], 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
