"""Independent runs as tasks: one after another in this process, or on Dask (``distributed``).

An *executor* runs a function over a list of items and yields ``(index, result)``
as results come in:

- :class:`SerialExecutor` (``"serial"``): in this process, in order (what ``smem bench`` always did);
- :class:`DaskExecutor` (``"dask"`` or ``"dask=tcp://host:8786"``): each item a Dask task, on a
  ``LocalCluster`` started here (one single-threaded worker process per core, BLAS, OpenMP and
  taichi limited to one thread each, so the workers do not oversubscribe the cores) or on the
  scheduler at the address (its workers should have smem installed and see the same files).
  A task whose worker dies is run again on another worker (the scheduler's
  ``distributed.scheduler.allowed-failures``, 3 by default), and one that raises is retried
  (``retries``); taichi is not thread-safe, so a worker with several threads runs one task at a time.

:func:`run_batch` (``smem batch SCENES... --out DIR``) runs scenes into ``DIR/<scene name>``:
a task whose run folder already holds an unfinished run resumes it from its last complete frame
(the ``smem run --resume`` logic), so a retried task loses no frame; results go to
``DIR/batch.json``, ``batch.csv`` and ``batch.md``, each run with the machine it ran on.
The preprocessing cache (``SMEM_CACHE_DIR``) is shared by key: its files are written atomically
(a unique temporary file, then a rename), so two workers preprocessing the same geometry at once
both leave a complete file.
"""
from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import socket
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from .errors import SmemError

#: seconds to wait for a scheduler at an address before giving up
CONNECT_TIMEOUT_S = 5.0
#: how often a task that raises is tried again
RETRIES = 2
_TASK_LOCK = threading.Lock()  # one taichi run at a time per worker process


class ExecutorError(SmemError):
    """An executor that cannot be started (names the address and what to do)."""


def machine_record() -> dict:
    """Where the current task runs: ``{"hostname", "pid", "worker"}`` (worker: the Dask worker address or None)."""
    worker = None
    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):
        pass
    return {"hostname": socket.gethostname(), "pid": os.getpid(), "worker": worker}


# ---------------------------------------------------------------------- executors
class SerialExecutor:
    """Runs the items one after another in this process."""

    name = "serial"

    def map(self, fn: Callable[[Any], Any], items: list, keys: list[str] | None = None) -> Iterator[tuple[int, Any]]:
        """``(index, fn(item))`` for each item, in order."""
        for i, item in enumerate(items):
            yield i, fn(item)

    def describe(self) -> dict:
        return {"type": "serial", "workers": 1, "threads_per_worker": None}

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


try:  # the plugin base class where distributed is installed (the dask executor needs it anyway)
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover - without distributed only the serial executor runs
    _WorkerPlugin = object


class ThreadLimits(_WorkerPlugin):
    """Dask worker plugin: taichi and BLAS threads of the worker process (set before taichi starts)."""

    name = "smem-thread-limits"

    def __init__(self, threads: int):
        self.threads = int(threads)

    def setup(self, worker=None):
        from .bench.environment import limit_threads

        limit_threads(self.threads, override=True)


