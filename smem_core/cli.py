"""The ``smem`` command line.

Every command exits with status 0 on success and 2 on bad input (the message
names the file, JSON path or part); ``--debug`` shows the traceback instead.
``smem run`` exits with 3 when the run diverged (a monitor limit was broken)
and with 130 when it was stopped by Ctrl-C or SIGTERM.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from . import __version__
from .errors import SmemError


def _cmd_plugins(args) -> int:
    from .plugin_host import default_host

    host, registry = default_host()
    infos = host.plugins(registry)
    if args.json:
        print(json.dumps([vars(i) for i in infos], indent=2))
        return 0
    for info in infos:
        origin = "built-in" if info.builtin else (info.distribution or "registered by hand")
        print(f"{info.name} {info.version} ({origin})")
        for stage in info.stages:
            kind, name = stage.split(":")
            cls = registry.get(kind, name)
            flag = "" if cls.available else "  [not available yet]"
            print(f"    {kind:<20} {name:<26} {cls.doc()}{flag}")
    return 0


def _cmd_schema(args) -> int:
    from .plugin_host import get_registry
    from .scene_docs import scene_markdown, scene_schema

    registry = get_registry()
    if args.markdown:
        sys.stdout.write(scene_markdown(registry))
    else:
        print(json.dumps(scene_schema(registry), indent=2))
    return 0


def _cmd_validate(args) -> int:
    from .scene import load_scene

    scene = load_scene(args.scene)
    pending = scene.unavailable()
    if pending:
        lines = [f"{scene.source}: {path}: {cls.kind} \"{cls.type}\" is not available yet ({cls.pending_reason})"
                 for path, cls in pending]
        raise SmemError("\n".join(lines) + "\nthe scene is valid but cannot be run with this version")
    from . import preflight

    # the sizes a run would refuse before building anything (generator counts, refinement), body by body
    for body in scene.body_scenes():
        with body.naming_errors():
            preflight.check_scene(body)
    if scene.multibody:
        names = ", ".join(b["name"] for b in scene.data["bodies"])
        print(f"{scene.source}: valid ({len(scene.data['bodies'])} bodies: {names})")
        return 0
    print(f"{scene.source}: valid")
    return 0


def _model_summary(model) -> dict:
    import numpy as np

    from .stages.geometry import local_origin

    origin = np.asarray(model.origin, dtype=float) + local_origin(model)  # a model file: where a scene would put it
    model = model.in_scene_coordinates()
    degrees: dict[str, int] = {}
    families: dict[str, int] = {}
    for part in model.parts:
        d = part.describe()
        families[d["family"]] = families.get(d["family"], 0) + 1
        if "degrees" in d:
            key = "x".join(str(x) for x in d["degrees"])
            degrees[key] = degrees.get(key, 0) + 1
    return {
        "source": model.source,
        "parts": len(model.parts),
        "families": families,
        "degrees": degrees,
        "control_points": model.n_control_points,
        "dofs": model.n_dofs,
        "length_unit": model.length_unit,
        "bounding_box": model.bounding_box().tolist(),
        "local_origin": origin.tolist(),
        "warnings": list(model.warnings),
    }


def _quadrature_choice(q: dict) -> dict:
    """What the quadrature stage chose, from its report: rule, ray axis (and why), grid, point count."""
    axis_why = None
    if "grazing_area" in q:
        axis_why = ("least surface grazing the rays (grazing area x, y, z: "
                    + ", ".join(f"{g:.3g}" for g in q["grazing_area"]) + ")")
    out = {k: q[k] for k in ("type", "axis", "grid", "cells", "points") if k in q}
    out["axis_reason"] = q.get("axis_reason", axis_why)
    # any other reason the stage gives for its choices (grid density, moment fit)
    out.update({k: q[k] for k in q if (k.endswith("_reason") or k.endswith("_source") or k == "reason")
                and k != "axis_reason"})
    if "moment_fit" in q:
        out["moment_fit"] = q["moment_fit"]
    return out


def _weights_choice(w: dict) -> dict:
    """The cutoff the weights stage chose, where it came from, and the parts that got a wider one."""
    return {"scheme": w.get("scheme"), "cutoff": w.get("cutoff"), "cutoff_source": w.get("cutoff_source"),
            "widened_parts": list(w.get("widened_parts", []))}


def _kinematics_summary(scene, model) -> dict:
    """Preprocess a scene (quadrature, weights, origins, fits) and report what was found."""
    from .pipeline import build_scene_model
    from .runtime import ensure_taichi

    ensure_taichi()
    print("smem: preprocessing ...", file=sys.stderr, flush=True)
    km = build_scene_model(scene, model)
    r = km.report
    return {
        "quadrature_choice": _quadrature_choice(r.get("quadrature", {})),
        "weights_choice": _weights_choice(r.get("weight_field", {})),
        "quadrature_points": int(len(km.quadrature_points)),
        "volume": float(km.quadrature_volumes.sum()),
        "unmatched_rays": r.get("unmatched_rays"),
        "weight_sparsity": float(r["weight_sparsity"]),
        "fallback_points": int(r["fallback_points"]),
        "origins": km.origins.n_origins,
        "open_parts": r["open_parts"],
        "open_edges": r["open_edges"],
        "seconds": {k: round(float(v), 4) for k, v in km.timings.items()},
    }


def _print_model_info(info: dict, head: str = "") -> None:
    """The lines of ``smem info`` about one model (and its preprocessing, when it ran)."""
    print(f"{head}{info['source']}")
    print(f"  parts                  {info['parts']}  ({', '.join(f'{n} {f}' for f, n in info['families'].items())})")
    if info["degrees"]:
        print(f"  degrees                {', '.join(f'{n} of {d}' for d, n in sorted(info['degrees'].items()))}")
    print(f"  control points         {info['control_points']}")
    print(f"  DOFs                   {info['dofs']}")
    if info.get("refinement"):
        b, a = info["refinement"]["before"], info["refinement"]["after"]
        print(f"  refinement             {b['parts']} parts, {b['dofs']} DOFs before geometry.refine; "
              f"{a['parts']} parts, {a['dofs']} DOFs after")
    from .geometry import unit_label

    unit = info["length_unit"]
    print(f"  length unit            {unit_label(unit)}")
    lo, hi = info["bounding_box"]
    fmt = ".12g" if any(info["local_origin"]) else ".6g"  # far from the origin: the digits that differ
    print(f"  bounding box           [{', '.join(f'{x:{fmt}}' for x in lo)}] .. [{', '.join(f'{x:{fmt}}' for x in hi)}]"
          f" {unit or '(model units)'}")
    if any(info["local_origin"]):
        print(f"  local origin           [{', '.join(f'{x:.15g}' for x in info['local_origin'])}]"
              f" {unit or '(model units)'} (positions are preprocessed and simulated about it)")
    kin = info.get("kinematics")
    if kin:
        volume_unit = f" {unit}^3" if unit else ""
        print(f"  quadrature             {kin['quadrature_points']} points, volume {kin['volume']:.6g}{volume_unit}"
              f" ({kin['unmatched_rays']} rays did not close)")
        qc = kin["quadrature_choice"]
        grid = "x".join(str(n) for n in qc["grid"]) if qc.get("grid") else "?"
        print(f"  quadrature chose       {qc.get('type', '?')}: rays along {qc.get('axis', '?')}"
              f" ({qc.get('axis_reason') or 'the longest extent of the bounding box'}), grid {grid},"
              f" {qc.get('points', kin['quadrature_points'])} points")
        for k, v in qc.items():
            if k.endswith("_reason") and k != "axis_reason" or k.endswith("_source") or k == "reason":
                print(f"    {k:<20} {v}")
        wc = kin["weights_choice"]
        source = {"scene": "given by the scene", "cutoff_scale": "cutoff_scale x median part diagonal",
                  "target_nonzeros": "bisected to target_nonzeros"}.get(wc.get("cutoff_source"), wc.get("cutoff_source"))
        cutoff = f"{wc['cutoff']:.6g}" if isinstance(wc.get("cutoff"), (int, float)) else "?"
        print(f"  weight cutoff          {cutoff}{' ' + unit if unit else ''} ({source})")
        if wc["widened_parts"]:
            print(f"  wider cutoff           {len(wc['widened_parts'])} of the parts, which it left without weight:")
            for w in wc["widened_parts"][:20]:
                print(f"    {w['label']:<30} {w['cutoff']:.6g}")
            if len(wc["widened_parts"]) > 20:
                print(f"    ... and {len(wc['widened_parts']) - 20} more (--json lists all)")
        print(f"  weights                {100 * kin['weight_sparsity']:.1f} % non-zero, {kin['fallback_points']} points"
              " fell back to the nearest part")
        print(f"  origins                {kin['origins']}")
        if kin["open_parts"]:
            print(f"  open parts             {len(kin['open_parts'])} ({kin['open_edges']} open edges)")
        times = ", ".join(f"{k} {v:.3f}" for k, v in kin["seconds"].items())
        print(f"  preprocessing          {times} s")
    for w in info["warnings"]:
        print(f"  warning: {w}")


def _cmd_info(args) -> int:
    from .scene import file_kind

    path = Path(args.path)
    t0 = time.perf_counter()
    if not path.exists():
        raise SmemError(f"{path}: file not found")
    if not path.is_file():  # a FIFO or a device would block the read forever
        raise SmemError(f"{path}: is {file_kind(path)}, not a scene or model file")
    is_scene = False
    if path.suffix.lower() == ".json" and path.exists():
        try:
            is_scene = json.loads(path.read_text(encoding="utf-8")).get("format") != "smem-model"
        except (json.JSONDecodeError, AttributeError, UnicodeDecodeError):
            is_scene = False  # let the model reader report what is wrong with the file
    if is_scene:
        from .scene import load_scene

        from . import preflight

        scene = load_scene(path)
        found = []
        for body in scene.body_scenes():  # a scene without bodies is its own one body
            with body.naming_errors():
                preflight.check_scene(body)  # a generator's parts, before the model is built
                model = body.stage("geometry").load()
            one = _model_summary(model)
            if model.refinement:
                one["refinement"] = model.refinement
            if not args.no_preprocess:
                with body.naming_errors():
                    one["kinematics"] = _kinematics_summary(body, model)
            found.append(one)
        if scene.multibody:
            info = {"source": scene.source, "bodies": [{"name": b.body_name, **one} for b, one in
                                                       zip(scene.body_scenes(), found)]}
        else:
            info = found[0]
        info["scene"] = {
            "source": scene.source,
            "stages": {p: cfg["type"] for p, _slot, cfg in scene.selections()},
            "not_available_yet": [p for p, _cls in scene.unavailable()],
        }
    else:
        from .plugin_host import get_registry

        reader = get_registry().model_reader(path.suffix)
        if reader is None:
            raise SmemError(f"{path}: not a scene or model file; expected a scene .json or one of "
                            f"{', '.join(get_registry().read_suffixes())}")
        model = reader.read_file(path)
        info = _model_summary(model)
    info["seconds"] = round(time.perf_counter() - t0, 3)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    if "bodies" in info:
        print(f"{info['source']}: {len(info['bodies'])} bodies")
        for b in info["bodies"]:
            _print_model_info(b, head=f"body {b['name']}: ")
    else:
        _print_model_info(info)
    if "scene" in info:
        for slot, name in info["scene"]["stages"].items():
            pending = "  (not available yet)" if slot in info["scene"]["not_available_yet"] else ""
            print(f"  {slot:<22} {name}{pending}")
    print(f"  ({info['seconds']:.2f} s)")
    return 0


def _cmd_bench(args) -> int:
    # thread limits go into the environment before numpy, BLAS or taichi load
    from .bench.environment import limit_threads
    from .bench.suites import is_stress_suite, load_suite

    stress, suites = [], []
    for path in args.suite:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            data = None  # load_suite reports what is wrong
        if is_stress_suite(data):
            stress.append((path, data.get("name", Path(path).stem)))
        else:
            suites.append(load_suite(path))
    first = suites[0].data if suites else {}
    limit_threads(args.threads or first.get("threads", 1), first.get("blas_threads"),
                  override=args.threads is not None)
    from .bench.harness import run_suite

    log = (lambda *a: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    from .batch import make_executor

    executor = make_executor(args.executor) if suites else None
    several = len(args.suite) > 1
    results_root = Path(args.out or Path("benchmarks") / "results")

    def folder(name: str) -> Path:
        return Path(args.out) if args.out and not several else results_root / name

    summaries = []
    for path, name in stress:  # the stability stress suites have their own runner
        from .bench.stress import StressSuiteError, run_stress

        out = folder(name)
        try:
            result = run_stress(path, out, only=args.only, quiet=args.quiet)
        except StressSuiteError as exc:
            raise SmemError(str(exc)) from None  # the message names the file
        summaries.append({"suite": name, "out": str(out), "runs": len(result["rows"]),
                          "counts": result["counts"]["total"], "wall_seconds": round(result["wall_s"], 1)})
    try:
        for suite in suites:
            out = folder(suite.name)
            result = run_suite(suite, out, threads=args.threads, repeats=args.repeats, warmup=args.warmup,
                               peers=not args.no_peers, plots=not args.no_plots, only=args.only, log=log,
                               executor=executor)
            summaries.append({"suite": result["suite"], "out": str(out), "configurations": len(result["rows"]),
                              "failed": sum(r["status"] != "ok" for r in result["rows"]),
                              "peers": len(result["peers"]), "wall_seconds": round(result["wall_seconds"], 1),
                              "files": ["results.json", "results.csv", "results.md", *result["plots"]]})
    finally:
        if executor is not None:
            executor.close()
    print(json.dumps(summaries[0] if len(summaries) == 1 else summaries, indent=2))
    return 0


def _cmd_batch(args) -> int:
    from .batch import make_executor, run_batch

    if args.workers is not None and args.workers < 1:
        raise SmemError("--workers: give at least 1 worker")
    log = (lambda *a: None) if args.quiet else (lambda msg: print(f"smem: {msg}", file=sys.stderr, flush=True))
    from .batch import plan_batch

    if args.resume and args.overwrite:
        raise SmemError("--resume and --overwrite: give one of them")
    # bad scenes and occupied folders fail before a cluster starts
    plan_batch(args.scenes, args.out, overwrite=False, resume=args.resume or args.overwrite)
    with make_executor(args.executor, n_workers=args.workers) as executor:
        result = run_batch(args.scenes, args.out, executor, overwrite=args.overwrite, resume=args.resume, log=log)
    print(json.dumps({"out": result["out"], "executor": result["executor"]["type"],
                      "workers": result["executor"]["workers"], "counts": result["counts"],
                      "wall_seconds": round(result["wall_seconds"], 2),
                      "files": ["batch.json", "batch.csv", "batch.md"]}, indent=2))
    failed = [r for r in result["runs"] if r["status"] != "finished"]
    if failed:
        raise SmemError(f"{len(failed)} of {len(result['runs'])} runs did not finish (see {args.out}/batch.md): "
                        + "; ".join(f"{r['name']}: {r.get('message') or r['status']}" for r in failed))
    return 0


def _cmd_run(args) -> int:
    from .simulation import simulate

    result = simulate(args.scene, args.out, resume=args.resume, overwrite=args.overwrite,
                      progress=False if args.no_progress else None)
    st = result.summary.get("step_times_s", {})
    timing = f", median step {1000 * st['median']:.2f} ms" if st.get("count") else ""
    print(f"{result.status}: {result.frames} frames in {result.out}{timing}")
    _print_outputs(result.out)
    return 130 if result.status == "stopped" else 0


def _cmd_cache(args) -> int:
    from . import cache

    if args.action == "clear":
        n, size = cache.clear()
        print(f"removed {n} entries ({size / 1024 ** 2:.1f} MiB) from {cache.cache_dir() / cache.SUBDIR}")
        return 0
    listed = cache.entries()
    limit = cache.cache_max()
    total = sum(e.size for e in listed)
    if args.json:
        print(json.dumps({"folder": str(cache.cache_dir() / cache.SUBDIR), "max_bytes": limit, "bytes": total,
                          "entries": [{"key": e.key, "bytes": e.size, "last_used": e.last_used} for e in listed]},
                         indent=2))
        return 0
    cap = "no limit" if limit is None else f"limit {limit / 1024 ** 2:.1f} MiB (SMEM_CACHE_MAX)"
    print(f"{cache.cache_dir() / cache.SUBDIR}: {len(listed)} entries, {total / 1024 ** 2:.1f} MiB, {cap}")
    for e in listed:
        used = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(e.last_used))
        print(f"  {e.key[:16]}  {e.size / 1024 ** 2:9.2f} MiB  last used {used}")
    return 0


def _print_outputs(out: Path) -> None:
    """Where the run's main files are: those of the whole run and of its last frame."""
    from .output import MANIFEST
    from .stages.writer import headline_files

    files = headline_files(json.loads((Path(out) / MANIFEST).read_text(encoding="utf-8")))
    for rel in files:
        print(f"  {Path(out) / rel}")


