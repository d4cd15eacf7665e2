"""Running a scene: preprocessing (cached on disk), the time loop, frames, checkpoints and the summary.

``simulate(scene, out)`` (the ``smem run`` command) does, in order:

1. **Preprocess** the geometry into a :class:`~smem_core.dynamics.Discretisation`
   (:func:`preprocess`), or load it from the cache: ``$SMEM_CACHE_DIR``
   (default ``~/.cache/smem``), file ``preprocess/<key>.npz`` with its checksum
   in ``<key>.json`` (see :mod:`smem_core.cache`), the key a hash
   of exactly what preprocessing reads - the geometry stage (and the bytes of
   its model file), the kinematics section, the quadrature stage and the
   tessellation settings, plus the smem version and a digest of its sources. A second run that changes
   only a material, a load, a condition, the integrator or the number of
   steps loads the cache and says so.
2. **Build** the :class:`~smem_core.dynamics.MechanicalSystem` (materials,
   loads, conditions, coupling coefficients).
3. **Step** the integrator ``steps`` times, writing frame 0 (the initial
   state) and then a frame every ``steps_per_frame`` steps: the writers'
   files, then a checkpoint (``q``, ``v`` in model units and scene coordinates,
   ``origin``, and the state in metres about the model-local origin),
   through :class:`~smem_core.output.RunFolder`, so every frame on disk is
   complete. A progress bar (tqdm, steps/s and ETA) goes to stderr.
   The system runs about the model-local origin
   (:func:`~smem_core.stages.geometry.local_origin`); the writers get control
   points in scene coordinates (the origin added back).
4. **Watch** every step (or frame, ``monitor.every``) with the
   :class:`~smem_core.monitor.RunMonitor`: a NaN state, an inversion, a stretch or a
   stored energy beyond the scene's ``monitor`` limits stops the run as ``diverged``
   (:class:`DivergedError`, ``smem run`` exits with 3) before the bad state is written.
5. **End** cleanly, however the run ends: Ctrl-C or SIGTERM finishes the current frame
   and marks the run ``stopped`` (resumable; a second signal stops at once, the frames
   written stay valid); a failed step marks it ``failed`` with the step, the cause and
   what to change, and so does any other exception or an I/O error (a full disk).
   ``summary.json`` is written in every case, with ``status`` and ``reason``, and the
   folder's lock (see :class:`~smem_core.output.RunFolder`) is released.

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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .dynamics.discretisation import FORMAT_VERSION, Discretisation
from .dynamics.system import BodySetup, MechanicalSystem
from .dynamics.time_loop import Step, run_steps
from .errors import SmemError
from .linalg import blas_threads
from .timing import stage
from . import cache as _cache
from .cache import cache_dir  # noqa: F401  (the cache folder, also reached from here)
from .monitor import RunMonitor, Trip
from .output import RunFolder, RunFolderError, hash_scene, json_safe
from .runtime import ensure_taichi
from .scene import Scene, load_scene
from .stages.integrator import State, StepError

#: metres per unit of ``length_unit``
from .geometry import LENGTH_UNITS  # noqa: F401  (re-exported: the length units scenes may name)


class SimulationError(SmemError):
    """A run that could not go on; its message names the step, the cause and what to change."""


class DivergedError(SimulationError):
    """A run whose state broke a monitor limit (see :mod:`smem_core.monitor`); ``smem run`` exits with 3."""

    exit_code = 3

    def __init__(self, message: str, *, step: int, quantity: str):
        self.step = int(step)
        self.quantity = quantity
        super().__init__(message)


def _blas_threads_setting() -> int | None:
    """BLAS threads for a run: ``$SMEM_BLAS_THREADS`` (``0``: leave the libraries' default), default 1."""
    raw = os.environ.get("SMEM_BLAS_THREADS", "1").strip()
    try:
        n = int(raw)
    except ValueError:
        raise SmemError(f"SMEM_BLAS_THREADS={raw!r}: give a whole number of threads (0: the BLAS default)") from None
    return None if n <= 0 else n


def _geometry_files(scene: Scene) -> list[str]:
    """Files the geometry stages read (their ``path`` parameters; every body's)."""
    if scene.multibody:
        return [f for body in scene.body_scenes() for f in _geometry_files(body)]
    cls = scene.stage_class("geometry")
    cfg = scene.get("geometry")
    return [cfg[k] for k, p in cls.params.items() if p.kind == "path" and isinstance(cfg.get(k), str)]


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of the Python sources of ``smem_core`` and the built-in plugins, so a cached preprocessing
    result is never served to other code (an edited checkout as well as another release)."""
    import importlib.util

    # the plugins' folder from the import system, without importing them: the core imports no plugin module
    plugins = Path(next(iter(importlib.util.find_spec("smem_plugins").submodule_search_locations))).resolve()
    h = hashlib.sha256()
    for pkg in (Path(__file__).resolve().parent, plugins):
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
    #: a multi-body scene's: each body's own (``disc`` is their concatenation)
    bodies: list = field(default_factory=list)


@stage("preprocess", context="setup")
def preprocess(scene, *, cache: bool = True, log: Callable[[str], None] | None = None) -> Preprocessed:
    """The scene's :class:`Discretisation` (model units), from the cache when it holds a verified entry.

    A cache entry that is damaged (its SHA-256 differs), truncated or unreadable is reported
    (``log``, else a warning), removed and recomputed (see :mod:`smem_core.cache`); a cache folder
    that cannot be written only costs the next run the preprocessing.
    """
    from .pipeline import build

    sc = load_scene(scene)
    if sc.multibody:
        return _preprocess_bodies(sc, cache, log)
    key = preprocess_key(sc)
    t0 = time.perf_counter()
    path = _cache.entry_path(key) if cache else None
    notes = []
    if path is not None:
        disc, problem = _cache.load(key)
        if disc is not None:
            return Preprocessed(disc, True, key, path, time.perf_counter() - t0)
        if problem:
            notes.append(problem)
            _warn(log, f"preprocessing: {problem}")
    ensure_taichi(sc.get("runtime.arch"))  # the scene's backend, before a kernel starts taichi on the default
    km = build(sc)
    disc = Discretisation.from_kinematic_model(km)
    if path is not None:
        try:
            notes += _cache.store(key, disc)
        except OSError as exc:
            notes.append(f"cache not written ({exc})")
            if log:
                log(f"preprocessing: could not write the cache {path}: {exc}")
    return Preprocessed(disc, False, key, path, time.perf_counter() - t0, "; ".join(notes))


def _preprocess_bodies(sc: Scene, cache: bool, log) -> Preprocessed:
    """A multi-body scene's preprocessing: each body on its own (its own cache entry), then concatenated
    (:meth:`Discretisation.concatenate`: block-diagonal operators, about one common origin)."""
    t0 = time.perf_counter()
    bodies = sc.body_scenes()
    done = []
    for body in bodies:
        with body.naming_errors():
            done.append(preprocess(body, cache=cache, log=log))
    disc = Discretisation.concatenate([p.disc for p in done], [b.body_name for b in bodies])
    key = hashlib.sha256(" ".join(p.key for p in done).encode()).hexdigest()
    note = "; ".join(f"{b.body_name}: {p.note}" for b, p in zip(bodies, done) if p.note)
    path = done[0].path.parent if done[0].path is not None else None
    return Preprocessed(disc, all(p.cached for p in done), key, path, time.perf_counter() - t0, note, bodies=done)


def load_model(sc: Scene, origin=None):
    """The scene's model as its geometry stages load it (placed and refined; model units). A multi-body
    scene's: the bodies' parts in body order, about ``origin`` (3,) [model units] (default: the bodies'
    common origin, :func:`~smem_core.dynamics.discretisation.common_origin`), as
    :meth:`Discretisation.concatenate` puts them."""
    if not sc.multibody:
        return sc.stage("geometry").load()
    from .geometry import Model
    from .stages.geometry import points_origin

    models = []
    for body in sc.body_scenes():
        with body.naming_errors():
            models.append(body.stage("geometry").load())
    if origin is None:
        origin = points_origin(np.concatenate([m.control_points() + np.asarray(m.origin, dtype=float)
                                               for m in models]))
    origin = np.asarray(origin, dtype=float).reshape(3)
    parts, warnings, spans = [], [], []
    for body, m in zip(sc.body_scenes(), models):
        moved = m.with_control_points(m.control_points() + (np.asarray(m.origin, dtype=float) - origin))
        spans.append((body.body_name, len(parts), len(parts) + len(moved.parts)))
        parts += moved.parts
        warnings += [f"{body.body_name}: {w}" for w in m.warnings]
    units = {m.length_unit for m in models}
    return Model(parts=parts, source=" + ".join(m.source or b.body_name for m, b in zip(models, sc.body_scenes())),
                 warnings=warnings, length_unit=units.pop() if len(units) == 1 else None,
                 origin=tuple(float(x) for x in origin), bodies=tuple(spans))


def _warn(log, message: str) -> None:
    """A warning: to ``log`` when there is one, else through :mod:`warnings`."""
    if log is not None:
        log(f"warning: {message}")
    else:
        import warnings

        warnings.warn(message, stacklevel=3)


@stage("system_build", context="setup")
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
    disc = disc.with_unit(LENGTH_UNITS[sc.get("length_unit")])
    coupling = sc.get("coupling")
    if sc.multibody and len(disc.bodies) != len(sc.data["bodies"]):
        raise SmemError(f"{sc.source}: $.bodies: the scene has {len(sc.data['bodies'])} bodies but the "
                        f"discretisation {max(1, len(disc.bodies))}; preprocess the scene (smem_core.simulation.preprocess)")
    with sc.naming_errors():  # a pin's, material's or load's error names the scene file
        if sc.multibody:
            per_body = dict(materials=(), conditions=(), bodies=[
                BodySetup(b.stages("materials"), b.stages("boundary_conditions"), b.get("initial_velocity"),
                          b.get("initial_angular_velocity"), where=f"$.bodies[{b.body_index}]")
                for b in sc.body_scenes()])
        else:
            per_body = dict(materials=sc.stages("materials"), conditions=sc.stages("boundary_conditions"),
                            initial_velocity=sc.get("initial_velocity"),
                            initial_angular_velocity=sc.get("initial_angular_velocity"))
        origin = np.asarray(disc.origin, dtype=float)
        system = MechanicalSystem.build(
            disc, loads=sc.stages("loads"),
            kappa=float(coupling["kappa"]), kappa_mass=None if coupling["kappa_mass"] is None else float(coupling["kappa_mass"]),
            length=coupling["length"], error=coupling["error"],
            kappa_held=float(coupling["kappa_held"]), held=str(coupling["held"]), surface=str(coupling["surface"]),
            terms=sc.stages("terms"), load_model=lambda: load_model(sc, origin), base_dir=str(sc.base_dir),
            **per_body,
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
    """Ctrl-C (SIGINT) or SIGTERM during a run: the first asks to stop after the current frame,
    a second stops now (as :class:`KeyboardInterrupt`)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, log):
        self.requested: str | None = None
        self.log = log
        self._old: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame):
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        if self.requested:
            raise KeyboardInterrupt(name)
        self.requested = name
        if self.log:
            self.log(f"interrupt ({name}): stopping after the current frame (send it again to stop at once)")

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}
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
    spf = int(sc.get("steps_per_frame"))
    integrator.setup(system, steps)
    unit = system.unit
    model = load_model(sc, pre.disc.origin)
    if model.n_control_points != system.n_control_points:
        raise SmemError(f"{sc.source}: {'$.bodies' if sc.multibody else '$.geometry'}: the model has {model.n_control_points} control points but the "
                        f"preprocessed data {system.n_control_points}; clear the cache {cache_dir()}")
    run = RunFolder(out, sync=sync)
    scene_hash = hash_scene(sc.data, _geometry_files(sc))
    last = run.begin(scene_hash, resume, source=sc.source, overwrite=overwrite)
    if run.stale_lock:
        say(f"{run.path}: took over the lock left by PID {run.stale_lock.get('pid')}, which no longer runs")
    # from here on the run folder exists and is locked: however the run ends, it gets a summary.json and a status
    writers: list = []
    energies: list[dict] = []
    term_reports: list[dict] = []
    step_times: list[float] = []
    frame = -1 if last is None else last
    state: State | None = None
    monitor: RunMonitor | None = None
    status, message = "failed", "the run ended before its first frame"
    h = None if integrator.static else integrator.time_step(steps)
    origin = np.asarray(pre.disc.origin, dtype=float)  # model units: the frames are q / unit + origin
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = None

    def write_frame(k: int, st: State) -> None:
        qm, vm = (st.q.reshape(-1, 3) / unit + origin).reshape(np.shape(st.q)), st.v / unit
        # the writers get the body's surface (coupling.surface); the checkpoint keeps the state as solved
        qs = (system.surface_points(st.q).reshape(-1, 3) / unit + origin).reshape(np.shape(st.q)) if writers \
            else None
        forces = [(X / unit + origin, f) for X, f in system.terms.surface_forces(np.asarray(st.q).reshape(-1))] \
            if system.terms else []
        for w in writers:
            w.point_forces = forces
            with stage(f"writer:{w.type}"):
                w.write_frame(k, st.t, qs)
        extra = {"monitor_work_abs": np.asarray(monitor.work_abs)} if monitor is not None else {}
        run.frame_done(k, st.t, {"q": qm, "v": vm, "origin": origin, **st.arrays(), **extra,
                                 **system.terms.lagged_arrays()})
        lam = st.t if integrator.static else 1.0
        e = system.energies(st.q, st.v, lam)
        energies.append({"frame": k, "time": st.t, **e})
        if system.terms:
            term_reports.append({"frame": k, "time": st.t, **system.terms.reports(np.asarray(st.q).reshape(-1))})

    def diverged(trip, st: State) -> DivergedError:
        when = f"t = {st.t:.6g}" + ("" if integrator.static else " s")
        return DivergedError(
            f"step {st.step} ({when}): {trip.message}; the run diverged: reduce dt, stiffen the pins or the "
            f"material, lower the loads, or change the limits in the scene's monitor section "
            f"(frames 0..{frame} are complete in {run.path})", step=st.step, quantity=trip.quantity)

    def step_failed(st: State, exc: Exception) -> None:
        if not isinstance(exc, StepError):
            return None
        # a material evaluated where it is undefined (inverted points) or a NaN state: the run blew up
        quantity = ("inversion" if "det F <= 0" in str(exc) else
                    "state" if "NaN or infinite" in exc.cause else None)
        if quantity is not None:
            raise DivergedError(f"{exc} (the run diverged; frames 0..{frame} are complete in "
                                f"{run.path})", step=exc.step, quantity=quantity) from None
        raise SimulationError(f"{exc} (frames 0..{frame} are complete in {run.path})") from None

    def check_step(done: Step) -> None:
        new = done.state
        monitor.add_work(done.previous, new, h)
        watch = monitor.per_step(done.seconds)
        trip = monitor.check(new, exact=done.frame) if (watch or done.frame) else None
        if trip is None and not new.is_finite():
            trip = Trip("state", "the state became NaN or infinite")
        if trip is not None:
            raise diverged(trip, new)
        return None

    def accept_step(done: Step) -> str | None:
        nonlocal state, frame
        state = done.state
        bar.update(1)
        if done.frame:
            write_frame(frame + 1, state)
            frame += 1
            if stop.requested:
                return f"stopped by {stop.requested} after frame {frame}"
            if stop_after_frame is not None and frame >= stop_after_frame and state.step < steps:
                return f"stopped after frame {frame} as asked"
        return None

    try:
        with _Interrupt(log) as stop:
            res = int(sc.get("tessellation.resolution"))
            scene_model = model.in_scene_coordinates()  # the writers' model and frames: origin added back
            for w in sc.stages("output"):
                with stage(f"writer:{w.type}"):
                    w.open(run, scene_model, res, scene=sc)
                writers.append(w)
            limits = sc.get("monitor") or {}
            monitor = RunMonitor(system, integrator.initial_state(system), integrator.static, limits)
            if last is None:
                state = integrator.initial_state(system)
                write_frame(0, state)
                frame = 0
            else:
                data = run.load_state(last)
                state = _resumed_state(data, origin, unit)
                if "monitor_work_abs" in data:
                    monitor.work_abs = float(data["monitor_work_abs"])
                system.terms.restore_lagged(data)
                say(f"resuming after frame {last} (step {state.step} of {steps})")
            status, message = "finished", ""
            bar = tqdm(total=steps, initial=min(state.step, steps), unit="step", file=sys.stderr, disable=not show,
                       dynamic_ncols=True, desc=sc.get("name") or "smem run", leave=True)
            if stop_after_frame is not None and frame >= stop_after_frame and state.step < steps:
                status, message = "stopped", f"stopped after frame {frame} as asked"
            if status == "finished":
                end = run_steps(integrator, system, state, steps, every=spf, failed=step_failed, check=check_step,
                                after=accept_step, times=step_times)
                if end.reason is not None:
                    status, message = "stopped", end.reason
    except DivergedError as exc:
        status, message = "diverged", str(exc)
        raise
    except KeyboardInterrupt as exc:
        step = state.step + 1 if state is not None else 1
        status, message = "stopped", (f"stopped by {exc.args[0] if exc.args else 'Ctrl-C'} during step {step}; "
                                      f"frames 0..{frame} are complete")
        raise
    except OSError as exc:
        status, message = "failed", f"cannot write the run's files: {exc}"
        raise RunFolderError(f"{run.path}: {message} (frames 0..{frame} are complete)") from None
    except BaseException as exc:
        status, message = "failed", (str(exc) if isinstance(exc, SmemError) else f"{type(exc).__name__}: {exc}")
        raise
    finally:
        if bar is not None:
            bar.close()
        _close(writers)
        summary = _summary(sc, system, integrator, steps, spf, frame, pre, t_system, step_times, last, energies,
                           monitor, t_start)
        if term_reports:
            summary["terms"] = term_reports
        try:
            run.end(status, message, summary)
        except OSError as exc:  # a full disk: the frames listed in run.json stay valid
            say(f"could not write {run.path / 'summary.json'}: {exc}")
        finally:
            run.release()
    if status == "stopped":
        say(message + f"; continue with: smem run {sc.source} --out {run.path} --resume")
    return RunResult(out=run.path, status=status, frames=frame + 1, state=state, system=system,
                     summary=json_safe({**summary, "status": status, "reason": message}), message=message)


