"""Stability stress suite: many short runs over time steps, stiffnesses, Poisson ratios, orders,
materials and integrators, each classified as stable or by how it failed.

Usage::

    python -m smem_core.bench.stress benchmarks/suites/stress.json --out benchmarks/results/stress

or :func:`run_stress` ``(suite, out)``. The results folder gets ``results.json``
(the suite, the environment - machine, library versions, git commit, threads -
and one row per run), ``results.csv`` (one line per run) and ``results.md``
(summary counts and one table of outcomes per group).

Suite file
----------
::

    {
      "name": "stress",
      "limits": {"max_steps": 60, "min_steps": 10, "duration": 0.5, "timeout_s": 20,
                 "hard_timeout_s": 60, "bound_factor": 10, "growth_factor": 0.25,
                 "growth_factor_forced": 2.0},
      "workers": 2,
      "bases": {"beam": {... a scene ...}, ...},
      "groups": [
        {"name": "dt_E", "base": "beam", "description": "...",
         "sweep": {"product": [{"cartesian": {"integrator": [...], "integrator.dt": [...]}}, ...]},
         "table": {"rows": ["materials.0.type"], "columns": ["integrator.dt", "materials.0.youngs_modulus"]}}
      ]
    }

A sweep has the tree form of the benchmark suites (:mod:`smem_core.bench.sweep`):
``{"cartesian": {path: [values]}}``, ``{"zip": {...}}``, ``{"product": [sweeps]}``,
``{"chain": [sweeps]}``; the sub-sweeps of a product must set different paths. A path
is a dotted scene path (``integrator.dt``, ``materials.0.youngs_modulus``,
``kinematics.order``; a whole object such as ``integrator`` is set before the paths
below it), or a ``run.`` option of the run itself: ``run.max_steps``,
``run.min_steps``, ``run.duration`` [s], ``run.timeout_s``, ``run.angular_velocity``
(an initial rigid spin [rad/s] about the centroid, for a free body),
``run.inject_nan_at_step`` (overwrite the state after that step with a NaN: a check
that the monitor catches it) and ``run.sleep_s`` (wait that long before stepping: a
check of the timeouts).
A group's ``set`` fixes paths for all its runs: they join every sweep point (a swept path
equal to a fixed one replaces it; a fixed path below a swept object, ``integrator.dt`` under a
swept ``integrator``, is set inside it). Its ``table`` lays out the markdown:
``rows`` and ``columns`` (swept paths; the others join the rows), ``split`` (one table per
value, default ``["integrator"]``), ``metrics`` (row fields tabulated the same way below the
outcomes, e.g. ``max_momentum_drift``), or ``"list": true`` for one line per run.

Steps: a dynamic run takes ``clamp(ceil(duration / dt), min_steps, max_steps)``
steps; a static one (``quasi_static``) the scene's ``steps`` load steps.

Classification
--------------
Each run stops at the first bad step and is classified as one of

- ``stable``: every step taken, nothing below happened;
- ``nan``: the state (or the energy) became non-finite;
- ``energy_blowup``: the energy left its plausible range (see below);
- ``newton_failure``: Newton did not converge or its line search found no decrease;
- ``inverted``: ``det F <= 0`` at a quadrature point (measured after every step, also for
  materials that are defined under inversion), or a material evaluated outside its domain;
- ``intersecting``: a contact term's surfaces cross after a step: a surface point on or behind a plane,
  or the contact library's own intersection test on the collision mesh fails (``Term.contact_audit``,
  e.g. ``ipctk.has_intersections`` for ``ipc``), or a gap is not positive;
- ``solver_error``: a linear solve failed (a singular or indefinite matrix);
- ``timeout``: the run's wall time exceeded ``timeout_s`` (checked between steps; a step that
  does not return is killed after ``hard_timeout_s`` when the runs are in worker processes);
- ``setup_error``: the configuration cannot run at all (e.g. a static solve of a free body);
- ``exception``: anything else (an unexpected error - a bug to look at; the traceback's
  last lines are kept).

with the first bad step, its simulated time and the message.

Energy: the total energy ``E = kinetic + elastic + coupling - f^T (q - q0)`` (dead loads
included, so they are conservative), the work ``W`` that the prescribed motions do on
the body (the reaction at the prescribed DOFs at the end of each step,
``M (v1 - v0) / h + dV/dq(q1)`` there, times their displacement: the work in backward
Euler's discrete energy balance), and the plausible scale
``S = |E(0)| + l sum_i |f_i| + sum |dW|`` (what the loads can release over the model
length ``l`` and all the work supplied). Backward Euler only dissipates (for convex
energies exactly: ``E(t) - E(0) <= W(t)``), so a dynamic run is an ``energy_blowup``
when the energy grew beyond what was supplied, ``E(t) - E(0) - W(t) > growth_factor * S``
(``growth_factor_forced`` instead once a prescribed motion has done work: ``W`` is then an
estimate, and converged backward Euler itself exceeds it by up to a quarter of ``S`` when a
step turns the body by 15 degrees, the energy along the step being non-convex), or when
the stored energy (kinetic + elastic + coupling) exceeds ``bound_factor * S``. A static
run is checked with the second rule only. The largest ratios reached are kept for every
run (``max_excess_ratio``, ``max_stored_ratio``), with the smallest ``det F``, the largest
displacement over the model length and, for a free body without loads, the largest
relative change of its angular momentum (``max_momentum_drift``), and, with contact terms, the smallest
gap of any step (``min_contact_distance_m``; inf when nothing came within the barrier's reach) and the
number of states audited (``contact_audits``).
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from . import sweep
from .sweep import SweepError, format_value, path_name, point_text

CLASSES = ("stable", "nan", "energy_blowup", "newton_failure", "inverted", "intersecting", "solver_error",
           "timeout", "setup_error", "exception")
#: one-letter codes of the outcome tables
CODES = {"stable": ".", "nan": "N", "energy_blowup": "B", "newton_failure": "F", "inverted": "I",
         "intersecting": "C", "solver_error": "S", "timeout": "T", "setup_error": "E", "exception": "X"}

DEFAULT_LIMITS = {"max_steps": 60, "min_steps": 10, "duration": 0.5, "timeout_s": 20.0, "hard_timeout_s": 60.0,
                  "bound_factor": 10.0, "growth_factor": 0.25, "growth_factor_forced": 2.0}
_RUN_KEYS = ("max_steps", "min_steps", "duration", "timeout_s", "angular_velocity", "inject_nan_at_step", "sleep_s")


class StressSuiteError(ValueError):
    """A stress suite that cannot be read (names the key)."""


# ---------------------------------------------------------------------- sweeps
def apply_point(scene: dict, point: dict) -> tuple[dict, dict]:
    """``(scene, run options)``: the scene with the point's scene paths set (see
    :func:`smem_core.bench.sweep.apply_point`) and the point's ``run.`` options."""
    run: dict = {}
    paths: dict = {}
    for path, value in point.items():
        if path.startswith("run."):
            key = path[4:]
            if key not in _RUN_KEYS:
                raise StressSuiteError(f"{path}: unknown run option; valid: {', '.join('run.' + k for k in _RUN_KEYS)}")
            run[key] = value
        else:
            paths[path] = value
    try:
        return sweep.apply_point(scene, paths), run
    except SweepError as exc:
        raise StressSuiteError(str(exc)) from None


