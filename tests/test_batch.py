"""Batches and sweeps on Dask: same frames as serial runs, a killed worker loses no run, bad addresses, the cache."""
import functools
import json
import multiprocessing
import os
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")
import cloudpickle  # noqa: E402 - a dependency of distributed

from smem_core.batch import DaskExecutor, SerialExecutor, make_executor, run_batch, run_scene  # noqa: E402
from smem_core.cli import main  # noqa: E402
from smem_core.errors import SmemError  # noqa: E402
from smem_core.output import RunFolder, atomic_write  # noqa: E402

# the kill test's task is defined here; the workers cannot import this module, so it travels by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def scene(name, youngs=1e5):
    return {
        "name": name,
        "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "degree": 2},
        "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
        "materials": [{"type": "neohookean", "youngs_modulus": youngs, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}],
        "integrator": {"type": "linearly_implicit_euler", "dt": 0.01, "solver": "direct"},
        "steps": 8, "steps_per_frame": 2, "output": [],
    }


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def cluster():
    with DaskExecutor(n_workers=2) as ex:
        yield ex


@pytest.fixture
def scenes(tmp_path):
    paths = []
    for i, e in enumerate([1e5, 2e5, 4e5]):
        p = tmp_path / "scenes" / f"s{i}.json"
        p.parent.mkdir(exist_ok=True)
        p.write_text(json.dumps(scene(f"s{i}", e)))
        paths.append(p)
    return paths


def _frames(out: Path) -> list[np.ndarray]:
    run = RunFolder(out)
    run._manifest = json.loads((out / "run.json").read_text())
    return [run.load_state(f)["q"] for f in range(run.last_complete_frame() + 1)]


def _same_frames(a: Path, b: Path) -> None:
    fa, fb = _frames(a), _frames(b)
    assert len(fa) == len(fb) == 5  # frame 0 and one per 2 of 8 steps
    for x, y in zip(fa, fb):
        np.testing.assert_array_equal(x, y)


def test_a_batch_on_two_workers_gives_the_frames_of_serial_runs(cluster, scenes, tmp_path):
    serial = run_batch(scenes, tmp_path / "serial", SerialExecutor())
    dask = run_batch(scenes, tmp_path / "dask", cluster)
    assert [r["status"] for r in dask["runs"]] == ["finished"] * 3
    assert [r["name"] for r in dask["runs"]] == ["s0", "s1", "s2"]  # in the order given
    for s in ("s0", "s1", "s2"):
        _same_frames(tmp_path / "serial" / s, tmp_path / "dask" / s)
    # the stiffer the box, the less it sags: the runs are not copies of one another
    sag = [_frames(tmp_path / "dask" / s)[-1] for s in ("s0", "s1", "s2")]
    assert not np.array_equal(sag[0], sag[1])
    workers = {r["machine"]["worker"] for r in dask["runs"]}
    assert None not in workers and workers <= set(cluster.client.scheduler_info()["workers"])
    assert all(r["machine"]["pid"] != os.getpid() for r in dask["runs"])
    assert all(r["machine"]["worker"] is None and r["machine"]["pid"] == os.getpid() for r in serial["runs"])
    assert dask["executor"]["workers"] == 2 and dask["executor"]["threads_per_worker"] == [1]
    lines = (tmp_path / "dask" / "batch.csv").read_text().splitlines()
    assert len(lines) == 4 and lines[0].startswith("name,status,frames") and "worker" in lines[0]
    assert "| s2 | finished | 5 |" in (tmp_path / "dask" / "batch.md").read_text()
    assert json.loads((tmp_path / "dask" / "batch.json").read_text())["counts"] == {"finished": 3}


def _dies_once(job, marker_dir):
    """The batch task, except that the first run of s1 kills its worker process after frame 1."""
    marker = Path(marker_dir) / f"{job['name']}.killed"
    if job["name"] == "s1" and not marker.exists():
        from smem_core import output

        done = output.RunFolder.frame_done

        def frame_done(self, frame, t, state):
            done(self, frame, t, state)
            if frame == 1:
                marker.write_text(str(os.getpid()))
                os.kill(os.getpid(), signal.SIGKILL)  # the worker dies in the middle of the run

        output.RunFolder.frame_done = frame_done
    return run_scene(job)


def test_a_killed_worker_loses_no_run_and_the_retry_resumes_from_the_last_frame(cluster, scenes, tmp_path):
    run_batch(scenes, tmp_path / "serial", SerialExecutor())
    task = functools.partial(_dies_once, marker_dir=str(tmp_path))
    result = run_batch(scenes, tmp_path / "dask", cluster, task=task)
    killed_pid = int((tmp_path / "s1.killed").read_text())
    assert [r["status"] for r in result["runs"]] == ["finished"] * 3
    s1 = result["runs"][1]
    assert s1["machine"]["pid"] != killed_pid  # finished by another worker process
    assert s1["resumed_after_frame"] == 1 and [r["after_frame"] for r in s1["resumed"]] == [1]
    for s in ("s0", "s1", "s2"):
        _same_frames(tmp_path / "serial" / s, tmp_path / "dask" / s)