class DaskExecutor:
    """Runs the items as Dask tasks (see the module docs).

    address: a scheduler (``tcp://host:port``); None starts a ``LocalCluster`` of ``n_workers``
    (default: the cores) single-threaded worker processes. threads: taichi and BLAS threads per worker
    (default 1). connect_timeout [s]: how long an address may take to answer. retries: reruns of a task
    that raises.
    """

    name = "dask"

    def __init__(self, address: str | None = None, *, n_workers: int | None = None, threads: int = 1,
                 connect_timeout: float = CONNECT_TIMEOUT_S, retries: int = RETRIES):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ExecutorError("the dask executor needs the 'distributed' package: "
                                "pip install 'smem[batch]' (or: pip install 'dask[distributed]')") from None
        self.address = address
        self.retries = int(retries)
        self.threads = int(threads)
        self.cluster = None
        if address:
            try:
                self.client = Client(address, timeout=connect_timeout)
            except (OSError, TimeoutError, ValueError, TypeError) as exc:
                raise ExecutorError(f"--executor dask={address}: no Dask scheduler answered within "
                                    f"{connect_timeout:g} s ({type(exc).__name__}: {exc}); start one "
                                    "(dask scheduler; dask worker ADDRESS --nthreads 1) or leave out the "
                                    "address for a local cluster") from None
        else:
            n = int(n_workers or os.cpu_count() or 1)
            limits = {v: str(self.threads) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                                      "SMEM_THREADS", "SMEM_BLAS_THREADS")}
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                        env=limits)
            self.client = Client(self.cluster)
        self.client.register_plugin(ThreadLimits(self.threads))

    def map(self, fn: Callable[[Any], Any], items: list, keys: list[str] | None = None) -> Iterator[tuple[int, Any]]:
        """``(index, fn(item))`` as the tasks finish (a task that fails for good raises here)."""
        from distributed import as_completed

        keys = keys or [f"item-{i}" for i in range(len(items))]
        stamp = f"{os.getpid()}-{time.monotonic_ns()}"
        futures = {self.client.submit(fn, item, key=f"smem-{k}-{stamp}", pure=False, retries=self.retries): i
                   for i, (k, item) in enumerate(zip(keys, items))}
        for fut in as_completed(list(futures)):
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the task's workers died too often
                for other in futures:
                    other.cancel()
                raise ExecutorError(f"task {keys[futures[fut]]} failed on the Dask cluster "
                                    f"({type(exc).__name__}: {exc}); the runs finished so far are kept, "
                                    "continue with --resume") from None
            yield futures[fut], result

    def describe(self) -> dict:
        info = self.client.scheduler_info()
        workers = info.get("workers", {})
        return {"type": "dask", "address": self.address or self.client.scheduler.address,
                "local_cluster": self.cluster is not None, "workers": len(workers),
                "threads_per_worker": sorted({w.get("nthreads") for w in workers.values()}),
                "taichi_blas_threads_per_worker": self.threads, "retries": self.retries}

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def make_executor(spec: str | None, *, n_workers: int | None = None):
    """An executor from a command-line value: ``serial`` (default), ``dask`` or ``dask=ADDRESS``."""
    spec = (spec or "serial").strip()
    if spec == "serial":
        return SerialExecutor()
    if spec == "dask" or spec.startswith("dask="):
        address = spec[5:].strip() if spec.startswith("dask=") else None
        if spec.startswith("dask=") and not address:
            raise ExecutorError("--executor dask=: give a scheduler address, e.g. dask=tcp://host:8786")
        return DaskExecutor(address, n_workers=n_workers)
    raise ExecutorError(f"--executor {spec!r}: use serial, dask (a local cluster) or dask=ADDRESS")


# ---------------------------------------------------------------------- one scene as a task
def run_scene(job: dict) -> dict:
    """Run (or resume) one scene into its folder; the task of :func:`run_batch`.

    job: ``{"name", "scene" (file path), "out" (folder), "cache_dir" (or None)}``. A folder holding an
    unfinished run is resumed from its last complete frame, a finished one is reported as it is.
    Returns the run's record (status, frames, sizes, times, ``machine``); input errors are a
    ``failed`` record, not an exception.
    """
    with _TASK_LOCK:
        if job.get("cache_dir"):
            os.environ["SMEM_CACHE_DIR"] = job["cache_dir"]
        from .output import MANIFEST, SUMMARY
        from .simulation import simulate

        out = Path(job["out"])
        rec: dict[str, Any] = {"name": job["name"], "scene": job["scene"], "out": str(out)}
        status = _run_status(out)
        t0 = time.perf_counter()
        try:
            if status == "finished":
                summary = json.loads((out / SUMMARY).read_text(encoding="utf-8"))
                rec["note"] = "already finished"
            else:
                res = simulate(job["scene"], out, resume=status is not None, progress=False, log=None,
                               sync=job.get("sync", True))
                summary = res.summary
            rec.update(_summary_fields(summary))
        except SmemError as exc:
            rec.update(status="failed", message=str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        rec["task_wall_s"] = time.perf_counter() - t0
        rec["machine"] = machine_record()
        if (out / MANIFEST).is_file():
            rec["resumed"] = json.loads((out / MANIFEST).read_text(encoding="utf-8")).get("resumed", [])
        return rec


def _run_status(out: Path) -> str | None:
    """The status in a run folder's manifest, or None where there is no readable manifest."""
    from .output import MANIFEST

    try:
        return json.loads((out / MANIFEST).read_text(encoding="utf-8")).get("status")
    except (OSError, ValueError, AttributeError):
        return None


def _summary_fields(s: dict) -> dict:
    st = s.get("step_times_s", {})
    pre = s.get("preprocessing", {})
    return {"status": s.get("status"), "frames": s.get("frames"), "dofs": s.get("dofs"),
            "quadrature_points": s.get("quadrature_points"), "steps": s.get("integrator", {}).get("steps"),
            "step_median_s": st.get("median"), "step_total_s": st.get("total"), "run_wall_s": s.get("wall_s"),
            "preprocess_cached": pre.get("cached"), "preprocess_s": pre.get("seconds_this_run"),
            "resumed_after_frame": s.get("resumed_after_frame")}


# ---------------------------------------------------------------------- the batch
def scene_folder_name(scene) -> str:
    """A scene's run-folder name: its ``name`` (else the file's stem), letters, digits, ``-_.`` kept."""
    name = scene.get("name") or Path(str(scene.source)).stem
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)).lstrip(".") or "scene"