def _resumed_state(data: dict, origin: np.ndarray, unit: float) -> State:
    """The state of a checkpoint, about ``origin`` [model units] (``unit`` metres each): as saved when the
    checkpoint was written about the same origin (exact), else moved (a checkpoint without ``origin``
    holds the state in scene coordinates)."""
    state = State.from_arrays(data)
    saved = np.asarray(data.get("origin", np.zeros(3)), dtype=float).reshape(3)
    if np.array_equal(saved, origin):
        return state
    q = (state.q.reshape(-1, 3) + (saved - origin) * unit).reshape(state.q.shape)
    return replace(state, q=q)


def _summary(sc, system, integrator, steps, spf, frame, pre, t_system, step_times, last, energies, monitor,
             t_start) -> dict:
    """The summary of a run, however far it got."""
    try:
        info = integrator.info(system)
    except Exception as exc:  # the summary of a failed run must not fail itself
        info = {"error": f"{type(exc).__name__}: {exc}"}
    return {
        "scene": sc.source, "name": sc.get("name"),
        "dofs": system.n_dofs, "free_dofs": system.n_free_dofs, "control_points": system.n_control_points,
        "parts": system.disc.n_parts, "quadrature_points": system.disc.n_points,
        "local_origin": [float(x) for x in pre.disc.origin],
        "samples": int(system.disc.sample_points.shape[0]), "length_unit": sc.get("length_unit"),
        "integrator": {"type": integrator.type, **integrator.config, "steps": steps, "steps_per_frame": spf,
                       "info": info},
        "frames": frame + 1,
        "preprocessing": {"cached": pre.cached, "cache_file": str(pre.path) if pre.path else None,
                          "key": pre.key, "seconds_this_run": pre.seconds, "stages_s": pre.disc.timings,
                          "note": pre.note, "report": pre.disc.report},
        "system": {**system.report, "build_s": t_system},
        "step_times_s": {**_stats(step_times), "all": step_times},
        "monitor": monitor.report() if monitor is not None else None,
        "resumed_after_frame": last,
        "energies": energies,
        "wall_s": time.perf_counter() - t_start,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                    "python": platform.python_version()},
    }


def _close(writers) -> None:
    for w in writers:
        if hasattr(w, "run"):
            with stage(f"writer:{w.type}"):
                w.close()
