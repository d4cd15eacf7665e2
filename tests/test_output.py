"""The run folder: atomic files, manifest, checkpoints, resume and its refusals, summary."""
import json
import os

import numpy as np
import pytest

from smem_core.errors import SmemError
from smem_core.output import (
    RunFolder,
    RunFolderError,
    atomic_write,
    atomic_write_text,
    frame_name,
    frame_of,
    hash_scene,
    json_safe,
)


def _state(k: int) -> dict:
    q = np.arange(12.0).reshape(4, 3) + k
    return {"q": q, "v": -q, "t": np.float64(0.1 * k), "step": np.int64(10 * k)}


def _run(path, frames: int, scene_hash: str = "h1") -> RunFolder:
    run = RunFolder(path)
    run.begin(scene_hash, source="scene.json")
    for k in range(frames):
        run.frame_done(k, 0.1 * k, _state(k))
    return run


def test_frame_names_round_trip():
    assert frame_name(42, ".vtu") == "frame_000042.vtu"
    assert frame_of("frame_000042.vtu") == 42
    assert frame_of("series.pvd") is None
    assert frame_of(".frame_000042.vtu.x1.tmp.vtu") is None


def test_atomic_write_leaves_nothing_when_the_writer_fails(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "old")

    def bad(tmp):
        tmp.write_text("half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(target, bad)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_write_temp_file_keeps_the_suffix(tmp_path):
    seen = []
    atomic_write(tmp_path / "x.vtu", lambda tmp: (seen.append(tmp), tmp.write_text("1")))
    assert seen[0].suffix == ".vtu" and seen[0].parent == tmp_path and seen[0].name.startswith(".")


def test_manifest_lists_frames_times_and_status(tmp_path):
    run = _run(tmp_path / "r", 3)
    m = json.loads((tmp_path / "r" / "run.json").read_text())
    assert m["status"] == "running" and m["scene"] == {"source": "scene.json", "hash": "h1"}
    assert m["frames_completed"] == 3
    assert [e["frame"] for e in m["frames"]] == [0, 1, 2]
    assert [e["time"] for e in m["frames"]] == [0.0, 0.1, 0.2]
    assert all(e["wall_s"] >= 0 for e in m["frames"])
    assert run.last_complete_frame() == 2
    assert run.frame_time(1) == 0.1


def test_checkpoint_round_trip_and_missing_frames(tmp_path):
    run = _run(tmp_path / "r", 2)
    s = run.load_state(1)
    for key, val in _state(1).items():
        np.testing.assert_array_equal(s[key], val)
    assert s["step"].dtype == np.int64
    with pytest.raises(RunFolderError, match="no checkpoint of frame 5"):
        run.load_state(5)


def test_frames_must_come_in_order(tmp_path):
    run = _run(tmp_path / "r", 1)
    with pytest.raises(RunFolderError, match="frame 1 is the next"):
        run.frame_done(3, 0.3, _state(3))


def test_checkpoint_written_before_manifest(tmp_path, monkeypatch):
    """A crash while the checkpoint is written leaves the manifest at the previous frame."""
    run = _run(tmp_path / "r", 2)

    def broken_savez(*a, **k):
        raise OSError("killed")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError):
        run.frame_done(2, 0.2, _state(2))
    monkeypatch.undo()
    run.release()  # the killed process's lock goes with it
    again = RunFolder(tmp_path / "r")
    assert again.begin("h1", resume=True) == 1
    assert not (tmp_path / "r" / "state" / frame_name(2, ".npz")).exists()
    assert not any(p.name.startswith(".") for p in (tmp_path / "r" / "state").iterdir())


def test_fresh_run_refuses_a_used_folder_unless_overwrite(tmp_path):
    _run(tmp_path / "r", 2)
    with pytest.raises(RunFolderError, match="holds a previous run.*--resume.*--overwrite"):
        RunFolder(tmp_path / "r").begin("h1")
    (tmp_path / "r" / "keep.txt").write_text("mine")
    run = RunFolder(tmp_path / "r")
    assert run.begin("h2", overwrite=True) is None
    assert run.last_complete_frame() is None
    assert not (tmp_path / "r" / "state" / frame_name(0, ".npz")).exists()
    assert (tmp_path / "r" / "keep.txt").read_text() == "mine"  # not the run's: left alone


def test_folder_that_is_not_a_run_folder_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    for overwrite in (False, True):
        with pytest.raises(RunFolderError, match="not a run folder"):
            RunFolder(tmp_path).begin("h", overwrite=overwrite)
    assert (tmp_path / "notes.txt").exists()


def test_resume_with_other_scene_hash_is_a_clear_error(tmp_path):
    _run(tmp_path / "r", 2, scene_hash="aaaa1111")
    with pytest.raises(SmemError, match="different scene.*aaaa1111.*bbbb2222"):
        RunFolder(tmp_path / "r").begin("bbbb2222", resume=True)


def test_resume_without_a_run_is_a_clear_error(tmp_path):
    with pytest.raises(RunFolderError, match="nothing to resume"):
        RunFolder(tmp_path / "new").begin("h", resume=True)