def _cmd_profile(args) -> int:
    # thread limits go into the environment before numpy, BLAS or taichi load
    from .bench.environment import limit_threads

    limit_threads(1)
    from .bench import profile
    from .scene import load_scene

    load_scene(args.scene)  # a missing or bad scene is an error here, not a failed profile
    if args.steps < 1 or args.skip_steps < 1:
        raise SmemError("--steps and --skip-steps need at least 1 step")
    result = profile.run_profile([args.scene], args.out, steps=args.steps, skip_steps=args.skip_steps,
                                 with_cprofile=args.out is not None, qp=not args.no_qp, write=False)
    rec, skips = result["profiles"][0], result["skips"][0]
    for r, what in ((rec, "the stage profile"), (skips, "the skip report")):
        if r.get("error"):
            raise SmemError(f"{args.scene}: {what} failed: {r['error']}")
    if args.out is not None:
        profile.write_results(result, args.out)
    if args.json:
        result["profiles"] = [{k: v for k, v in p.items() if k != "cprofile_top"} for p in result["profiles"]]
        print(json.dumps(result, indent=1, default=profile._json_default))
        return 0
    _print_profile(rec, skips)
    if args.out is not None:
        print(f"files: {', '.join(sorted(f.name for f in Path(args.out).iterdir()))} in {args.out}")
    return 0


