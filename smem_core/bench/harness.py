"""Running a suite: every sweep point built and measured, the FEM peers solved, results written.

For each configuration (the base scene with one sweep point applied):

1. ``warmup`` untimed runs (taichi compiles its kernels on first use), then
   ``repeats`` timed runs, each a build up to the level the measures need
   followed by the measures (their solves are timed too); every stage's
   seconds are the median over the repeats (the minimum is kept too), the
   peak resident memory is taken over the timed runs, the values are those
   of the last one;
2. with ``steps`` > 0, the ``steps`` measure and a time integrator, time
   steps are timed one by one (median and interquartile range);
3. the reference turns values into errors; the suite's ``error`` is the
   one plotted, against time, with the Pareto front marked.

A configuration that fails (an input error, a stage that is not available
yet) is recorded with its message and the run goes on. Time and error
ratios are taken against the suite's ``baseline`` partner of each
configuration (the same point with the baseline's paths set), measured in
the same run, or against the first configuration when the suite names none.
"""
from __future__ import annotations

import contextlib
import copy
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SmemError
from . import report
from .environment import PeakMemory, environment, limit_threads
from .measures import (FREQUENCIES, MEASURES, BaselineReference, CantileverReference, PeerReference, level_of,
                       make_reference)
from .suites import Suite, load_suite, swept_paths
from .sweep import apply_point, format_value, get_path, label, matches


# ---------------------------------------------------------------------- building
def _load(scene: dict, scene_dir: Path):
    from ..scene import load_scene

    with contextlib.chdir(scene_dir):
        return load_scene(scene)