# ---------------------------------------------------------------------- suite
def load_stress_suite(source) -> dict:
    """A suite dict (validated, limits filled) from a path or a dict; ``scene_dir`` is where relative
    scene paths (a base given as a file name) resolve."""
    if isinstance(source, (str, Path)):
        path = Path(source)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise StressSuiteError(f"{path}: cannot read the suite: {exc}") from None
        base_dir = path.resolve().parent
        src = str(path)
    else:
        data = copy.deepcopy(source)
        base_dir = Path.cwd()
        src = "<dict>"
    if not isinstance(data, dict):
        raise StressSuiteError(f"{src}: a suite is a JSON object")
    unknown = set(data) - {"name", "description", "limits", "workers", "threads", "bases", "groups", "notes"}
    if unknown:
        raise StressSuiteError(f"{src}: unknown keys {sorted(unknown)}")
    for key in ("bases", "groups"):
        if key not in data:
            raise StressSuiteError(f"{src}: {key!r} is required")
    limits = {**DEFAULT_LIMITS, **(data.get("limits") or {})}
    bad = set(limits) - set(DEFAULT_LIMITS)
    if bad:
        raise StressSuiteError(f"{src}: $.limits: unknown keys {sorted(bad)}; valid: {sorted(DEFAULT_LIMITS)}")
    bases = {}
    for name, base in data["bases"].items():
        if isinstance(base, str):
            try:
                base = json.loads((base_dir / base).read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise StressSuiteError(f"{src}: $.bases.{name}: cannot read {base}: {exc}") from None
        if not isinstance(base, dict):
            raise StressSuiteError(f"{src}: $.bases.{name}: a scene object or a scene file name")
        bases[name] = base
    groups = []
    for i, g in enumerate(data["groups"]):
        if not isinstance(g, dict) or "name" not in g or "base" not in g:
            raise StressSuiteError(f"{src}: $.groups[{i}]: needs 'name' and 'base'")
        if g["base"] not in bases:
            raise StressSuiteError(f"{src}: $.groups[{i}].base: {g['base']!r} is not one of {sorted(bases)}")
        extra = set(g) - {"name", "base", "description", "set", "sweep", "table"}
        if extra:
            raise StressSuiteError(f"{src}: $.groups[{i}]: unknown keys {sorted(extra)}")
        groups.append(g)
    names = [g["name"] for g in groups]
    if len(set(names)) != len(names):
        raise StressSuiteError(f"{src}: group names must be unique, got {names}")
    return {"name": data.get("name", "stress"), "description": data.get("description", ""), "limits": limits,
            "workers": data.get("workers"), "threads": int(data.get("threads", 1)), "bases": bases,
            "groups": groups, "notes": data.get("notes", []), "source": src, "scene_dir": str(base_dir)}


def configurations(suite: dict, only: str | None = None) -> list[dict]:
    """Every run of a suite: ``{"id", "group", "base", "point", "scene", "run", "limits", "label"}``.

    A group's ``set`` joins every point of its sweep (a swept path equal to a fixed one replaces it;
    a fixed path below a swept object is set inside it).
    """
    out = []
    src = suite.get("source", "<dict>")
    for i, g in enumerate(suite["groups"]):
        base = suite["bases"][g["base"]]
        fixed = g.get("set") or {}
        try:
            points = sweep.expand(g.get("sweep"), f"$.groups[{i}].sweep")
        except SweepError as exc:
            raise StressSuiteError(f"{src}: {exc}") from None
        for point in points:
            try:
                scene, run = apply_point(base, {**fixed, **point})
            except StressSuiteError as exc:
                raise StressSuiteError(f"{src}: $.groups[{i}] ({g['name']}), set and sweep point "
                                       f"{point_text(point) or '(none)'}: {exc}") from None
            spec = {"id": len(out), "group": g["name"], "base": g["base"], "point": point, "scene": scene,
                    "run": run, "limits": dict(suite["limits"])}
            spec["label"] = _label(spec)
            if only and only not in spec["label"] and only != g["name"]:
                continue
            out.append(spec)
    for i, spec in enumerate(out):
        spec["id"] = i
    return out


def _label(spec: dict) -> str:
    """``"<group> dt=1e-4 E=1e5 ..."``: the group and the point in the tables' compact form."""
    return " ".join(filter(None, [spec["group"], point_text(spec["point"], compact=True)]))


def _value(v: Any) -> str:
    """A value in the outcome tables (compact: ``1e-4``, ``[0,0,-1e5]``, objects by their type)."""
    return format_value(v, compact=True)


# ---------------------------------------------------------------------- one run
def _classify_step_error(cause: str) -> str:
    c = cause.lower()
    if "nan or infinite" in c or "non-finite" in c:
        return "nan"
    if "did not converge" in c or "line search" in c:
        return "newton_failure"
    if "cannot be factored" in c or "singular" in c or "positive definite" in c:
        return "solver_error"
    if "det f" in c or "inverted" in c or "outside their material's domain" in c:
        return "inverted"
    return "solver_error"


def _steps_of(spec: dict, integrator) -> int:
    lim = {**spec["limits"], **{k: v for k, v in spec["run"].items() if k in DEFAULT_LIMITS}}
    max_steps = int(lim["max_steps"])
    if integrator.static:
        return max(1, min(int(spec["scene"].get("steps", 1)), max_steps))
    dt = float(integrator.config["dt"])
    n = int(math.ceil(float(lim["duration"]) / dt - 1e-9))
    return max(1, min(max(n, int(lim["min_steps"])), max_steps))


class Monitor:
    """Per-step checks of a run: finiteness, inversion, energy against the work supplied."""

    def __init__(self, system, state, static: bool, limits: dict):
        import numpy as np

        self.np = np
        self.system = system
        self.static = static
        self.bound_factor = float(limits["bound_factor"])
        self.growth_factor = float(limits["growth_factor"])
        self.growth_factor_forced = float(limits["growth_factor_forced"])
        self.cd = system.dofs_of(system.fixed)
        f = system.external_force(1.0)
        self.e_load = float(system.length * np.abs(f).sum())
        self.floor = 1e-9 * system.force_scale * system.length
        q = np.asarray(state.q, dtype=float).reshape(-1)
        v = np.asarray(state.v, dtype=float).reshape(-1)
        lam = 0.0 if static else 1.0
        e = system.energies(q, v, lam)
        self.e0 = float(e["total"])
        self.work = 0.0
        self.work_abs = 0.0
        self.max_excess_ratio = 0.0
        self.max_stored_ratio = 0.0
        self.min_det = 1.0
        self.max_displacement = 0.0
        self.last = e
        # a free body without loads: its angular momentum about the origin should be kept
        self.free_body = system.fixed.size == 0 and not np.any(f)
        self.L0 = self._angular_momentum(q, v) if self.free_body else None
        self.max_momentum_drift = 0.0 if self.free_body else None
        # contact terms audit every state after a step (Term.contact_audit)
        self.contact_terms = [t for t in getattr(system.terms, "terms", ()) if t.contact_audit(q) is not None]
        self.min_contact_distance = float("inf") if self.contact_terms else None
        self.contact_audits = 0

    def _angular_momentum(self, q, v):
        """``sum_k rho_k v_k x_k x xdot_k`` over the quadrature points [kg m^2/s]."""
        np = self.np
        Gq = self.system.disc.Gq
        x = np.asarray(Gq @ q.reshape(-1, 3))
        xd = np.asarray(Gq @ v.reshape(-1, 3))
        w = self.system.densities * self.system.disc.volumes
        return (w[:, None] * np.cross(x, xd)).sum(axis=0)

    def _reaction(self, q, v, v_prev, h, lam):
        """Force the prescribed DOFs exert on the body (backward-Euler balance at those DOFs)."""
        g = self.system.potential_gradient(q, lam)[self.cd]
        if v is None or h is None:
            return g
        dv = self.np.zeros(self.system.n_dofs)
        dv[:] = (v - v_prev) / h
        return self.system.mass_apply(dv)[self.cd] + g

    def audit_contacts(self, q) -> str | None:
        """None when every contact term's audit of q finds the surfaces apart, else what crosses where."""
        for i, term in enumerate(self.contact_terms):
            audit = term.contact_audit(q)
            self.contact_audits += 1
            d = float(audit["min_distance_m"])
            self.min_contact_distance = min(self.min_contact_distance, d)
            if audit["crossing"] is not None:
                return f'term {i} ("{term.type}"): {audit["crossing"]}'
            if not d > 0.0:
                return f'term {i} ("{term.type}"): a gap of {d:.3g} m (surfaces touch)'
        return None

    def scale(self) -> float:
        return abs(self.e0) + self.e_load + self.work_abs + self.floor

    def check(self, prev, new, h: float | None) -> tuple[str, str] | None:
        """None if the new state is fine, else ``(classification, message)``."""
        np = self.np
        q = np.asarray(new.q, dtype=float).reshape(-1)
        v = np.asarray(new.v, dtype=float).reshape(-1)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            bad = int(np.count_nonzero(~np.isfinite(q)) + np.count_nonzero(~np.isfinite(v)))
            return "nan", f"the state has {bad} non-finite entries"
        F = self.system.elastic.state_gradients(q)
        det = np.linalg.det(F)
        dmin = float(det.min()) if det.size else 1.0
        self.min_det = min(self.min_det, dmin)
        self.max_displacement = max(self.max_displacement,
                                    float(np.abs(q - self.system.q0.reshape(-1)).max()) / self.system.length)
        if not np.isfinite(dmin):
            return "nan", "the deformation gradients are non-finite"
        if dmin <= 0.0:
            n = int(np.count_nonzero(det <= 0.0))
            return "inverted", (f"det F <= 0 at {n} of {det.size} quadrature points (smallest {dmin:.3g}; "
                                f"first points {np.flatnonzero(det <= 0.0)[:5].tolist()})")
        crossing = self.audit_contacts(q)
        if crossing is not None:
            return "intersecting", crossing
        lam = float(new.t) if self.static else 1.0
        e = self.system.energies(q, v, lam)
        if not all(np.isfinite(x) for x in e.values()):
            return "nan", f"the energy is not finite ({ {k: float(x) for k, x in e.items()} })"
        if self.cd.size:
            qp = np.asarray(prev.q, dtype=float).reshape(-1)
            vp = np.asarray(prev.v, dtype=float).reshape(-1)
            r = self._reaction(q, None if self.static else v, vp, None if self.static else h, lam)
            dq = q[self.cd] - qp[self.cd]
            dw = float(r @ dq)
            self.work += dw
            self.work_abs += abs(dw)
        self.last = e
        S = self.scale()
        stored = float(e["kinetic"] + e["elastic"] + e["coupling"])
        self.max_stored_ratio = max(self.max_stored_ratio, stored / S)
        if stored > self.bound_factor * S:
            return "energy_blowup", (f"stored energy {stored:.4g} J exceeds {self.bound_factor:g} x the plausible "
                                     f"{S:.4g} J (initial energy, load potential over the model length, work of the "
                                     f"prescribed motion)")
        if self.free_body:
            L = self._angular_momentum(q, v)
            n0 = float(np.linalg.norm(self.L0))
            if n0 > 0:
                self.max_momentum_drift = max(self.max_momentum_drift, float(np.linalg.norm(L - self.L0)) / n0)
        if not self.static:
            excess = float(e["total"]) - self.e0 - self.work
            self.max_excess_ratio = max(self.max_excess_ratio, excess / S)
            forced = self.work_abs > 0.0
            factor = self.growth_factor_forced if forced else self.growth_factor
            if excess > factor * S:
                return "energy_blowup", (f"the energy grew by {excess:.4g} J beyond the work supplied "
                                         f"({self.work:.4g} J), more than {factor:g} x the plausible {S:.4g} J")
        return None


def _initial_state(system, integrator, run: dict):
    import numpy as np

    from ..stages.integrator import State

    state = integrator.initial_state(system)
    w = run.get("angular_velocity")
    if w is not None:
        w = np.asarray(w, dtype=float).reshape(3)
        vol = system.disc.volumes
        c = (system.disc.points * vol[:, None]).sum(axis=0) / vol.sum()
        v = np.cross(w, np.asarray(state.q) - c)
        if system.fixed.size:
            v[system.fixed] = np.asarray(state.v)[system.fixed]
        state = State(q=np.asarray(state.q), v=v, t=state.t, step=state.step)
    return state


def _tail(exc: BaseException) -> str:
    lines = traceback.format_exception(type(exc), exc, exc.__traceback__)
    return "".join(lines[-3:]).strip()[-600:]


def run_one(spec: dict) -> dict:
    """Run one configuration in this process and classify it (never raises for a failing run)."""
    import numpy as np

    from ..dynamics.time_loop import Step, run_steps
    from ..energies.elastic import MaterialDomainError
    from ..errors import SmemError
    from ..linalg import SingularMatrixError, blas_threads
    from ..runtime import ensure_taichi
    from ..scene import load_scene
    from ..simulation import build_system
    from ..stages.integrator import StepError

    t_start = time.perf_counter()
    lim = {**spec["limits"], **{k: v for k, v in spec["run"].items() if k in DEFAULT_LIMITS}}
    timeout = float(lim["timeout_s"])
    row = _row_head(spec)
    row.update(classification=None, first_bad_step=None, t_bad=None, message="", steps_planned=None, steps_done=0)
    try:
        ensure_taichi()
        scene_dir = spec.get("scene_dir")
        cwd = os.getcwd()
        try:
            if scene_dir:
                os.chdir(scene_dir)
            sc = load_scene(spec["scene"])
        finally:
            os.chdir(cwd)
        if sc.get("integrator") is None:
            raise SmemError("the configuration has no integrator")
        integrator = sc.stage("integrator")
        with blas_threads(1):
            system, pre = build_system(sc)
            steps = _steps_of(spec, integrator)
            integrator.setup(system, steps)
            state = _initial_state(system, integrator, spec["run"])
            monitor = Monitor(system, state, bool(integrator.static), lim)
        row.update(steps_planned=steps, dofs=system.n_dofs, free_dofs=system.n_free_dofs,
                   quadrature_points=system.disc.n_points, preprocessing_cached=bool(pre.cached) if pre else None,
                   setup_s=time.perf_counter() - t_start, constant_stiffness=bool(system.elastic.has_constant_hessian))
    except SmemError as exc:
        return _finish(row, "setup_error", None, None, str(exc), t_start)
    except Exception as exc:  # noqa: BLE001 - classified, never raised
        return _finish(row, "exception", None, None, f"during setup: {type(exc).__name__}: {_tail(exc)}", t_start)
    h = None if integrator.static else float(integrator.config["dt"])
    row["dt"] = h
    sleep = float(spec["run"].get("sleep_s", 0) or 0)
    if sleep > 0:
        time.sleep(sleep)
    nan_at = spec["run"].get("inject_nan_at_step")
    stepper = integrator if nan_at is None else _InjectNaN(integrator, int(nan_at))
    step_times = []

    def budget(st):
        if time.perf_counter() - t_start > timeout:
            return "timeout", st.step + 1, None, f"the run exceeded its {timeout:g} s before step {st.step + 1}"
        return None

    def failed(st, exc: Exception):
        """The classification (kind, first bad step, its time, message) of a step that raised."""
        k1 = st.step + 1
        if isinstance(exc, StepError):
            return _classify_step_error(exc.cause), exc.step, _t_of(integrator, exc.step, steps), str(exc)
        if isinstance(exc, MaterialDomainError):
            return "inverted", k1, _t_of(integrator, k1, steps), str(exc)
        if isinstance(exc, (SingularMatrixError, np.linalg.LinAlgError)):
            return "solver_error", k1, _t_of(integrator, k1, steps), f"{type(exc).__name__}: {exc}"
        if isinstance(exc, FloatingPointError):
            return "nan", k1, _t_of(integrator, k1, steps), str(exc)
        return "exception", k1, _t_of(integrator, k1, steps), f"{type(exc).__name__}: {_tail(exc)}"

    def check(done: Step):
        try:
            bad = monitor.check(done.previous, done.state, h)
        except (MaterialDomainError, FloatingPointError, ValueError) as exc:
            bad = ("nan" if "finite" in str(exc).lower() else "inverted", f"{type(exc).__name__}: {exc}")
        except Exception as exc:  # noqa: BLE001
            bad = ("exception", f"in the checks: {type(exc).__name__}: {_tail(exc)}")
        return None if bad is None else (bad[0], done.state.step, float(done.state.t), bad[1])

    with blas_threads(1):
        end = run_steps(stepper, system, state, steps, before=budget, failed=failed, check=check, times=step_times)
        cls, step, t, message = end.reason if end.reason is not None else ("stable", None, None, "")
        return _finish(row, cls, step, t, message, t_start, monitor, integrator, system, step_times)


class _InjectNaN:
    """An integrator whose state gets q[0] = NaN after step ``at`` (the run option ``inject_nan_at_step``,
    which tests the suite's NaN check)."""

    def __init__(self, integrator, at: int):
        self.integrator, self.at = integrator, at

    def step(self, system, state):
        import numpy as np

        new = self.integrator.step(system, state)
        if new.step == self.at:
            q = np.array(new.q, dtype=float)
            q.flat[0] = np.nan
            new = type(new)(q=q, v=new.v, t=new.t, step=new.step)
        return new


def _t_of(integrator, step: int, steps: int) -> float:
    if integrator.static:
        return min(step / max(steps, 1), 1.0)
    return step * float(integrator.config["dt"])


def _row_head(spec: dict) -> dict:
    """The row's configuration, read from its raw scene (it may not load: a setup error has a row too)."""
    from ..scene_spec import SECTIONS

    sc = spec["scene"]
    integ = sc.get("integrator") or {}
    mats = sc.get("materials") or [{}]
    order = sweep.get_path(sc, "kinematics.order", SECTIONS["kinematics"]["order"].default)
    return {"id": spec["id"], "group": spec["group"], "base": spec["base"], "label": spec.get("label", ""),
            "point": spec["point"], "integrator": integ.get("type"), "dt": integ.get("dt"),
            "material": mats[0].get("type"), "youngs_modulus": mats[0].get("youngs_modulus"),
            "poisson_ratio": mats[0].get("poisson_ratio", 0.3), "order": order}


def _finish(row, cls, step, t, message, t_start, monitor=None, integrator=None, system=None, step_times=None) -> dict:
    import numpy as np

    row["classification"] = cls
    row["first_bad_step"] = step
    row["t_bad"] = t
    row["message"] = message
    row["wall_s"] = time.perf_counter() - t_start
    if step_times is not None:
        row["steps_done"] = len(step_times)
        row["step_s_median"] = float(np.median(step_times)) if step_times else None
        row["step_s_max"] = float(np.max(step_times)) if step_times else None
    if monitor is not None:
        e = monitor.last
        row.update(energy_initial=monitor.e0, energy_final=float(e["total"]), work=monitor.work,
                   energy_scale=monitor.scale(), max_excess_ratio=monitor.max_excess_ratio,
                   max_stored_ratio=monitor.max_stored_ratio, min_det_F=monitor.min_det,
                   max_displacement_rel=monitor.max_displacement, max_momentum_drift=monitor.max_momentum_drift)
        if monitor.contact_terms:
            row.update(min_contact_distance_m=monitor.min_contact_distance, contact_audits=monitor.contact_audits)
    if integrator is not None and system is not None:
        try:
            info = integrator.info(system)
            row["integrator_info"] = {k: v for k, v in info.items() if not isinstance(v, (list, dict))}
        except Exception:  # noqa: BLE001 - informational only
            pass
    return row


# ---------------------------------------------------------------------- workers
def _worker_main(conn, threads: int) -> None:
    from .environment import limit_threads

    limit_threads(threads, override=True)
    from ..runtime import ensure_taichi

    ensure_taichi()
    while True:
        try:
            spec = conn.recv()
        except EOFError:
            return
        if spec is None:
            return
        try:
            row = run_one(spec)
        except BaseException as exc:  # noqa: BLE001 - the parent must get an answer
            row = _finish(_row_head(spec), "exception", None, None, f"{type(exc).__name__}: {_tail(exc)}",
                          time.perf_counter())
        conn.send(row)


class _Worker:
    def __init__(self, ctx, threads: int):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, threads), daemon=True)
        self.proc.start()
        child.close()
        self.spec: dict | None = None
        self.t0 = 0.0

    def submit(self, spec: dict) -> None:
        self.spec = spec
        self.t0 = time.perf_counter()
        self.conn.send(spec)

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.join(timeout=5)
        self.conn.close()