def plan_batch(scenes: Iterable[str | os.PathLike], out_dir: str | os.PathLike, *, overwrite: bool = False,
               resume: bool = False, sync: bool = True) -> list[dict]:
    """The batch's jobs, one per scene, after checking every scene and folder (nothing runs yet).

    A folder that already holds files is an error unless ``resume`` (unfinished runs continue,
    finished ones are reported) or ``overwrite`` (its run entries are removed here).
    """
    from .output import RUN_ENTRIES
    from .scene import load_scene
    from .simulation import cache_dir

    out = Path(out_dir).absolute()
    jobs, seen = [], {}
    for path in scenes:
        sc = load_scene(path)
        if sc.get("integrator") is None:
            raise SmemError(f"{sc.source}: $.integrator: the scene has no integrator, so there is nothing to run")
        name = scene_folder_name(sc)
        if name in seen:
            raise SmemError(f"{path}: its run folder {out / name} is also that of {seen[name]}; give the scenes "
                            "different \"name\"s")
        seen[name] = str(path)
        folder = out / name
        if folder.exists() and any(folder.iterdir()) and not resume:
            if not overwrite:
                raise SmemError(f"{folder}: holds files of an earlier run; use --resume to continue it or "
                                "--overwrite to replace it")
            for entry in RUN_ENTRIES:
                p = folder / entry
                shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
        jobs.append({"name": name, "scene": str(Path(path).absolute()), "out": str(folder),
                     "cache_dir": str(cache_dir()) if os.environ.get("SMEM_CACHE_DIR") else None, "sync": sync})
    return jobs


def run_batch(scenes, out_dir, executor=None, *, overwrite: bool = False, resume: bool = False,
              task: Callable[[dict], dict] = run_scene, log: Callable[[str], None] | None = None,
              sync: bool = True) -> dict:
    """Run scenes as tasks of ``executor`` (default serial) into ``out_dir/<scene name>``.

    Writes ``batch.json``, ``batch.csv`` and ``batch.md`` into ``out_dir`` and returns the batch dict
    (``runs``: one record per scene, in the order given). task: the function run per job (:func:`run_scene`).
    """
    from .bench.environment import environment
    from .output import atomic_write_text, json_safe

    jobs = plan_batch(scenes, out_dir, overwrite=overwrite, resume=resume, sync=sync)
    own = executor is None
    executor = executor or SerialExecutor()
    t0 = time.perf_counter()
    runs: list[dict | None] = [None] * len(jobs)
    try:
        for i, rec in executor.map(task, jobs, keys=[j["name"] for j in jobs]):
            runs[i] = rec
            if log:
                log(f"[{sum(r is not None for r in runs)}/{len(jobs)}] {rec['name']}: {rec.get('status')}"
                    f" on {rec['machine']['hostname']}:{rec['machine']['pid']}")
        described = executor.describe()
    finally:
        if own:
            executor.close()
    wall = time.perf_counter() - t0
    result = json_safe({
        "format": "smem-batch", "out": str(Path(out_dir).absolute()), "executor": described,
        "wall_seconds": wall, "runs": runs,
        "counts": {s: sum(r["status"] == s for r in runs) for s in sorted({r["status"] for r in runs})},
        "environment": environment(),
    })
    out = Path(out_dir)
    atomic_write_text(out / "batch.json", json.dumps(result, indent=1) + "\n")
    atomic_write_text(out / "batch.csv", _csv(runs))
    atomic_write_text(out / "batch.md", _markdown(result))
    return result


_COLUMNS = ("name", "status", "frames", "dofs", "steps", "step_median_s", "run_wall_s", "preprocess_cached",
            "resumed_after_frame", "hostname", "pid", "worker", "message")


def _row(r: dict) -> dict:
    return {**{k: r.get(k) for k in _COLUMNS}, **r.get("machine", {})}


def _csv(runs: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(_COLUMNS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in runs:
        w.writerow(_row(r))
    return buf.getvalue()


def _markdown(result: dict) -> str:
    ex = result["executor"]
    lines = [f"# Batch ({len(result['runs'])} scenes)", "",
             f"Executor: {ex['type']}, {ex.get('workers')} worker(s); wall {result['wall_seconds']:.2f} s.", "",
             "| " + " | ".join(_COLUMNS) + " |", "|" + "---|" * len(_COLUMNS)]
    for r in result["runs"]:
        row = _row(r)
        cells = [f"{v:.4g}" if isinstance(v, float) else ("" if v is None else str(v)) for v in row.values()]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells[:len(_COLUMNS)]) + " |")
    return "\n".join(lines) + "\n"
