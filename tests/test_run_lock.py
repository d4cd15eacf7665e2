"""A live run locks its folder (a second run, --overwrite or --resume refused, naming the holder's PID; a dead
holder's lock is stale and taken over), and nothing is written or deleted through a symlink leaving --out."""
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from smem_core.cli import main
from smem_core.output import RunFolder, RunFolderError

LOCK = ".smem-run.lock"  # the lock file's name (a documented part of the run-folder layout)
from smem_core.simulation import simulate
from small_scenes import frames, isolated_cache, small_box  # noqa: F401 (isolated_cache: autouse fixture)


def scene(**over):
    return small_box(**{"loads": [], "materials": [{"type": "linear", "youngs_modulus": 1e5, "density": 1000.0}], "integrator": {"type": "linearly_implicit_euler", "dt": 0.01}, "steps": 4, **over})




def _state(k):
    return {"q": np.full((2, 3), float(k))}


HOLDER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from smem_core.output import RunFolder
    run = RunFolder(sys.argv[1])
    run.begin("live-run")
    run.frame_done(0, 0.0, {"q": np.zeros((2, 3))})
    print("ready", flush=True)
    time.sleep(60)
""")


def test_a_live_run_s_folder_is_neither_overwritten_nor_resumed(tmp_path, capsys):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        path = tmp_path / "s.json"
        path.write_text(json.dumps(scene()))
        for extra in (["--overwrite"], ["--resume"], []):
            code = main(["run", str(path), "--out", str(out), "--no-progress", *extra])
            err = capsys.readouterr().err
            assert code == 2 and f"is in use by a running smem run (PID {proc.pid}" in err, (extra, err)
            assert "Traceback" not in err
        # the live run's files are untouched
        m = json.loads((out / "run.json").read_text())
        assert m["status"] == "running" and m["scene"]["hash"] == "live-run" and (out / "state").is_dir()
        # killed with -9, the holder's lock goes with it: the folder can be overwritten now
        proc.kill()
        proc.wait(timeout=10)
        assert (out / LOCK).exists()  # the stale lock file is still there
        assert main(["run", str(path), "--out", str(out), "--no-progress", "--overwrite"]) == 0
        assert json.loads((out / "run.json").read_text())["status"] == "finished"
        assert not (out / LOCK).exists()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_two_run_folders_of_one_process_on_one_path_and_a_stale_lock_file(tmp_path):
    first = RunFolder(tmp_path / "r")
    first.begin("h")
    with pytest.raises(RunFolderError, match=rf"PID {os.getpid()}\b"):
        RunFolder(tmp_path / "r").begin("h", overwrite=True)
    first.frame_done(0, 0.0, _state(0))
    first.fail("done")  # ending the run releases the lock
    # a lock file left by a process that no longer exists (and holds no flock) is stale
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / "r" / LOCK).write_text(json.dumps({"pid": int(dead.stdout), "host": os.uname().nodename}))
    again = RunFolder(tmp_path / "r")
    assert again.begin("h", resume=True) == 0
    assert again.stale_lock["pid"] == int(dead.stdout)
    assert json.loads((tmp_path / "r" / LOCK).read_text())["pid"] == os.getpid()


def test_resume_does_not_delete_through_a_symlink_out_of_the_folder(tmp_path):
    root, elsewhere = tmp_path / "r", tmp_path / "elsewhere"
    elsewhere.mkdir()
    victim = elsewhere / "frame_000007.txt"  # resume would prune a frame file numbered after the last frame
    victim.write_text("not the run's")
    run = RunFolder(root)
    run.begin("h")
    run.frame_done(0, 0.0, _state(0))
    run.stop()
    (root / "frames").mkdir()
    os.symlink(elsewhere, root / "frames" / "w")
    with pytest.raises(RunFolderError, match=r"frames/w: a symbolic link to .*elsewhere, outside the run folder"):
        RunFolder(root).begin("h", resume=True)
    assert victim.read_text() == "not the run's"
    assert not (root / LOCK).exists()  # the refused run released its lock


def test_writes_and_overwrite_do_not_go_through_a_symlink_out_of_the_folder(tmp_path):
    root, elsewhere = tmp_path / "r", tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.npz").write_text("x")
    simulate(scene(), root, log=None)
    # state/ replaced by a link out of the folder: --overwrite must not empty the target
    import shutil

    shutil.rmtree(root / "state")
    os.symlink(elsewhere, root / "state")
    with pytest.raises(RunFolderError, match=r"state: a symbolic link to .*outside the run folder"):
        simulate(scene(), root, overwrite=True, log=None)
    assert sorted(p.name for p in elsewhere.iterdir()) == ["keep.npz"]
    # a writer's file that is a link out of the folder is not written through either
    run = RunFolder(tmp_path / "w")
    run.begin("h")
    folder = run.writer_folder("vtu")
    os.symlink(elsewhere / "keep.npz", folder / "frame_000000.vtu")
    with pytest.raises(RunFolderError, match="outside the run folder"):
        run.write_file(folder / "frame_000000.vtu", lambda tmp: tmp.write_text("new"), frame=0)
    assert (elsewhere / "keep.npz").read_text() == "x"
    # a link that stays inside the folder is fine
    os.symlink(folder, tmp_path / "w" / "alias")
    run.write_file(tmp_path / "w" / "alias" / "index.txt", lambda tmp: tmp.write_text("ok"))
    assert (folder / "index.txt").read_text() == "ok"