def _hard_timeout(spec: dict) -> float:
    lim = {**spec["limits"], **{k: v for k, v in spec["run"].items() if k in DEFAULT_LIMITS}}
    return max(float(lim["hard_timeout_s"]), float(lim["timeout_s"]))


def run_specs(specs: list[dict], workers: int = 0, threads: int = 1,
              progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """Run configurations: in this process (``workers == 0``) or in that many worker processes, which
    enforce each run's ``hard_timeout_s`` by killing a worker whose run does not return."""
    total = len(specs)
    rows: list[dict | None] = [None] * total
    done = 0
    if workers <= 0:
        for i, spec in enumerate(specs):
            rows[i] = run_one(spec)
            done += 1
            if progress:
                progress(done, total, rows[i])
        return rows  # type: ignore[return-value]
    ctx = multiprocessing.get_context("spawn")
    pool = [_Worker(ctx, threads) for _ in range(min(workers, max(total, 1)))]
    index = {id(s): i for i, s in enumerate(specs)}
    queue = list(specs)
    try:
        while done < total:
            for w in pool:
                if w.spec is None and queue:
                    w.submit(queue.pop(0))
            busy = [w for w in pool if w.spec is not None]
            ready = multiprocessing.connection.wait([w.conn for w in busy], timeout=0.5)
            now = time.perf_counter()
            for k, w in enumerate(list(pool)):
                if w.spec is None:
                    continue
                spec = w.spec
                row = None
                if w.conn in ready:
                    try:
                        row = w.conn.recv()
                    except (EOFError, OSError):
                        row = _finish(_row_head(spec), "exception", None, None,
                                      f"the worker process died (exit code {w.proc.exitcode})", w.t0)
                        pool[k] = _replace(w, ctx, threads)
                elif not w.proc.is_alive():
                    row = _finish(_row_head(spec), "exception", None, None,
                                  f"the worker process died (exit code {w.proc.exitcode})", w.t0)
                    pool[k] = _replace(w, ctx, threads)
                elif now - w.t0 > _hard_timeout(spec):
                    row = _finish(_row_head(spec), "timeout", None, None,
                                  f"no answer within the hard limit of {_hard_timeout(spec):g} s; the worker was "
                                  "killed (a step that does not return)", w.t0)
                    pool[k] = _replace(w, ctx, threads)
                if row is not None:
                    w.spec = None
                    rows[index[id(spec)]] = row
                    done += 1
                    if progress:
                        progress(done, total, row)
    finally:
        for w in pool:
            w.stop()
    return rows  # type: ignore[return-value]


def _replace(w: _Worker, ctx, threads: int) -> _Worker:
    w.kill()
    return _Worker(ctx, threads)


# ---------------------------------------------------------------------- preprocessing
def warm_cache(specs: list[dict], log: Callable[[str], None] | None = None) -> list[dict]:
    """Preprocess every distinct geometry of the runs once (so the runs load it from the cache);
    returns one record per distinct preprocessing key."""
    from ..runtime import ensure_taichi
    from ..scene import load_scene
    from ..simulation import preprocess, preprocess_key

    ensure_taichi()
    seen: dict[str, dict] = {}
    for spec in specs:
        try:
            sc = load_scene(spec["scene"])
            key = preprocess_key(sc)
        except Exception as exc:  # noqa: BLE001 - the run itself reports it
            if log:
                log(f"preprocessing of {spec['label']!r} skipped: {exc}")
            continue
        if key in seen:
            seen[key]["runs"] += 1
            continue
        try:
            pre = preprocess(sc)
            first = {"cached": pre.cached, "seconds": pre.seconds,
                     "seconds_uncached": float(pre.disc.timings.get("total", 0.0))}
            again = preprocess(sc)
            seen[key] = {"key": key, "base": spec["base"], "example": spec["label"], "first": first,
                         "second": {"cached": again.cached, "seconds": again.seconds}, "runs": 1,
                         "control_points": pre.disc.n_control_points, "quadrature_points": pre.disc.n_points}
        except Exception as exc:  # noqa: BLE001
            seen[key] = {"key": key, "base": spec["base"], "example": spec["label"], "error": str(exc), "runs": 1}
    return list(seen.values())


# ---------------------------------------------------------------------- the suite
def run_stress(suite, out, *, workers: int | None = None, only: str | None = None, quiet: bool = False,
               write: bool = True) -> dict:
    """Run a stress suite (path or dict) into the folder ``out``; returns the result dict
    (also written as results.json, results.csv and results.md)."""
    from .environment import environment, limit_threads

    t0 = time.perf_counter()
    s = load_stress_suite(suite)
    specs = configurations(s, only)
    for spec in specs:
        spec["scene_dir"] = s["scene_dir"]
    threads = int(s.get("threads") or 1)
    if workers is None:
        workers = s.get("workers")
        if workers is None:
            workers = min(2, os.cpu_count() or 1)
    limit_threads(threads, override=True)
    say = (lambda m: None) if quiet else (lambda m: print(f"stress: {m}", file=sys.stderr, flush=True))
    env_start = environment()
    say(f"{len(specs)} runs in {len(s['groups'])} groups, {workers} worker process(es)")
    tp = time.perf_counter()
    cache = warm_cache(specs, say)
    preprocessing_s = time.perf_counter() - tp
    say(f"preprocessing: {len(cache)} distinct geometries in {preprocessing_s:.1f} s")
    last = [time.perf_counter()]

    def progress(done, total, row):
        now = time.perf_counter()
        if row["classification"] != "stable" or now - last[0] > 10 or done == total:
            last[0] = now
            say(f"[{done}/{total}] {row['label']}: {row['classification']}"
                + (f" at step {row['first_bad_step']}" if row.get("first_bad_step") else ""))

    rows = run_specs(specs, workers=workers, threads=threads, progress=None if quiet else progress)
    result = {
        "benchmark": "stress",
        "suite": {k: s[k] for k in ("name", "description", "limits", "groups", "notes", "source")},
        "bases": s["bases"],
        "environment": env_start,
        "load_average_end": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "workers": workers,
        "threads_per_worker": threads,
        "preprocessing": {"seconds": preprocessing_s, "geometries": cache},
        "counts": _counts(rows),
        "rows": rows,
        "wall_s": time.perf_counter() - t0,
    }
    if write:
        write_results(result, out)
    say(f"done in {result['wall_s']:.0f} s: " + ", ".join(f"{k} {v}" for k, v in result["counts"]["total"].items()))
    return result


def _counts(rows: list[dict]) -> dict:
    total = {c: 0 for c in CLASSES}
    by: dict[str, dict[str, dict[str, int]]] = {}
    for r in rows:
        c = r["classification"]
        total[c] = total.get(c, 0) + 1
        g = by.setdefault(r["group"], {})
        i = g.setdefault(str(r["integrator"]), {c2: 0 for c2 in CLASSES})
        i[c] += 1
    return {"total": {k: v for k, v in total.items() if v}, "by_group": by}


# ---------------------------------------------------------------------- writing
def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


CSV_COLUMNS = ("id", "group", "base", "label", "integrator", "material", "order", "youngs_modulus", "poisson_ratio",
               "dt", "steps_planned", "steps_done", "classification", "first_bad_step", "t_bad", "message", "wall_s",
               "step_s_median", "dofs", "free_dofs", "quadrature_points", "min_det_F", "max_excess_ratio",
               "max_stored_ratio", "max_displacement_rel", "max_momentum_drift", "min_contact_distance_m",
               "contact_audits", "energy_initial", "energy_final", "work", "energy_scale")


def write_results(result: dict, out) -> Path:
    """``results.json``, ``results.csv`` (one line per run) and ``results.md`` into ``out``, each written
    atomically (:func:`smem_core.bench.report.write_text`)."""
    from .report import write_rows, write_text  # here: importing this module loads no numpy

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "results.json", json.dumps(_finite(result), indent=1, default=_json_default) + "\n")
    point_keys = sorted({k for r in result["rows"] for k in r.get("point", {})})
    lines = [list(CSV_COLUMNS) + point_keys + ["integrator_info"]]
    for r in result["rows"]:
        cells = [_csv(r.get(c)) for c in CSV_COLUMNS]
        cells += [_csv(r.get("point", {}).get(k)) for k in point_keys]
        cells.append(json.dumps(r.get("integrator_info", {}), default=_json_default))
        lines.append(cells)
    write_rows(out / "results.csv", lines)
    write_text(out / "results.md", markdown(result))
    return out