def build_level(scene: dict, scene_dir: Path, level: str) -> tuple[dict, dict]:
    """Build a configuration up to ``level``; returns ``(artefacts, seconds per stage)``."""
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    sc = _load(scene, scene_dir)
    if level == "quadrature":
        from ..kernels.scene_mesh import scene_mesh

        model = sc.stage("geometry").load()
        seconds["geometry"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        mesh = scene_mesh(model, int(sc.get("tessellation.resolution")))
        caster = mesh.caster()
        seconds["tessellation"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        quad = sc.stage("quadrature").build(model, caster, mesh=mesh)
        seconds["quadrature"] = time.perf_counter() - t0
        seconds["total"] = float(sum(seconds.values()))
        return {"scene": sc, "model": model, "quadrature": quad}, seconds
    from ..pipeline import build

    kin = build(sc)
    wall = time.perf_counter() - t0
    seconds.update({k: float(v) for k, v in kin.timings.items() if k != "total"})
    seconds["load"] = max(wall - float(kin.timings.get("total", 0.0)), 0.0)  # scene, geometry
    art: dict[str, Any] = {"scene": sc, "model": kin.model, "kin": kin}
    if level == "mechanics":
        from .mechanics import prepare

        art["mechanics"] = prepare(sc, kin)
        seconds.update(art["mechanics"].seconds)
    seconds["total"] = float(sum(v for k, v in seconds.items() if k != "total"))
    return art, seconds


def _sizes(art: dict) -> dict:
    out: dict[str, Any] = {}
    model = art.get("model")
    if model is not None:
        out["parts"] = len(model.parts)
        out["dofs"] = int(model.n_dofs)
    quad = art["kin"].quadrature if "kin" in art else art.get("quadrature")
    if quad is not None:
        out["quadrature_points"] = len(quad)
    if "mechanics" in art:
        out["free_dofs"] = int(art["mechanics"].system.n_free_dofs)
    return out


def _stats(samples: list[float]) -> dict:
    a = np.asarray(samples, dtype=float)
    q25, q50, q75 = np.percentile(a, [25, 50, 75])
    return {"median": float(q50), "p25": float(q25), "p75": float(q75), "iqr": float(q75 - q25),
            "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}


# ---------------------------------------------------------------------- one configuration
def run_configuration(suite: Suite, point: dict, *, repeats: int, warmup: int, reference) -> tuple[dict, dict]:
    """Measure one configuration; returns ``(row, arrays)`` (arrays for baseline comparisons)."""
    scene = apply_point(suite.scene, point)
    names = suite.get("measures")
    level = level_of(names)
    row: dict[str, Any] = {"kind": "smem", "label": label(point), "point": point, "status": "ok"}
    arrays: dict = {}
    try:
        for _ in range(warmup):
            art, _sec = build_level(scene, suite.scene_dir, level)
            _measure(art, names)
        runs = []
        with PeakMemory() as mem:
            for _ in range(repeats):
                art, sec = build_level(scene, suite.scene_dir, level)
                values, arrays = _measure(art, names)
                if "mechanics" in art:
                    sec.update(art["mechanics"].measure_seconds)
                for key, solve in (("static", "static_solve"), ("modal", "eigen_solve")):
                    if solve in sec:
                        sec[key] = sec["total"] + sec[solve]
                runs.append(sec)
            if "steps" in names and int(suite.get("steps")) > 0 and art["mechanics"].steps_in_time:
                row["step"] = _time_steps(art, int(suite.get("steps")), int(suite.get("step_repeats")))
        row["memory"] = {"peak_mib": mem.peak_mib, "increase_mib": mem.increase_mib}
        keys = list(runs[0])
        row["seconds"] = {k: statistics.median(r[k] for r in runs) for k in keys}
        if repeats > 1:
            row["seconds_min"] = {k: min(r[k] for r in runs) for k in keys}
        row["sizes"] = _sizes(art)
        row["values"] = values
        resolved = art["scene"].data
        row["settings"] = {path: get_path(resolved, path) for path in swept_paths(suite)}
        row["errors"] = reference.errors(values, resolved)
        row["_scene"] = resolved
    except SmemError as exc:
        row["status"] = "failed"
        row["message"] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    except ImportError as exc:
        row["status"] = "failed"
        row["message"] = f"not available: {exc}"
    return row, arrays


def _measure(art: dict, names: list[str]) -> tuple[dict, dict]:
    values: dict[str, Any] = {}
    arrays: dict = {}
    for name in names:
        v, arr = MEASURES[name].compute(art)
        values.update(v)
        arrays.update(arr)
    return values, arrays


def _time_steps(art: dict, steps: int, step_repeats: int) -> dict:
    mech = art["mechanics"]
    samples = []
    for _ in range(step_repeats):
        mech.reset()
        mech.step()  # first step: kernel compilation and factorisations, not timed
        for _ in range(steps):
            t0 = time.perf_counter()
            mech.step()
            samples.append(time.perf_counter() - t0)
    return {**_stats(samples), "info": mech.info()}


# ---------------------------------------------------------------------- peers
def _squeeze_displacement(suite: Suite, sc) -> np.ndarray:
    """The top plate's displacement [m] of a squeezed-ball scene: its one ``prescribed_translation`` at the end of
    a static solve (pseudo-time 1); the scene must have no loads."""
    from ..simulation import LENGTH_UNITS

    if sc.get("loads"):
        raise SmemError(f"{suite.source}: the squeezed-sphere P2 peer solves the plates' displacement alone; the base "
                        "scene has loads")
    moving = [i for i, bc in enumerate(sc.get("boundary_conditions") or []) if bc.get("type") == "prescribed_translation"]
    if len(moving) != 1:
        raise SmemError(f"{suite.source}: the squeezed-sphere P2 peer needs exactly one prescribed_translation (the "
                        f"top plate) in the base scene's boundary_conditions, got {len(moving)}")
    stage = sc.stage("boundary_conditions", moving[0])
    return np.asarray(stage.displacement(1.0)[0], dtype=float) * LENGTH_UNITS[sc.get("length_unit")]


def _curved_peer(suite: Suite, spec: dict) -> tuple[list[dict], dict]:
    """P2 tetrahedra on curved gmsh meshes of the base scene's cylinder, tube, torus arc or squeezed truncated
    sphere (:mod:`.fem_solids`), one row per element size ``spec["sizes"]`` [m], and the Richardson extrapolation
    of each answer in the size."""
    from . import fem_peer, fem_solids

    geo = suite.scene.get("geometry") or {}
    kind = geo.get("type")
    wanted = {"torus_arc": ("torus_arc",), "squeezed_sphere": ("truncated_sphere",)}.get(spec.get("problem"),
                                                                                        ("cylinder", "tube"))
    if kind not in wanted:
        raise SmemError(f"{suite.source}: peer problem {spec.get('problem')!r} needs a {' or '.join(wanted)} geometry "
                        f"in the base scene, got {kind!r}")
    sc = _load(suite.scene, suite.scene_dir)  # the base scene with its defaults filled
    geo = sc.get("geometry")
    mat = (sc.get("materials") or [{}])[0]
    if kind == "truncated_sphere":
        d = _squeeze_displacement(suite, sc)
        material = (float(mat["youngs_modulus"]), float(mat["poisson_ratio"]), float(mat["density"]))

        def solve(h):
            return fem_solids.solve_squeezed_sphere(float(geo["radius"]), float(geo["half_height"]), d, *material, h,
                                                    modal=bool(spec.get("modal", True)))

        return _peer_rows(solve, spec)
    loads = sc.get("loads")
    gravity = sc.registry.get("load", "gravity").params["acceleration"].default  # the scene has no load
    acc = np.asarray(loads[0].get("acceleration", gravity) if loads else gravity, dtype=float)
    g = float(np.linalg.norm(acc))
    down = np.array([0.0, 0.0, -1.0]) if kind == "torus_arc" else np.array([0.0, -1.0, 0.0])
    if not np.allclose(acc, g * down, rtol=0.0, atol=1e-12 * max(g, 1.0)):
        raise SmemError(f"{suite.source}: the curved P2 peer of a {kind} solves gravity along {down.tolist()}; the "
                        f"base scene's first load has acceleration {acc.tolist()}")
    material = (float(mat["youngs_modulus"]), float(mat["poisson_ratio"]), float(mat["density"]), g)
    if kind == "torus_arc":
        def solve(h):
            return fem_solids.solve_torus_arc(float(geo["major"]), float(geo["minor"]), float(geo["angle"]), *material,
                                              h, modal=bool(spec.get("modal", True)))
    else:
        tube = kind == "tube"
        radius = float(geo["outer"] if tube else geo["radius"])
        inner = float(geo["inner"]) if tube else 0.0

        def solve(h):
            return fem_solids.solve_cylinder(radius, float(geo["height"]), *material, h,
                                             modal=bool(spec.get("modal", True)), inner=inner)
    return _peer_rows(solve, spec)


def _peer_rows(solve, spec: dict) -> tuple[list[dict], dict]:
    """One row per element size of ``spec["sizes"]`` from ``solve(h)`` (a :class:`fem_solids.SolidResult`), and the
    Richardson extrapolation of each answer (unless ``spec["extrapolate"]`` is false)."""
    from . import fem_peer

    series = "FEM P2 curved"
    rows, answers, sizes = [], {}, []
    for h in spec["sizes"]:
        with PeakMemory() as mem:
            res = solve(float(h))
        secs = dict(res.seconds)
        secs["total"] = secs.get("static", 0.0) + secs.get("eigen_solve", 0.0)
        values = {"end_deflection": res.end_deflection, "reaction_force": res.reaction_force,
                  "first_frequency": res.first_frequency,
                  "second_frequency": res.second_frequency, "third_frequency": res.third_frequency,
                  "volume": res.volume}
        rows.append({"kind": "peer", "series": series, "label": f"{series} h={h:g}", "point": {}, "status": "ok",
                     "seconds": secs, "memory": {"peak_mib": mem.peak_mib, "increase_mib": mem.increase_mib},
                     "sizes": {"dofs": res.dofs, "tetrahedra": res.tetrahedra, "h": res.h}, "values": values})
        for key in ("end_deflection", "reaction_force", *FREQUENCIES):
            if values[key] is not None:
                answers.setdefault(key, []).append(values[key])
        sizes.append(float(h))
    extrap = {}
    if spec.get("extrapolate", True) and len(sizes) >= 3:
        extrap[series] = {key: fem_peer.richardson(vals, sizes) for key, vals in answers.items()}
    return rows, extrap


# ---------------------------------------------------------------------- peers on the cantilever
def run_peers(suite: Suite, reference, *, repeats_default: int = 1) -> tuple[list[dict], dict]:
    """The suite's FEM peers (on the cantilever of the base scene); rows and Richardson extrapolations."""
    from . import fem_peer
    from .references import Cantilever

    rows: list[dict] = []
    extrap: dict = {}
    if not suite.get("peers"):
        return rows, extrap
    beam = None
    for spec in suite.get("peers"):
        element = spec["element"]
        problem = spec.get("problem", "cantilever")
        if problem in ("cylinder", "torus_arc", "squeezed_sphere"):
            row_list, ex = _curved_peer(suite, spec)
            rows += row_list
            extrap.update(ex)
            continue
        if beam is None:
            beam = Cantilever.from_scene(suite.scene) if suite.scene.get("geometry") else Cantilever()
        series = f"FEM {element}"
        answers: dict[str, list] = {}
        sizes = []
        for div in spec["divisions"]:
            row: dict[str, Any] = {"kind": "peer", "series": series, "label": f"{series} {div[0]}x{div[1]}x{div[2]}",
                                   "point": {}, "status": "ok"}
            runs = []
            with PeakMemory() as mem:
                for _ in range(int(spec.get("repeats", repeats_default))):
                    if problem == "twist":
                        angle = float((suite.get("reference") or {}).get("twist_angle", 0.01))
                        runs.append(fem_peer.solve_twist(beam, element, div, angle))
                    else:
                        runs.append(fem_peer.solve_cantilever(beam, element, div, modal=bool(spec.get("modal", True))))
            best = runs[-1]
            secs = {k: statistics.median(r.seconds[k] for r in runs) for k in best.seconds}
            secs["total"] = secs.get("static", 0.0) + secs.get("eigen_solve", 0.0)
            if problem == "twist":
                values = {"twist_energy": best.twist_energy}
            else:
                values = {"tip_deflection": best.tip_deflection, "tip_deflection_mean": best.tip_deflection_mean,
                          "first_frequency": best.first_frequency, "second_frequency": best.second_frequency,
                          "third_frequency": best.third_frequency}
            row.update({
                "seconds": secs,
                "memory": {"peak_mib": mem.peak_mib, "increase_mib": mem.increase_mib},
                "sizes": {"dofs": best.dofs, "free_dofs": best.free_dofs, "tetrahedra": best.tetrahedra,
                          "divisions": list(best.divisions)},
                "values": values,
            })
            rows.append(row)
            for key, val in values.items():
                if key != "tip_deflection_mean":
                    answers.setdefault(key, []).append(val)
            sizes.append(beam.length / best.divisions[0])
        if spec.get("extrapolate", True):
            extrap[series] = {key: fem_peer.richardson(vals, sizes) for key, vals in answers.items()
                              if all(v is not None for v in vals)}
    if isinstance(reference, PeerReference):
        p2 = extrap.get("FEM P2 curved", {})
        for key in reference.config:
            val = p2.get(key, {}).get("value")
            if val is None:
                finest = [r for r in rows if r["series"] == "FEM P2 curved" and key in r["values"]]
                val = finest[-1]["values"][key] if finest else None
            reference.peer_values[key] = val
    if isinstance(reference, CantileverReference):
        p2 = extrap.get("FEM P2", {})
        for key in ("tip_deflection", *FREQUENCIES, "twist_energy"):
            val = p2.get(key, {}).get("value")
            if val is None:  # no extrapolation: the finest P2 answer
                finest = [r for r in rows if r["series"] == "FEM P2" and key in r["values"]]
                val = finest[-1]["values"][key] if finest else None
            reference.peer_values[key] = val
    for row in rows:
        row["errors"] = reference.errors(row["values"], suite.scene) if suite.scene.get("geometry") else {}
    return rows, extrap


# ---------------------------------------------------------------------- the suite
def _configuration_task(job: tuple) -> tuple[dict, dict]:
    """One configuration as an executor task (:mod:`smem_core.batch`): the row records where it ran."""
    from ..batch import _TASK_LOCK, machine_record
    from ..runtime import ensure_taichi

    suite, point, reps, warm, reference = job
    with _TASK_LOCK:  # taichi runs one kernel stream per process
        ensure_taichi()
        row, arrays = run_configuration(suite, point, repeats=reps, warmup=warm, reference=reference)
    row["machine"] = machine_record()
    return row, arrays


def run_suite(source, out_dir: str | Path, *, threads: int | None = None, repeats: int | None = None,
              warmup: int | None = None, peers: bool = True, plots: bool = True, only: str | None = None,
              log=print, executor=None) -> dict:
    """Run a suite (file path, dict or :class:`Suite`) and write its results into ``out_dir``.

    threads: taichi and BLAS threads (default: the suite's ``threads``, 2, and ``blas_threads``, the same);
    repeats/warmup override the suite's;
    only: run the configurations whose label contains this text;
    executor: runs the configurations (:mod:`smem_core.batch`; default serial, in this process, one
    after another; a Dask executor runs them as tasks on its workers, each with the workers' threads,
    so their times are those of a worker). Each row records its ``machine`` (hostname, pid, worker).
    Returns the result dict (also written as ``results.json``).
    """
    suite = source if isinstance(source, Suite) else load_suite(source)
    # taichi's threads take effect when it starts (first suite of a process); BLAS's at once
    limit_threads(int(threads or suite.get("threads")), threads or suite.get("blas_threads"), override=True)
    from ..runtime import ensure_taichi

    ensure_taichi()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    reps = int(repeats or suite.get("repeats"))
    warm = int(suite.get("warmup") if warmup is None else warmup)
    reference = make_reference(suite.get("reference"))
    t_start = time.perf_counter()
    env = environment()

    peer_rows, extrap = [], {}
    if peers and suite.get("peers"):
        log(f"{suite.name}: FEM peers")
        peer_rows, extrap = run_peers(suite, reference)

    points = [p for p in suite.points if only is None or only in label(p)] if suite.get("measures") else []
    from ..batch import SerialExecutor

    executor = executor or SerialExecutor()
    rows, arrays = [None] * len(points), [None] * len(points)
    jobs = [(suite, point, reps, warm, reference) for point in points]
    if executor.name == "serial":  # one after another: say which before it runs
        for i, point in enumerate(points):
            log(f"{suite.name}: [{i + 1}/{len(points)}] {label(point)}")
            rows[i], arrays[i] = _configuration_task(jobs[i])
            if rows[i]["status"] != "ok":
                log(f"    {rows[i]['status']}: {rows[i].get('message')}")
    else:
        log(f"{suite.name}: {len(points)} configurations on {executor.name}")
        for done, (i, (row, arr)) in enumerate(executor.map(_configuration_task, jobs,
                                                              keys=[f"{suite.name}-{i}" for i in range(len(jobs))])):
            rows[i], arrays[i] = row, arr
            log(f"{suite.name}: [{done + 1}/{len(points)}] {label(points[i])}: {row['status']} on "
                f"{row['machine']['hostname']}:{row['machine']['pid']}"
                + (f" ({row.get('message')})" if row["status"] != "ok" else ""))
    env["executor"] = executor.describe()

    if isinstance(reference, BaselineReference):
        where = reference.setting("where")
        for row, arr in zip(rows, arrays):
            partner = _partner(rows, row, where)
            if row["status"] == "ok" and partner is not None and partner["status"] == "ok":
                row["errors"].update(BaselineReference.compare(arr, arrays[rows.index(partner)]))
    error_name = suite.get("error")
    for row in rows + peer_rows:
        if row["status"] == "ok":
            e = row.get("errors", {}).get(error_name) if error_name else None
            row["error"] = None if e is None else float(e)
    _ratios(rows, suite.get("baseline"), suite.get("time"))
    _peer_ratios(rows, peer_rows, suite.get("time"))
    all_rows = rows + peer_rows
    _mark_pareto(all_rows, suite)

    ref_summary = {"type": reference.type}
    ok = [r for r in rows if r["status"] == "ok"]
    try:
        ref_summary = reference.summary(ok[0]["_scene"] if ok else suite.scene)
    except (SmemError, KeyError, ValueError) as exc:
        ref_summary["note"] = str(exc)
    for row in rows:
        row.pop("_scene", None)

    result = {
        "suite": suite.name,
        "source": suite.source,
        "description": suite.get("description"),
        "measures": suite.get("measures"),
        "error": error_name,
        "time": suite.get("time"),
        "baseline": suite.get("baseline"),
        "repeats": reps,
        "warmup": warm,
        "steps": suite.get("steps"),
        "reference": ref_summary,
        "environment": env,
        "rows": rows,
        "peers": peer_rows,
        "peer_extrapolation": extrap,
        "notes": suite.get("notes"),
        "table": suite.get("table"),
        "wall_seconds": time.perf_counter() - t_start,
    }
    if hasattr(os, "getloadavg"):
        env["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    write_results(result, out, suite.get("plots"), plots=plots)
    return result


def _partner(rows: list[dict], row: dict, where: dict | None) -> dict | None:
    if not where:
        return None
    target = {**row["point"], **where}
    for other in rows:
        if matches(other["point"], target) and set(other["point"]) == set(target):
            return other
    return None


def _time_of(row: dict, key: str) -> float | None:
    v = report._number(report.get(row, key))
    return v if np.isfinite(v) else None


def _ratios(rows: list[dict], baseline: dict | None, time_key: str) -> None:
    first = next((r for r in rows if r["status"] == "ok"), None)
    for row in rows:
        if row["status"] != "ok":
            continue
        base = _partner(rows, row, baseline) if baseline else first
        if base is None or base["status"] != "ok":
            continue
        ratio = {"baseline": base["label"]}
        t, tb = _time_of(row, time_key), _time_of(base, time_key)
        if t and tb:
            ratio["time"] = t / tb
        e, eb = row.get("error"), base.get("error")
        if e is not None and eb:
            ratio["error"] = e / eb
        row["ratio"] = ratio


def _peer_ratios(rows: list[dict], peers: list[dict], time_key: str) -> None:
    """``ratio.peer_time``: a row's time over that of the fastest FEM peer at least as accurate (same run),
    with ``ratio.peer`` naming it; absent when no peer is."""
    ok = [p for p in peers if p["status"] == "ok" and p.get("error") is not None and _time_of(p, time_key)]
    for row in rows:
        e, t = row.get("error"), _time_of(row, time_key) if row["status"] == "ok" else None
        if e is None or not t:
            continue
        better = [p for p in ok if p["error"] <= e]
        if better:
            best = min(better, key=lambda p: _time_of(p, time_key))
            row.setdefault("ratio", {}).update({"peer": best["label"], "peer_time": t / _time_of(best, time_key)})


def _mark_pareto(rows: list[dict], suite: Suite) -> None:
    """``pareto`` on each row: on the front of (the suite's ``time`` key, error) among the rows of its group.

    Groups: the values of the suite's ``pareto_group`` sweep path (rows solving different problems,
    such as different solids, are not compared), the FEM peers joining the group of the base scene's
    value; without ``pareto_group``, all rows (smem and peers) together.
    """
    by = suite.get("pareto_group")
    groups: dict[str, list[dict]] = {}
    for r in rows:
        key = json.dumps(report.get(r, by) if by and r.get("kind") != "peer" else _base_value(suite, by),
                         sort_keys=True)
        groups.setdefault(key, []).append(r)
    for members in groups.values():
        xs = np.array([report._number(report.get(r, suite.get("time"))) if r["status"] == "ok" else np.nan
                       for r in members])
        ys = np.array([report._number(r.get("error")) if r["status"] == "ok" else np.nan for r in members])
        front = report.pareto_front(xs, ys)
        for r, f in zip(members, front):
            r["pareto"] = bool(f) if np.isfinite(ys).any() else None


def _base_value(suite: Suite, by: str | None):
    return get_path(suite.scene, by) if by else None


def write_results(result: dict, out: Path, plot_specs: list[dict] | None, *, plots: bool = True) -> list[str]:
    """``results.json``, ``results.csv``, ``results.md`` and the PNG plots into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = result["rows"] + result.get("peers", [])
    names: list[str] = []
    if plots:
        specs = copy.deepcopy(plot_specs) or []
        if not specs and result.get("error"):
            specs = [{"name": "error_vs_time", "x": "seconds.total", "y": "error"}]
        for i, spec in enumerate(specs):
            name = spec.get("name") or f"plot_{i}"
            for suffix, subset in _facets(rows, spec.get("facet")):
                sub = dict(spec)
                sub.setdefault("title", f"{result['suite']}: {name}{' ' + suffix if suffix else ''}")
                fname = f"{name}{'_' + suffix if suffix else ''}.png"
                if report.plot(out / fname, subset, sub):
                    names.append(fname)
    result["plots"] = names
    report.write_json(out / "results.json", result)
    report.write_csv(out / "results.csv", rows)
    report.write_markdown(out / "results.md", result, names)
    return names


def _facets(rows: list[dict], facet: str | None) -> list[tuple[str, list[dict]]]:
    """``[(suffix, rows)]``: one entry per distinct value of the sweep path ``facet`` (peers in every one)."""
    if not facet:
        return [("", rows)]
    values: dict[str, Any] = {}
    for r in rows:
        if r.get("kind") != "peer":
            values.setdefault(json.dumps(report.get(r, facet), sort_keys=True), report.get(r, facet))
    out = []
    for key, value in values.items():
        text = value["type"] if isinstance(value, dict) and "type" in value else format_value(value)
        suffix = "".join(c if c.isalnum() or c in "-_." else "_" for c in text)
        subset = [r for r in rows if r.get("kind") == "peer" or json.dumps(report.get(r, facet), sort_keys=True) == key]
        out.append((suffix, subset))
    return out


__all__ = ["run_suite", "run_configuration", "run_peers", "build_level", "write_results"]

