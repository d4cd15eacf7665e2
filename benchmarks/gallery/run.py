"""Gallery of real models: OpenCASCADE's sample models (Debian's occt-misc) and the project's own.

    python benchmarks/gallery/run.py --out benchmarks/results/gallery

The OpenCASCADE samples are downloaded at benchmark time (``apt-get download occt-misc`` into a
temporary folder, ``dpkg -x``) and never committed; without them the generated models still run.
Each model runs in a subprocess with a timeout (some files crash or hang OpenCASCADE): reading,
preprocessing with the default formulation (the scene has no kinematics and no quadrature key), and
50 steps under gravity (-z) with the control points in the lowest tenth of the height pinned. Written:
``gallery.json`` (everything), ``gallery.md`` (the table) and ``contact_sheet.png`` (first and last
frames, the VTU meshes drawn with matplotlib).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OCC_DATA = "usr/share/opencascade/data"
#: (name, file in occt-misc, convert to IGES through OCP's writer first)
OCC_MODELS = [
    ("screw", "step/screw.step", False),
    ("linkrods", "step/linkrods.step", False),
    ("bottle", "occ/bottle.brep", False),
    ("CrankArm", "occ/CrankArm.brep", False),
    ("Motor-c", "occ/Motor-c.brep", False),
    ("Pump_Nut", "occ/Pump_Nut.brep", False),
    ("Ball", "occ/Ball.brep", False),
    ("bottle (IGES)", "occ/bottle.brep", True),
    ("Pump_Nut (IGES)", "occ/Pump_Nut.brep", True),
    ("Ball (IGES)", "occ/Ball.brep", True),
]
STEPS = 50
DT = 0.005


# ----------------------------------------------------------------------------- parent
def fetch_occt(tmp: Path) -> tuple[Path | None, str]:
    """Download and unpack occt-misc into ``tmp``; returns its data folder (None on failure) and a note."""
    try:
        r = subprocess.run(["apt-get", "download", "occt-misc"], cwd=tmp, capture_output=True, text=True,
                           timeout=180)
        debs = sorted(tmp.glob("occt-misc_*.deb"))
        if not debs:
            return None, f"apt-get download occt-misc failed (exit {r.returncode}): {r.stderr.strip()[-300:]}"
        subprocess.run(["dpkg", "-x", str(debs[0]), str(tmp / "x")], check=True, capture_output=True, timeout=120)
        return tmp / "x" / OCC_DATA, f"occt-misc from {debs[0].name}"
    except (OSError, subprocess.SubprocessError) as exc:
        return None, f"could not fetch occt-misc ({type(exc).__name__}: {exc})"


def generated_models() -> list[tuple[str, str, str]]:
    """(name, kind, path) of the project's models: scenes/models/*.json and the teapot of scenes/teapot.json."""
    out = []
    teapot = json.loads((ROOT / "scenes" / "teapot.json").read_text())["geometry"]["path"]
    teapot_path = (ROOT / "scenes" / teapot).resolve()
    for p in sorted((ROOT / "scenes" / "models").glob("*.json")):
        if p.resolve() == teapot_path:
            continue
        out.append((p.stem, "json", str(p)))
    out.append(("teapot (scenes/teapot.json)", "json", str(teapot_path)))
    return out


def run_one(name: str, kind: str, path: str, work: Path, timeout: float, budget: float) -> dict:
    job = work / f"m{abs(hash(name)) % 10**8}"
    job.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, __file__, "--one", path, "--kind", kind, "--name", name, "--job", str(job),
           "--budget", str(budget)]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                           env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
    except subprocess.TimeoutExpired:
        part = _partial(job)
        return {**part, "name": name, "status": f"timeout after {timeout:.0f} s (while {part.get('status', '?')})",
                "wall_s": time.perf_counter() - t0}
    res = job / "result.json"
    if res.exists():
        out = json.loads(res.read_text())
    else:
        tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
        part = _partial(job)
        out = {**part, "name": name,
               "status": f"crashed (exit {r.returncode}, while {part.get('status', '?')}): {' | '.join(tail)[-300:]}"}
    out["wall_s"] = time.perf_counter() - t0
    return out


def _partial(job: Path) -> dict:
    p = job / "partial.json"
    return json.loads(p.read_text()) if p.exists() else {}


# ----------------------------------------------------------------------------- child
def occ_shape(path: Path):
    from smem_plugins.geometry.step import read_shape

    return read_shape(path)[0]


def occ_volume(shape) -> float:
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, props)
    return float(props.Mass())


def write_iges(shape, path: Path) -> None:
    from OCP.IGESControl import IGESControl_Writer

    w = IGESControl_Writer("MM", 0)  # 0: faces as trimmed surfaces (entity 144); 1: B-rep solids (186)
    if not w.AddShape(shape) or not w.Write(str(path)):
        raise RuntimeError("OCP's IGES writer failed")