def _csv(v):
    if v is None:
        return ""
    if isinstance(v, (dict, list)):
        return json.dumps(v, default=_json_default)
    return v


def _mdcell(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def markdown(result: dict) -> str:
    env = result["environment"]
    m = env["machine"]
    v = env["versions"]
    rows = result["rows"]
    lines = [f"# Stability stress suite: {result['suite']['name']}", ""]
    if result["suite"].get("description"):
        lines += [result["suite"]["description"], ""]
    lines += [
        f"- date: {env['date']}; git commit: `{env['git_commit']}`",
        f"- machine: {m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), {m['memory_gib']} GiB, "
        f"{m['platform']}, Python {m['python']}; load average {m['load_average_1min']:.2f} at the start, "
        f"{(result.get('load_average_end') or 0):.2f} at the end",
        "- versions: " + ", ".join(f"{k} {x}" for k, x in v.items() if x),
        f"- {len(rows)} runs, {result['workers']} worker process(es) with {result['threads_per_worker']} thread(s) "
        f"each; wall time {result['wall_s']:.0f} s (preprocessing {result['preprocessing']['seconds']:.1f} s for "
        f"{len(result['preprocessing']['geometries'])} distinct geometries, each then served from the cache)",
        "- limits: " + ", ".join(f"{k} = {x}" for k, x in result["suite"]["limits"].items()),
        "",
        "Codes: " + ", ".join(f"`{c}` {k}" for k, c in CODES.items()) + ". A code followed by a number is the "
        "first bad step.",
        "",
        "## Outcomes per group and integrator",
        "",
    ]
    present = [c for c in CLASSES if any(r["classification"] == c for r in rows)]
    lines.append("| group | integrator | runs | " + " | ".join(present) + " |")
    lines.append("|---|---|---|" + "---|" * len(present))
    for g, by in result["counts"]["by_group"].items():
        for integ, cnt in by.items():
            n = sum(cnt.values())
            lines.append(f"| {g} | {integ} | {n} | " + " | ".join(str(cnt.get(c, 0) or "") for c in present) + " |")
    tot = result["counts"]["total"]
    lines.append(f"| **all** | | {len(rows)} | " + " | ".join(f"**{tot.get(c, 0)}**" for c in present) + " |")
    lines.append("")
    for g in result["suite"]["groups"]:
        grows = [r for r in rows if r["group"] == g["name"]]
        if not grows:
            continue
        lines += [f"## {g['name']}", ""]
        if g.get("description"):
            lines += [g["description"], ""]
        lines += _group_tables(g, grows)
        lines += _failure_examples(grows)
    notes = result["suite"].get("notes") or []
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines) + "\n"


