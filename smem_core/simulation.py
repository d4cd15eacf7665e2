"""Running a scene: preprocessing (cached on disk), the time loop, frames, checkpoints and the summary.

``simulate(scene, out)`` (the ``smem run`` command) does, in order:

1. **Preprocess** the geometry into a :class:`~smem_core.dynamics.Discretisation`
   (:func:`preprocess`), or load it from the cache: ``$SMEM_CACHE_DIR``
   (default ``~/.cache/smem``), file ``preprocess/<key>.npz``, the key a hash
   of exactly what preprocessing reads - the geometry stage (and the bytes of
   its model file), the kinematics section, the quadrature stage and the
   tessellation settings, plus the smem version and a digest of its sources. A second run that changes
   only a material, a load, a condition, the integrator or the number of
   steps loads the cache and says so.
2. **Build** the :class:`~smem_core.dynamics.MechanicalSystem` (materials,
   loads, conditions, coupling coefficients).
3. **Step** the integrator ``steps`` times, writing frame 0 (the initial
   state) and then a frame every ``steps_per_frame`` steps: the writers'
   files, then a checkpoint (``q``, ``v`` in model units, the state in metres),
   through :class:`~smem_core.output.RunFolder`, so every frame on disk is
   complete. A progress bar (tqdm, steps/s and ETA) goes to stderr.
4. **Stop** cleanly: Ctrl-C finishes the current frame and marks the run
   stopped (resumable; a second Ctrl-C stops at once, the frames written stay
   valid); a failed step or a NaN state marks it failed with the step, the
   cause and what to change; otherwise ``summary.json`` is written.

``resume=True`` continues from the last complete frame's checkpoint; the
frames it writes are those an uninterrupted run writes.
"""
from __future__ import annotations

import functools
import hashlib
import os
import platform
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .dynamics.discretisation import FORMAT_VERSION, Discretisation
from .dynamics.system import MechanicalSystem
from .errors import SmemError
from .linalg import blas_threads
from .output import RunFolder, atomic_write, hash_scene, json_safe
from .runtime import ensure_taichi
from .scene import Scene, load_scene
from .stages.integrator import State, StepError

#: metres per unit of ``length_unit``
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}


class SimulationError(SmemError):
    """A run that could not go on; its message names the step, the cause and what to change."""