def child(args) -> int:
    """Run one model; an error is recorded in result.json with the stage it happened in."""
    job = Path(args.job)
    try:
        return _child(args, job)
    except Exception as exc:  # OpenCASCADE raises its own types (Standard_Failure, ...)
        part = _partial(job)
        msg = str(exc).replace(str(args.one), Path(args.one).name).strip().splitlines()[-1][-300:]
        part.update(status=f"error while {part.get('status', '?')}: {type(exc).__name__}: {msg}")
        (job / "result.json").write_text(json.dumps(part, default=str))
        return 1


def _child(args, job: Path) -> int:
    partial: dict = {"name": args.name}

    def save(**kw):
        partial.update(kw)
        (job / "partial.json").write_text(json.dumps(partial, default=str))

    import numpy as np

    import smem
    from smem_plugins.geometry.nurbs.trimmed import TrimmedNurbsSurface

    src = Path(args.one)
    save(status="reading", source=src.name)
    if args.kind in ("occ", "occ-iges"):
        shape = occ_shape(src)
        save(occ_volume=occ_volume(shape))
        if args.kind == "occ-iges":
            src = job / (src.stem + ".igs")
            write_iges(shape, src)
    t = time.perf_counter()
    model = smem.load_model(src)
    save(read_s=time.perf_counter() - t, parts=len(model.parts),
         trimmed_parts=sum(isinstance(p, TrimmedNurbsSurface) for p in model.parts), dofs=model.n_dofs,
         length_unit=model.length_unit, warnings=list(model.warnings)[:5], status="preprocessing")
    lo, hi = model.bounding_box()
    pad = 0.01 * float(np.linalg.norm(hi - lo))
    pin = [[float(lo[0] - pad), float(lo[1] - pad), float(lo[2] - pad)],
           [float(hi[0] + pad), float(hi[1] + pad), float(lo[2] + 0.1 * (hi[2] - lo[2]))]]
    geometry = {"type": "step" if src.suffix.lower() in (".step", ".stp", ".brep") else
                "iges" if src.suffix.lower() in (".igs", ".iges") else "smem_json", "path": str(src)}
    scene = {"name": args.name, "geometry": geometry,
             "materials": [{"type": "neohookean", "youngs_modulus": 5e5, "poisson_ratio": 0.35, "density": 1000.0}],
             "loads": [{"type": "gravity", "acceleration": [0.0, 0.0, -9.8]}],
             "boundary_conditions": [{"type": "pin", "region": {"box": pin}}],
             "integrator": {"type": "linearly_implicit_euler", "dt": DT}}
    if model.length_unit:
        scene["length_unit"] = model.length_unit
    # a short run first: preprocessing (cached on disk for the second run) and the cost of a step
    probe = dict(scene, steps=3, steps_per_frame=3, output=[])
    r = smem.run(probe, job / "probe", overwrite=True)
    step = float(r.summary["step_times_s"].get("min", 0.0))  # the first step also compiles kernels
    steps = STEPS if step * STEPS <= args.budget else max(2, int(args.budget / max(step, 1e-9)))
    save(status="stepping", steps=steps)
    full = dict(scene, steps=steps, steps_per_frame=steps, output=[{"type": "vtu"}])
    r = smem.run(full, job / "run", overwrite=True)
    s = r.summary
    rep = s["preprocessing"]["report"]
    vtus = sorted((job / "run").rglob("*.vtu"))
    save(status="ok" if r.status in ("completed", "finished") else r.status, run_reason=r.message,
         quadrature_points=s["quadrature_points"], quadrature_volume=rep["quadrature"]["total_volume"],
         unmatched_rays=rep.get("unmatched_rays"), quadrature=rep["quadrature"].get("type"),
         axis=rep["quadrature"].get("axis"), grid=rep["quadrature"].get("grid"),
         cutoff=rep["weight_field"].get("cutoff"),
         widened_parts=len(rep["weight_field"].get("widened_parts", [])),
         stages_s=s["preprocessing"]["stages_s"], median_step_s=s["step_times_s"].get("median"),
         frames=[str(p) for p in (vtus[:1] + vtus[-1:])] if vtus else [])
    (job / "result.json").write_text(json.dumps(partial, default=str))
    return 0


# ----------------------------------------------------------------------------- outputs
def _fmt(x, f="{:.3g}"):
    return "—" if x is None else f.format(x)