def _group_tables(g: dict, rows: list[dict]) -> list[str]:
    table = g.get("table") or {}
    if table.get("list"):
        out = ["| run | outcome | step | message |", "|---|---|---|---|"]
        for r in rows:
            msg = r["message"] if len(r["message"]) < 200 else r["message"][:197] + "..."
            bits = " ".join(f"{path_name(k)}={json.dumps(v) if isinstance(v, dict) else _value(v)}"
                            for k, v in r["point"].items()) or "-"
            out.append(f"| {_mdcell(bits)} | {r['classification']} | {r['first_bad_step'] or ''} | {_mdcell(msg)} |")
        return out + [""]
    swept = list(dict.fromkeys(k for r in rows for k in r["point"]))
    cols = [c for c in table.get("columns", []) if c in swept] or swept[-1:]
    rws = [c for c in table.get("rows", []) if c in swept and c not in cols]
    split = [c for c in table.get("split", ["integrator"]) if c in swept and c not in cols and c not in rws]
    title = ""
    rest = [c for c in swept if c not in cols and c not in rws and c not in split]
    rws = rws + rest
    out = []

    def key(r, paths):
        return tuple(json.dumps(r["point"].get(p), sort_keys=True) for p in paths)

    def cell(r):
        c = CODES[r["classification"]]
        return c if r["first_bad_step"] is None or c == "." else f"{c}{r['first_bad_step']}"

    for sk in dict.fromkeys(key(r, split) for r in rows):
        sub = [r for r in rows if key(r, split) == sk]
        if split:
            title = ", ".join(f"{path_name(p)} = {_value(json.loads(x))}" for p, x in zip(split, sk))
            out += [f"**{title}**", ""]
        ckeys = list(dict.fromkeys(key(r, cols) for r in sub))
        rkeys = list(dict.fromkeys(key(r, rws) for r in sub))
        head = [" ".join(f"{path_name(p)}={_value(json.loads(x))}" for p, x in zip(cols, ck)
                         if json.loads(x) is not None)
                for ck in ckeys]
        out.append("| " + (", ".join(path_name(p) for p in rws) or "run") + " | " + " | ".join(head) + " |")
        out.append("|---|" + "---|" * len(ckeys))
        grid = {(key(r, rws), key(r, cols)): r for r in sub}
        for rk in rkeys:
            name = ", ".join("-" if json.loads(x) is None else _value(json.loads(x)) for x in rk) or "-"
            cells = []
            for ck in ckeys:
                r = grid.get((rk, ck))
                cells.append(cell(r) if r else "")
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        out.append("")
        for metric in table.get("metrics", []):
            out += [f"`{metric}`" + (f" ({title})" if split else "") + ":", ""]
            out.append("| " + (", ".join(path_name(p) for p in rws) or "run") + " | " + " | ".join(head) + " |")
            out.append("|---|" + "---|" * len(ckeys))
            for rk in rkeys:
                name = ", ".join("-" if json.loads(x) is None else _value(json.loads(x)) for x in rk) or "-"
                cells = []
                for ck in ckeys:
                    r = grid.get((rk, ck))
                    v = None if r is None else r.get(metric)
                    cells.append("" if v is None else f"{v:.2g}")
                out.append(f"| {name} | " + " | ".join(cells) + " |")
            out.append("")
    return out