def _print_profile(rec: dict, skips: dict) -> None:
    """The stage breakdown of a step and the skip report of one scene, as text."""
    from .bench.profile import _fmt_s, _skip_cells

    print(f"{rec['scene']}")
    if "stages" not in rec:
        print(f"  {rec.get('note', 'no step profile')}")
    else:
        n = max(rec["steps"], 1)
        later = rec["later_steps_s"]
        print(f"  {rec['dofs']} DOFs ({rec['free_dofs']} free), {rec['quadrature_points']} points, "
              f"{rec['integrator']}, {'+'.join(rec['materials'])}")
        print(f"  step: {1e3 * rec['step_measured_s']['total'] / n:.3g} ms measured, stages "
              f"{1e3 * rec['stages_sum_s'] / n:.3g} ms (mean of {rec['steps']}); first step "
              f"{1e3 * (rec['first_step_s'] or 0):.3g} ms"
              + (f", later {1e3 * later['mean']:.3g} ms" if later["count"] else ""))
        # the steady state (the steps after the first) where there is one, as results.md
        ms, frac = ("later_ms_per_step", "later_fraction") if later["count"] else ("ms_per_step", "fraction")
        print(f"  {'stage':<20} {'ms/step':>9} {'share':>7} {'calls/step':>11}")
        for name, v in rec["stages"].items():
            share = "" if v.get(frac) is None else f"{100 * v[frac]:.1f} %"
            print(f"  {name:<20} {v[ms]:>9.3g} {share:>7} {v['calls_per_step']:>11.3g}")
        if rec["per_frame"]:
            print("  per frame: " + ", ".join(f"{k} {v['ms_per_frame']:.3g} ms"
                                              for k, v in sorted(rec["per_frame"].items())))
        print("  setup: " + ", ".join(f"{k} {_fmt_s(v)}" for k, v in rec["setup_s"].items()))
    print("skip report (with the skip / without it / saved):")
    for it in skips["items"]:
        _scene, name, applies, w, wo, saved, notes = _skip_cells(skips["scene"], it)
        print(f"  {name:<26} applies: {applies:<3} {w or '-'} / {wo or '-'} / {saved or '-'}")
        if notes:
            print(f"      {notes}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="smem", description="Shape Matching Element Method: NURBS models as elastic solids.")
    parser.add_argument("--version", action="version", version=f"smem {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plugins", help="list the plugins and the stages each provides")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_plugins)

    p = sub.add_parser("schema", help="print the JSON schema of scenes (assembled from the registered stages)")
    p.add_argument("--markdown", action="store_true", help="print the scene reference (docs/scene.md) instead")
    p.set_defaults(func=_cmd_schema)

    p = sub.add_parser("validate", help="check a scene file")
    p.add_argument("scene", help="scene JSON file")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("info", help="summarise a scene or a model file (.igs/.iges/.3dm/.json/mesh)")
    p.add_argument("path", help="scene or model file")
    p.add_argument("--force", action="store_true",
                   help="run even when preflight estimates the grids, parts or memory as too large")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-preprocess", action="store_true",
                   help="for a scene: report the model only, without quadrature, weights and fits")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("run", help="simulate a scene: frames, checkpoints and summary.json in --out")
    p.add_argument("scene", help="scene JSON file")
    p.add_argument("--out", required=True, help="output folder (created; must be empty or hold a previous run)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last complete frame")
    p.add_argument("--overwrite", action="store_true", help="replace a previous run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true",
                   help="run even when preflight estimates the grids, parts or memory as too large")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("cache", help="list or clear the preprocessing cache ($SMEM_CACHE_DIR; size limit "
                                     "$SMEM_CACHE_MAX, least recently used entries evicted)")
    p.add_argument("action", choices=("list", "clear"))
    p.add_argument("--json", action="store_true", help="list: print JSON")
    p.set_defaults(func=_cmd_cache)

    p = sub.add_parser("bench", help="run benchmark suites (benchmarks/suites/*.json) and write their results")
    p.add_argument("suite", nargs="+", help="suite JSON file(s)")
    p.add_argument("--out", help="results folder of one suite; with several, their parent "
                                 "(default: benchmarks/results/<suite name>)")
    p.add_argument("--threads", type=int, help="taichi and BLAS threads (default: the suite's, 2)")
    p.add_argument("--repeats", type=int, help="timed builds per configuration (default: the suite's)")
    p.add_argument("--warmup", type=int, help="untimed builds per configuration before timing (default: the suite's)")
    p.add_argument("--only", help="run only the configurations whose label contains this text")
    p.add_argument("--no-peers", action="store_true", help="skip the FEM peer")
    p.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--executor", default="serial",
                   help="serial (default: one configuration after another here), dask (a local cluster, one "
                        "single-threaded worker per core) or dask=ADDRESS (a Dask scheduler)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("batch", help="run independent scenes as Dask tasks into --out/<scene name>")
    p.add_argument("scenes", nargs="+", help="scene JSON files")
    p.add_argument("--out", required=True, help="folder of the runs (one sub-folder per scene) and batch.json/csv/md")
    p.add_argument("--executor", default="dask",
                   help="dask (default: a local cluster, one single-threaded worker per core), dask=ADDRESS "
                        "(a Dask scheduler whose workers see the same files) or serial")
    p.add_argument("--workers", type=int, help="workers of the local cluster (default: the cores)")
    p.add_argument("--resume", action="store_true", help="continue unfinished runs in --out, keep finished ones")
    p.add_argument("--overwrite", action="store_true", help="replace earlier runs in --out")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser("profile", help="profile a few steps of a scene by stage, and measure what each skip saves")
    p.add_argument("scene", help="scene JSON file")
    p.add_argument("--out", help="write results.json, results.md and the cProfile listing to this folder")
    p.add_argument("--steps", type=int, default=5, help="profiled steps (default 5)")
    p.add_argument("--skip-steps", type=int, default=10, help="steps per variant of the skip measurements (default 10)")
    p.add_argument("--no-qp", action="store_true", help="skip the QP-weights preprocessing of the skip report")
    p.add_argument("--json", action="store_true", help="print the profile and the skip report as one JSON object")
    p.set_defaults(func=_cmd_profile)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from . import preflight

    try:
        with preflight.forced(bool(getattr(args, "force", False))):
            return args.func(args)
    except SmemError as exc:
        if args.debug:
            raise
        code = int(getattr(exc, "exit_code", 2))
        print(f"smem: {'diverged' if code == 3 else 'error'}: {exc}", file=sys.stderr)
        return code
    except OSError as exc:  # the file system refused (full disk, permissions): no traceback, the path is named
        if args.debug:
            raise
        print(f"smem: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smem: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