def cache_dir() -> Path:
    """``$SMEM_CACHE_DIR``, default ``~/.cache/smem``."""
    env = os.environ.get("SMEM_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "smem"


def _blas_threads_setting() -> int | None:
    """BLAS threads for a run: ``$SMEM_BLAS_THREADS`` (``0``: leave the libraries' default), default 1."""
    raw = os.environ.get("SMEM_BLAS_THREADS", "1").strip()
    try:
        n = int(raw)
    except ValueError:
        raise SmemError(f"SMEM_BLAS_THREADS={raw!r}: give a whole number of threads (0: the BLAS default)") from None
    return None if n <= 0 else n


def _geometry_files(scene: Scene) -> list[str]:
    """Files the geometry stage reads (its ``path`` parameters)."""
    cls = scene.stage_class("geometry")
    cfg = scene.get("geometry")
    return [cfg[k] for k, p in cls.params.items() if p.kind == "path" and isinstance(cfg.get(k), str)]


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of the Python sources of ``smem_core`` and the built-in plugins, so a cached preprocessing
    result is never served to other code (an edited checkout as well as another release)."""
    import smem_plugins

    h = hashlib.sha256()
    for pkg in (Path(__file__).resolve().parent, Path(smem_plugins.__file__).resolve().parent):
        for f in sorted(pkg.rglob("*.py")):
            h.update(f.relative_to(pkg).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def preprocess_inputs(scene: Scene) -> dict:
    """Exactly what preprocessing depends on (the cache key is its hash)."""
    return {
        "smem": __version__,
        "code": source_digest(),
        "format": FORMAT_VERSION,
        "geometry": scene.get("geometry"),
        "kinematics": scene.get("kinematics"),
        "quadrature": scene.get("quadrature"),
        "tessellation": scene.get("tessellation"),
    }


def preprocess_key(scene: Scene) -> str:
    """SHA-256 of :func:`preprocess_inputs` and the bytes of the geometry's files."""
    inputs = dict(preprocess_inputs(scene))
    geometry = dict(inputs["geometry"])
    for key in [k for k, v in geometry.items() if isinstance(v, str) and k == "path"]:
        geometry[key] = os.path.basename(geometry[key])  # the bytes count, not where the file lies
    inputs["geometry"] = geometry
    return hash_scene(inputs, _geometry_files(scene))


@dataclass
class Preprocessed:
    """A discretisation and how it was obtained."""

    disc: Discretisation
    cached: bool
    key: str
    path: Path | None
    seconds: float
    note: str = ""


def preprocess(scene, *, cache: bool = True, log: Callable[[str], None] | None = None) -> Preprocessed:
    """The scene's :class:`Discretisation` (model units), from the cache when it holds one.

    A cache file that cannot be read is recomputed (and replaced); a cache folder
    that cannot be written only costs the next run the preprocessing.
    """
    from .pipeline import build

    sc = load_scene(scene)
    key = preprocess_key(sc)
    t0 = time.perf_counter()
    path = cache_dir() / "preprocess" / f"{key}.npz" if cache else None
    note = ""
    if path is not None and path.is_file():
        try:
            disc = Discretisation.load(path)
            return Preprocessed(disc, True, key, path, time.perf_counter() - t0)
        except (OSError, ValueError, KeyError) as exc:
            note = f"cache file unreadable ({exc}); recomputed"
    ensure_taichi(sc.get("runtime.arch"))  # the scene's backend, before a kernel starts taichi on the default
    km = build(sc)
    disc = Discretisation.from_kinematic_model(km)
    if path is not None:
        try:
            atomic_write(path, disc.save, sync=False)
        except OSError as exc:
            note = f"cache not written ({exc})"
            if log:
                log(f"preprocessing: could not write the cache {path}: {exc}")
    return Preprocessed(disc, False, key, path, time.perf_counter() - t0, note)


def build_system(scene, disc: Discretisation | None = None, *, cache: bool = True,
                 log: Callable[[str], None] | None = None) -> tuple[MechanicalSystem, Preprocessed | None]:
    """The scene's :class:`MechanicalSystem` (preprocessing through :func:`preprocess` unless ``disc``
    is given, in model units)."""
    sc = load_scene(scene)
    _require_available(sc)
    pre = None
    if disc is None:
        pre = preprocess(sc, cache=cache, log=log)
        disc = pre.disc
    disc = disc.with_unit(LENGTH_UNITS[sc.get("length_unit", "m")])
    coupling = sc.get("coupling") or {}
    system = MechanicalSystem.build(
        disc, sc.stages("materials"), sc.stages("loads"), sc.stages("boundary_conditions"),
        kappa=float(coupling.get("kappa", 1.0)), kappa_mass=float(coupling.get("kappa_mass", 0.1)),
        length=coupling.get("length"), error=coupling.get("error", "blend"),
        kappa_held=float(coupling.get("kappa_held", 1e4)),
    )
    return system, pre


def _require_available(sc: Scene) -> None:
    pending = sc.unavailable()
    if pending:
        lines = [f"{sc.source}: {p}: {cls.kind} \"{cls.type}\" is not available yet ({cls.pending_reason})"
                 for p, cls in pending]
        raise SmemError("\n".join(lines))


@dataclass
class RunResult:
    """What :func:`simulate` did: the folder, how the run ended, the frames written, the summary."""

    out: Path
    status: str
    frames: int
    state: State
    system: MechanicalSystem
    summary: dict = field(default_factory=dict)
    message: str = ""


class _Interrupt:
    """Ctrl-C during the loop: the first asks to stop after the current frame, a second stops now."""

    def __init__(self, log):
        self.requested = False
        self.log = log
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        if self.log:
            self.log("interrupt: stopping after the current frame (press Ctrl-C again to stop at once)")

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def _stderr(msg: str) -> None:
    print(f"smem: {msg}", file=sys.stderr, flush=True)


def _stats(times: list[float]) -> dict:
    if not times:
        return {"count": 0}
    a = np.asarray(times)
    return {"count": int(a.size), "median": float(np.median(a)), "mean": float(a.mean()), "min": float(a.min()),
            "max": float(a.max()), "total": float(a.sum())}


def simulate(scene, out, *, resume: bool = False, overwrite: bool = False, progress: bool | None = None,
             stop_after_frame: int | None = None, cache: bool = True,
             log: Callable[[str], None] | None = _stderr, sync: bool = True) -> RunResult:
    """Run a scene into the folder ``out`` (see the module docs); returns a :class:`RunResult`.

    progress: show the progress bar (default: when stderr is a terminal);
    stop_after_frame: stop (resumably, as Ctrl-C does) once this frame is written;
    cache: use the preprocessing cache; log: where messages go (None: nowhere);
    sync: flush every file to disk (see :class:`~smem_core.output.RunFolder`).
    Raises :class:`SimulationError` when a step fails (the run folder is marked
    failed, its complete frames stay valid).
    """
    with blas_threads(_blas_threads_setting()):
        return _simulate(scene, out, resume=resume, overwrite=overwrite, progress=progress,
                         stop_after_frame=stop_after_frame, cache=cache, log=log, sync=sync)


def _simulate(scene, out, *, resume, overwrite, progress, stop_after_frame, cache, log, sync) -> RunResult:
    from tqdm import tqdm

    t_start = time.perf_counter()
    sc = load_scene(scene)
    _require_available(sc)
    ensure_taichi(sc.get("runtime.arch"))
    if sc.get("integrator") is None:
        raise SmemError(f"{sc.source}: $.integrator: the scene has no integrator, so there is nothing to run; "
                        'add one, e.g. "integrator": {"type": "linearly_implicit_euler", "dt": 0.01}')
    integrator = sc.stage("integrator")
    say = log or (lambda _m: None)
    pre = preprocess(sc, cache=cache, log=log)
    if pre.cached:
        say(f"preprocessing: loaded from the cache ({pre.path}); skipped "
            f"{pre.disc.timings.get('total', 0.0):.2f} s of preprocessing")
    else:
        say(f"preprocessing: {pre.seconds:.2f} s" + (f" ({pre.note})" if pre.note else ""))
    t0 = time.perf_counter()
    system, _ = build_system(sc, pre.disc)
    t_system = time.perf_counter() - t0
    steps = int(sc.get("steps"))
    spf = int(sc.get("steps_per_frame", 1))
    integrator.setup(system, steps)
    unit = system.unit
    model = sc.stage("geometry").model()
    if model.n_control_points != system.n_control_points:
        raise SmemError(f"{sc.source}: $.geometry: the model has {model.n_control_points} control points but the "
                        f"preprocessed data {system.n_control_points}; clear the cache {cache_dir()}")
    run = RunFolder(out, sync=sync)
    scene_hash = hash_scene(sc.data, _geometry_files(sc))
    last = run.begin(scene_hash, resume, source=sc.source, overwrite=overwrite)
    writers = sc.stages("output")
    res = int(sc.get("tessellation.resolution", 8))
    for w in writers:
        w.open(run, model, res, scene=sc)
    energies: list[dict] = []

    def write_frame(frame: int, state: State) -> None:
        qm, vm = state.q / unit, state.v / unit
        for w in writers:
            w.write_frame(frame, state.t, qm)
        run.frame_done(frame, state.t, {"q": qm, "v": vm, **state.arrays()})
        lam = state.t if integrator.static else 1.0
        e = system.energies(state.q, state.v, lam)
        energies.append({"frame": frame, "time": state.t, **e})

    if last is None:
        state = integrator.initial_state(system)
        write_frame(0, state)
        frame = 0
    else:
        state = State.from_arrays(run.load_state(last))
        frame = last
        say(f"resuming after frame {last} (step {state.step} of {steps})")
    step_times: list[float] = []
    status, message = "finished", ""
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = tqdm(total=steps, initial=min(state.step, steps), unit="step", file=sys.stderr, disable=not show,
               dynamic_ncols=True, desc=sc.get("name") or "smem run", leave=True)
    try:
        with _Interrupt(log) as stop:
            if stop_after_frame is not None and frame >= stop_after_frame and state.step < steps:
                status, message = "stopped", f"stopped after frame {frame} as asked"
            while status == "finished" and state.step < steps:
                ts = time.perf_counter()
                try:
                    new = integrator.step(system, state)
                except StepError as exc:
                    raise SimulationError(f"{exc} (frames 0..{frame} are complete in {run.path})") from None
                step_times.append(time.perf_counter() - ts)
                if not new.is_finite():
                    raise SimulationError(f"step {new.step}: the state became NaN or infinite; reduce dt or stiffen "
                                          f"the pins or the material (frames 0..{frame} are complete in {run.path})")
                state = new
                bar.update(1)
                if state.step % spf == 0 or state.step == steps:
                    frame += 1
                    write_frame(frame, state)
                    if stop.requested:
                        status, message = "stopped", f"stopped by the user after frame {frame}"
                    elif stop_after_frame is not None and frame >= stop_after_frame and state.step < steps:
                        status, message = "stopped", f"stopped after frame {frame} as asked"
    except SimulationError as exc:
        bar.close()
        run.fail(str(exc))
        _close(writers)
        raise
    except KeyboardInterrupt:
        bar.close()
        run.stop(f"interrupted during step {state.step + 1}; frames 0..{frame} are complete")
        _close(writers)
        raise
    bar.close()
    _close(writers)
    summary = {
        "scene": sc.source, "name": sc.get("name"), "status": status,
        "dofs": system.n_dofs, "free_dofs": system.n_free_dofs, "control_points": system.n_control_points,
        "parts": system.disc.n_parts, "quadrature_points": system.disc.n_points,
        "samples": int(system.disc.sample_points.shape[0]), "length_unit": sc.get("length_unit", "m"),
        "integrator": {"type": integrator.type, **integrator.config, "steps": steps, "steps_per_frame": spf,
                       "info": integrator.info(system)},
        "frames": frame + 1,
        "preprocessing": {"cached": pre.cached, "cache_file": str(pre.path) if pre.path else None,
                          "key": pre.key, "seconds_this_run": pre.seconds, "stages_s": pre.disc.timings,
                          "note": pre.note, "report": pre.disc.report},
        "system": {**system.report, "build_s": t_system},
        "step_times_s": {**_stats(step_times), "all": step_times},
        "resumed_after_frame": last,
        "energies": energies,
        "wall_s": time.perf_counter() - t_start,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                    "python": platform.python_version()},
    }
    if status == "finished":
        run.finish(summary)
    else:
        run.stop(message)
        say(message + f"; continue with: smem run {sc.source} --out {run.path} --resume")
    return RunResult(out=run.path, status=status, frames=frame + 1, state=state, system=system,
                     summary=json_safe(summary), message=message)


def _close(writers) -> None:
    for w in writers:
        if hasattr(w, "run"):
            w.close()