def test_resume_removes_later_files_and_continues(tmp_path):
    root = tmp_path / "r"
    run = _run(root, 3)
    # a frame 3 that was written but never completed, and a temporary file of a killed write
    (root / "frames" / "w").mkdir(parents=True)
    for k in range(5):
        (root / "frames" / "w" / frame_name(k, ".txt")).write_text(str(k))
    (root / "frames" / "w" / ".frame_000004.txt.abc.tmp.txt").write_text("half")
    np.savez(root / "state" / frame_name(3, ".npz"), q=np.zeros(3))
    run.fail("boom")
    assert json.loads((root / "run.json").read_text())["status"] == "failed"

    again = RunFolder(root)
    assert again.begin("h1", resume=True) == 2
    assert again.resumed
    assert sorted(p.name for p in (root / "frames" / "w").iterdir()) == [frame_name(k, ".txt") for k in range(3)]
    assert sorted(p.name for p in (root / "state").iterdir()) == [frame_name(k, ".npz") for k in range(3)]
    again.frame_done(3, 0.3, _state(3))
    m = again.manifest
    assert m["status"] == "running" and m["message"] == ""
    assert [e["frame"] for e in m["frames"]] == [0, 1, 2, 3]
    assert m["resumed"][0]["after_frame"] == 2


def test_write_file_records_files_per_frame_and_for_the_run(tmp_path):
    run = RunFolder(tmp_path)
    run.begin("h")
    run.write_file("frames/w/frame_000000.txt", lambda tmp: tmp.write_text("0"), frame=0)
    run.write_file("frames/w/index.txt", lambda tmp: tmp.write_text("i"))
    run.frame_done(0, 0.0, {"q": np.zeros(3)})
    run.write_file(tmp_path / "frames" / "w" / "late.txt", lambda tmp: tmp.write_text("l"), frame=0)
    run.finish({})
    m = json.loads((tmp_path / "run.json").read_text())
    assert m["frames"][0]["files"] == ["frames/w/frame_000000.txt", "frames/w/late.txt"]
    assert m["files"] == ["frames/w/index.txt"]
    with pytest.raises(ValueError, match="outside the run folder"):
        run.write_file(tmp_path.parent / "escape.txt", lambda tmp: tmp.write_text("x"))


def test_finish_writes_json_safe_summary(tmp_path):
    run = _run(tmp_path / "r", 1)
    path = run.finish({
        "dofs": np.int64(96),
        "quadrature_points": np.int32(1000),
        "preprocessing_s": {"weights": np.float32(0.5), "fit": 1.25},
        "step_s": np.array([0.01, 0.02]),
        "energy": [np.float64(1.0), float("nan")],
        "shape": (2, 3),
        "converged": np.bool_(True),
    })
    data = json.loads(path.read_text())
    assert data == {
        "dofs": 96, "quadrature_points": 1000, "preprocessing_s": {"weights": 0.5, "fit": 1.25},
        "step_s": [0.01, 0.02], "energy": [1.0, None], "shape": [2, 3], "converged": True,
        "status": "finished", "reason": "",
    }
    m = json.loads((tmp_path / "r" / "run.json").read_text())
    assert m["status"] == "finished" and m["summary"] == "summary.json"


def test_stop_and_fail_keep_message(tmp_path):
    run = _run(tmp_path / "r", 1)
    run.stop()
    assert run.manifest["status"] == "stopped"
    run.fail("solver diverged at step 7")
    m = json.loads((tmp_path / "r" / "run.json").read_text())
    assert m["status"] == "failed" and m["message"] == "solver diverged at step 7"


def test_json_safe_rejects_unknown_objects():
    with pytest.raises(TypeError, match="object"):
        json_safe({"x": object()})
    assert json_safe({1: np.arange(2)}) == {"1": [0, 1]}


def test_hash_scene_depends_on_scene_and_files_only(tmp_path):
    f = tmp_path / "m.json"
    f.write_text("A")
    a = hash_scene({"b": 1, "a": [1.0, 2]}, [f])
    assert a == hash_scene({"a": [1.0, 2], "b": 1}, [f])  # key order does not matter
    assert a != hash_scene({"a": [1.0, 2], "b": 2}, [f])
    f.write_text("B")
    assert a != hash_scene({"b": 1, "a": [1.0, 2]}, [f])


def test_using_the_folder_before_begin_is_an_error(tmp_path):
    with pytest.raises(RunFolderError, match="has not begun"):
        RunFolder(tmp_path).frame_done(0, 0.0, {})
    assert not os.listdir(tmp_path)


def test_a_relative_run_folder_keeps_every_file_inside_it(tmp_path, monkeypatch):
    # writers get their folder from the run and write through write_file; with a
    # relative run path the two must not be joined twice
    monkeypatch.chdir(tmp_path)
    run = RunFolder("out/run")
    run.begin("hash")
    folder = run.writer_folder("vtu")
    target = run.write_file(folder / "a.txt", lambda p: p.write_text("x"), frame=None)
    assert target == tmp_path / "out" / "run" / "frames" / "vtu" / "a.txt"
    assert target.read_text() == "x" and not (tmp_path / "out" / "run" / "out").exists()