def test_a_suite_on_dask_measures_what_the_serial_suite_measures(cluster, tmp_path):
    from smem_core.bench.harness import run_suite

    suite = {"name": "tiny", "scene": {"geometry": {"type": "box", "lower": [0, 0, 0], "upper": [1.0, 0.5, 0.25]},
                                       "tessellation": {"resolution": 4},
                                       "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 2}},
             "measures": ["volume"],
             "sweep": {"cartesian": {"quadrature.rule": ["midpoint", "gauss_legendre"]}}, "repeats": 1, "warmup": 0}
    serial = run_suite(suite, tmp_path / "serial", plots=False, log=lambda *a: None)
    dask = run_suite(suite, tmp_path / "dask", plots=False, log=lambda *a: None, executor=cluster)
    assert [r["label"] for r in dask["rows"]] == [r["label"] for r in serial["rows"]]
    for a, b in zip(serial["rows"], dask["rows"]):
        assert b["status"] == "ok" and b["values"]["volume"] == a["values"]["volume"]
        assert b["machine"]["worker"] in cluster.client.scheduler_info()["workers"]
    assert abs(dask["rows"][1]["values"]["volume"] - 0.125) < 1e-9  # Gauss-Legendre: the box's 1 x 0.5 x 0.25
    assert dask["environment"]["executor"]["type"] == "dask"
    header = (tmp_path / "dask" / "results.csv").read_text().splitlines()[0]
    assert "machine.worker" in header and "machine.hostname" in header
    assert "| worker |" in (tmp_path / "dask" / "results.md").read_text()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("command", ["batch", "bench"])
def test_an_unreachable_scheduler_is_a_clear_error_and_exit_2_within_seconds(command, scenes, tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_closed_port()}"
    if command == "batch":
        argv = ["batch", str(scenes[0]), "--out", str(tmp_path / "out"), "--executor", f"dask={address}"]
    else:
        suite = tmp_path / "suite.json"
        suite.write_text(json.dumps({"name": "t", "scene": scene("t"), "measures": ["volume"]}))
        argv = ["bench", str(suite), "--out", str(tmp_path / "out"), "--executor", f"dask={address}", "--quiet"]
    t0 = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - t0 < 20
    err = capsys.readouterr().err
    assert f"--executor dask={address}: no Dask scheduler answered within 5 s" in err and "Traceback" not in err
    assert not (tmp_path / "out" / "s0").exists()


def test_bad_executor_values_and_occupied_folders_are_errors(scenes, tmp_path, capsys):
    with pytest.raises(SmemError, match="use serial, dask"):
        make_executor("spark")
    with pytest.raises(SmemError, match="give a scheduler address"):
        make_executor("dask=")
    out = tmp_path / "out"
    (out / "s0").mkdir(parents=True)
    (out / "s0" / "notes.txt").write_text("mine")
    assert main(["batch", *map(str, scenes), "--out", str(out), "--executor", "serial"]) == 2
    assert "holds files of an earlier run; use --resume" in capsys.readouterr().err
    twin = tmp_path / "twin.json"
    twin.write_text(json.dumps(scene("s0")))
    assert main(["batch", str(scenes[0]), str(twin), "--out", str(tmp_path / "o2"), "--executor", "serial"]) == 2
    assert "give the scenes different" in capsys.readouterr().err


def _write_many(path: str, byte: int, n: int) -> None:
    blob = bytes([byte]) * 2_000_000
    for _ in range(n):
        atomic_write(path, lambda tmp: Path(tmp).write_bytes(blob), sync=False)


def test_two_processes_writing_one_cache_key_at_once_leave_a_complete_file(tmp_path):
    # the preprocessing cache writes through atomic_write: a unique temporary file, then os.replace
    target = tmp_path / "preprocess" / "key.npz"
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_write_many, args=(str(target), b, 40)) for b in (1, 2)]
    for p in procs:
        p.start()
    seen = set()
    while any(p.is_alive() for p in procs):
        try:
            data = target.read_bytes()
        except FileNotFoundError:
            continue
        assert len(data) == 2_000_000 and len(set(data)) == 1  # whole, and from one writer
        seen.add(data[0])
    for p in procs:
        p.join()
        assert p.exitcode == 0
    assert target.read_bytes() in (bytes([1]) * 2_000_000, bytes([2]) * 2_000_000)
    assert [p.name for p in target.parent.iterdir()] == ["key.npz"]  # no temporary file left