def table(rows: list[dict]) -> str:
    head = ("| model | status | parts | trimmed | DOFs | QPs | V quadrature | V OpenCASCADE | error | "
            "read s | samples+tess s | quadrature s | weights s | fit s | total prep s | steps | median step s |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        st = r.get("stages_s") or {}
        vq, vo = r.get("quadrature_volume"), r.get("occ_volume")
        err = None if (vq is None or not vo) else 100.0 * (vq - vo) / vo
        lines.append("| " + " | ".join([
            r["name"], r.get("status", "?"), _fmt(r.get("parts"), "{}"), _fmt(r.get("trimmed_parts"), "{}"),
            _fmt(r.get("dofs"), "{}"), _fmt(r.get("quadrature_points"), "{}"), _fmt(vq, "{:.6g}"),
            _fmt(vo, "{:.6g}"), _fmt(err, "{:+.2f} %"), _fmt(r.get("read_s"), "{:.2f}"),
            _fmt((st.get("samples", 0) + st.get("tessellation", 0)) if st else None, "{:.2f}"),
            _fmt(st.get("quadrature"), "{:.2f}"), _fmt(st.get("weights"), "{:.2f}"), _fmt(st.get("fit"), "{:.2f}"),
            _fmt(st.get("total"), "{:.2f}"), _fmt(r.get("steps"), "{}"), _fmt(r.get("median_step_s"), "{:.3g}"),
        ]) + " |")
    return "\n".join(lines) + "\n"


def contact_sheet(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import meshio
    import numpy as np
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    shown = [r for r in rows if len(r.get("frames") or []) == 2]
    if not shown:
        return
    fig = plt.figure(figsize=(4.0 * 2, 3.2 * len(shown)))
    for i, r in enumerate(shown):
        meshes = [meshio.read(f) for f in r["frames"]]
        pts = np.vstack([m.points for m in meshes])
        lo, hi = pts.min(0), pts.max(0)
        c, span = 0.5 * (lo + hi), max(float((hi - lo).max()), 1e-12)
        for j, (m, label) in enumerate(zip(meshes, ("first frame", f"last (step {r.get('steps')})"))):
            ax = fig.add_subplot(len(shown), 2, 2 * i + j + 1, projection="3d")
            tris = np.vstack([b.data for b in m.cells if b.type == "triangle"]) if m.cells else np.zeros((0, 3), int)
            step = max(1, len(tris) // 6000)  # keep the sheet light on big models
            ax.add_collection3d(Poly3DCollection(m.points[tris[::step]], facecolor="#8fb3d9", edgecolor="#3a5f8a",
                                                 linewidths=0.05))
            for a, setlim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
                setlim(c[a] - span / 2, c[a] + span / 2)
            ax.view_init(elev=20, azim=-60)
            ax.set_axis_off()
            ax.set_title(f"{r['name']}: {label}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "gallery"))
    ap.add_argument("--timeout", type=float, default=75.0, help="seconds per model (reading, preprocessing, steps)")
    ap.add_argument("--budget", type=float, default=15.0, help="seconds of stepping per model; fewer steps beyond")
    ap.add_argument("--only", nargs="*", help="run only these model names")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--kind", help=argparse.SUPPRESS)
    ap.add_argument("--name", help=argparse.SUPPRESS)
    ap.add_argument("--job", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        return child(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="smem-gallery-") as tmpdir:
        tmp = Path(tmpdir)
        data, note = fetch_occt(tmp)
        print(f"gallery: {note}" + ("" if data else "; continuing with the generated models only"), flush=True)
        models = []
        if data is not None:
            models += [(n, "occ-iges" if iges else "occ", str(data / f)) for n, f, iges in OCC_MODELS]
        models += generated_models()
        if args.only:
            models = [m for m in models if m[0] in args.only]
        rows = []
        for name, kind, path in models:
            r = run_one(name, kind, path, tmp / "jobs", args.timeout, args.budget)
            rows.append(r)
            print(f"gallery: {name}: {r.get('status')} ({r['wall_s']:.1f} s)", flush=True)
        contact_sheet(rows, out / "contact_sheet.png")
    import numpy
    import smem_core

    try:
        from OCP import __version__ as ocp_version  # noqa: N812
    except ImportError:
        ocp_version = None
    if ocp_version is None:
        try:
            from importlib.metadata import version

            ocp_version = version("cadquery-ocp")
        except Exception:
            ocp_version = "?"
    meta = {"occt": note, "smem": smem_core.__version__, "cadquery-ocp": ocp_version, "numpy": numpy.__version__,
            "python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "processor": platform.processor(), "wall_s": time.perf_counter() - t0,
            "scene": f"default formulation, neo-Hookean E 5e5 Pa, nu 0.35, rho 1000; gravity -z; lowest tenth "
                     f"pinned; linearly implicit Euler dt {DT}, {STEPS} steps (fewer where a step is slow)"}
    for r in rows:
        r.pop("frames", None)
    (out / "gallery.json").write_text(json.dumps({"meta": meta, "models": rows}, indent=2, default=str))
    md = [f"# Gallery\n\n{meta['scene']}.\n\nMachine: {meta['platform']}, {meta['cpus']} CPUs; Python "
          f"{meta['python']}, smem {meta['smem']}, cadquery-ocp {meta['cadquery-ocp']}, numpy {meta['numpy']}; "
          f"{note}; whole run {meta['wall_s']:.0f} s.\n", table(rows)]
    (out / "gallery.md").write_text("\n".join(md))
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