def _failure_examples(rows: list[dict], per_kind: int = 2) -> list[str]:
    bad = [r for r in rows if r["classification"] != "stable"]
    if not bad:
        return ["Every run stable.", ""]
    out = ["First failures, at most two per integrator and outcome (the CSV and JSON list every run):", ""]
    seen: dict[tuple, int] = {}
    for r in bad:
        k = (r["integrator"], r["classification"])
        if seen.get(k, 0) >= per_kind:
            continue
        seen[k] = seen.get(k, 0) + 1
        msg = r["message"] if len(r["message"]) < 300 else r["message"][:297] + "..."
        out.append(f"- {_mdcell(_label(r))}: **{r['classification']}** at step {r['first_bad_step']}"
                   + (f" (t = {r['t_bad']:.4g} s)" if isinstance(r.get("t_bad"), float) else "")
                   + f": {_mdcell(msg)}")
    out.append("")
    return out


# ---------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m smem_core.bench.stress", description=__doc__.split("\n\n")[0])
    ap.add_argument("suite", help="stress suite JSON (e.g. benchmarks/suites/stress.json)")
    ap.add_argument("--out", default="benchmarks/results/stress", help="results folder")
    ap.add_argument("--workers", type=int, default=None,
                    help="worker processes (0: run in this process, no hard timeout); default the suite's, or 2")
    ap.add_argument("--only", default=None, help="only the runs whose label contains this text (or this group)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    # through the package module, so worker processes find the functions they run by their module name
    from smem_core.bench.stress import StressSuiteError, run_stress

    try:
        result = run_stress(args.suite, args.out, workers=args.workers, only=args.only, quiet=args.quiet)
    except StressSuiteError as exc:
        print(f"stress: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"out": str(Path(args.out)), "runs": len(result["rows"]), "counts": result["counts"]["total"],
                      "wall_s": round(result["wall_s"], 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
