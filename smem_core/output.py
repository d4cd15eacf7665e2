"""The run folder: what a run writes, written so that a killed run leaves only valid files.

Layout of a run folder::

    run.json                      manifest: scene, status, completed frames (rewritten after each frame)
    summary.json                  written by :meth:`RunFolder.finish`
    state/frame_000042.npz        checkpoint of frame 42 (the integrator's arrays), for ``--resume``
    frames/<writer>/frame_000042.<ext>   what each writer writes per frame, plus its indexes

Every file is written atomically: into a temporary file in the target's folder
(named ``.<name>.<random>.tmp<ext>``), flushed to disk, then moved onto the
target with :func:`os.replace`. A frame counts as complete once its checkpoint
and then the manifest that lists it are on disk (:meth:`RunFolder.frame_done`),
so a run killed during frame ``N`` keeps frames ``0 .. N-1`` valid and listed,
and never a half-written file. Frames are numbered from 0 (frame 0 is usually
the initial state); times are simulated times in seconds.

A live run holds a lock on its folder (``.smem-run.lock``, an advisory ``flock``
on a file that names the holder's PID): a second run into the folder, with or
without ``--overwrite`` or ``--resume``, is refused with that PID. The kernel
drops the lock when the holder dies (even by ``kill -9``), so a lock file left
behind by a dead run is stale and taken over. No file is written, read or
removed through a symbolic link that leads out of the run folder.
"""
from __future__ import annotations

import datetime as _dt
import errno
import hashlib
import json
import math
import os
import re
import shutil
import socket
import tempfile
import time as _time
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .errors import SmemError
from .timing import stage

MANIFEST = "run.json"
LOCK = ".smem-run.lock"
SUMMARY = "summary.json"
STATE_DIR = "state"
FRAMES_DIR = "frames"
#: the entries a run folder holds; ``overwrite`` removes these and nothing else
RUN_ENTRIES = (MANIFEST, SUMMARY, STATE_DIR, FRAMES_DIR)
FORMAT = "smem-run"
VERSION = 1
STATUSES = ("running", "finished", "stopped", "diverged", "failed")

_FRAME_FILE = re.compile(r"^frame_(\d+)\.")
_TEMP_FILE = re.compile(r"^\..+\.tmp[^/]*$")


class RunFolderError(SmemError):
    """A run folder that cannot be used as asked (names the folder and what to do instead)."""


# --------------------------------------------------------------------------- helpers


def frame_name(frame: int, suffix: str) -> str:
    """File name of a frame: ``frame_000042.vtu`` for ``(42, ".vtu")``."""
    return f"frame_{int(frame):06d}{suffix}"


def frame_of(name: str) -> int | None:
    """The frame number in a file name ``frame_000042.<ext>``, or None for any other name."""
    m = _FRAME_FILE.match(name)
    return int(m.group(1)) if m else None


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None], sync: bool = True) -> Path:
    """Call ``write(tmp)`` for a temporary path in ``path``'s folder, then move it onto ``path``.

    The temporary name ends with ``path``'s suffix (writers that pick the format
    by suffix keep working). If ``write`` raises, neither ``path`` nor a temporary
    file is changed or left. The move alone makes the write atomic for a killed
    process; ``sync`` also flushes the data to disk first (survives a power cut).
    Returns ``path``.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=target.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        if sync:
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target


def atomic_write_text(path: str | os.PathLike, text: str, sync: bool = True) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), sync=sync)


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON data: numpy scalars and arrays become numbers and lists,
    tuples and sets lists, paths strings, dataclasses dicts, dict keys strings, and
    non-finite floats ``None`` (strict JSON has no NaN or infinity)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (set, frozenset)):
        return [json_safe(v) for v in sorted(value, key=repr)]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if is_dataclass(value) and not isinstance(value, type):
        return json_safe(asdict(value))
    raise TypeError(f"cannot write a {type(value).__name__} as JSON: {value!r}")


def hash_scene(scene: Any, files: Iterable[str | os.PathLike] = ()) -> str:
    """SHA-256 (hex) of a scene's canonical JSON and of the bytes of the files it reads.

    scene: the validated, default-filled scene (any JSON-ready data); files: model
    files the scene refers to, so that an edited model changes the hash.
    """
    h = hashlib.sha256()
    h.update(json.dumps(json_safe(_tag_non_finite(scene)), sort_keys=True, separators=(",", ":")).encode("utf-8"))
    for f in files:
        h.update(b"\0file\0")
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _tag_non_finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by a tagged string, so that :func:`json_safe`
    (which writes them as null) cannot make NaN, Infinity and null hash alike."""
    if isinstance(value, dict):
        return {k: _tag_non_finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_tag_non_finite(v) for v in value]
    if isinstance(value, (float, np.floating)) and not math.isfinite(float(value)):
        return f"\0non-finite\0{float(value)!r}"
    if isinstance(value, np.ndarray) and value.dtype.kind == "f" and not np.all(np.isfinite(value)):
        return _tag_non_finite(value.tolist())
    return value


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _read_lock(fd: int) -> dict:
    """What a lock file says about its holder (``pid``, ``host``, ``since``); {} when unreadable."""
    try:
        data = json.loads(os.pread(fd, 4096, 0).decode("utf-8") or "{}")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _alive(holder: dict) -> bool:
    """Whether the process a lock file names still runs (on another host: assumed alive)."""
    pid = holder.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    if holder.get("host") not in (None, socket.gethostname()):
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _locked_message(folder: Path, lock: Path, holder: dict) -> str:
    pid = holder.get("pid", "unknown")
    host = f" on {holder['host']}" if holder.get("host") else ""
    since = f" since {holder['since']}" if holder.get("since") else ""
    return (f"{folder}: is in use by a running smem run (PID {pid}{host}{since}; lock {lock}); the folder is neither "
            f"overwritten nor resumed while that run goes on: wait for it to end, stop it (Ctrl-C or kill {pid}), "
            "or choose another --out")


# --------------------------------------------------------------------------- the run folder


class RunFolder:
    """The output folder of one run: manifest, checkpoints, the writers' files and the summary.

    Use: ``begin`` once, then per frame the writers write (through
    :meth:`write_file`) and :meth:`frame_done` records the frame; at the end
    :meth:`finish`, :meth:`stop` or :meth:`fail`. Constructing only stores the path.
    ``sync``: flush every file to disk before it replaces the old one (see :func:`atomic_write`).
    """

    def __init__(self, path: str | os.PathLike, sync: bool = True):
        self.path = Path(path).absolute()  # relative writer paths must not be joined twice
        self.sync = bool(sync)
        self._manifest: dict | None = None
        self._pending: dict[int, list[str]] = {}
        self._writer_folders: dict[str, int] = {}
        self._resumed = False
        self._clock = 0.0
        self._lock_fd: int | None = None
        self.stale_lock: dict | None = None  #: the lock file of a dead run that begin took over

    # ------------------------------------------------------------------ paths

    def inside(self, path: str | os.PathLike) -> Path:
        """``path`` (absolute, or relative to the run folder) after checking that it does not lead
        through a symbolic link out of the run folder; raises :class:`RunFolderError` if it does."""
        target = Path(path) if Path(path).is_absolute() else self.path / path
        root = os.path.realpath(self.path)
        real = os.path.realpath(target)
        if os.path.commonpath([root, real]) != root:
            link = target
            for parent in [target, *target.parents]:
                if parent.is_symlink():
                    link = parent
                if parent == self.path:
                    break
            raise RunFolderError(
                f"{link}: a symbolic link to {os.path.realpath(link)}, outside the run folder {self.path}; smem "
                "does not write, read or delete through it: remove the link or choose another --out")
        return target

    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST

    def state_path(self, frame: int) -> Path:
        """Checkpoint file of ``frame``: ``state/frame_000042.npz``."""
        return self.path / STATE_DIR / frame_name(frame, ".npz")

    def writer_folder(self, name: str) -> Path:
        """A folder ``frames/<name>`` for one writer, created; a second writer asking for the
        same name in this run gets ``frames/<name>_2`` (then ``_3``, ...), so the folders
        follow the writers' order in the scene and stay the same when the run is resumed."""
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name) or name.startswith("."):
            raise ValueError(f"writer folder name {name!r}: use letters, digits, '_', '-', '.'")
        n = self._writer_folders.get(name, 0) + 1
        self._writer_folders[name] = n
        folder = self.inside(self.path / FRAMES_DIR / (name if n == 1 else f"{name}_{n}"))
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def relative(self, path: str | os.PathLike) -> str:
        """``path`` relative to the run folder, with '/' separators."""
        return Path(os.path.relpath(Path(path), self.path)).as_posix()

    # ------------------------------------------------------------------ state of the run

    @property
    def manifest(self) -> dict:
        """The manifest as last written (a copy)."""
        return json.loads(json.dumps(self._require()))

    @property
    def resumed(self) -> bool:
        """True after ``begin(..., resume=True)``."""
        return self._resumed

    def completed_frames(self) -> list[dict]:
        """Entries ``{"frame", "time", "wall_s", "files"}`` of the complete frames, in order."""
        return [dict(e) for e in self._require()["frames"]]

    def last_complete_frame(self) -> int | None:
        """Number of the last complete frame, or None when no frame is complete."""
        frames = self._require()["frames"]
        return frames[-1]["frame"] if frames else None

    def frame_time(self, frame: int) -> float:
        """Simulated time [s] of a complete frame."""
        for e in self._require()["frames"]:
            if e["frame"] == frame:
                return float(e["time"])
        raise RunFolderError(f"{self.path}: frame {frame} is not complete")

    def load_state(self, frame: int) -> dict[str, np.ndarray]:
        """The arrays checkpointed for complete frame ``frame`` (as given to :meth:`frame_done`)."""
        last = self.last_complete_frame()
        if last is None or not 0 <= frame <= last:
            done = "no frame is complete" if last is None else f"frames 0..{last} are complete"
            raise RunFolderError(f"{self.path}: no checkpoint of frame {frame} ({done})")
        p = self.inside(self.state_path(frame))
        if not p.is_file():
            raise RunFolderError(f"{p}: checkpoint of complete frame {frame} is missing; the run cannot resume "
                                 "from it (start again without --resume, with overwrite)")
        with np.load(p, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}

    # ------------------------------------------------------------------ lifecycle

    def begin(self, scene_hash: str, resume: bool = False, *, source: str = "", overwrite: bool = False) -> int | None:
        """Start (or resume) the run; returns the last complete frame (None: start from frame 0).

        scene_hash: identifies the scene (see :func:`hash_scene`); source: where the
        scene came from (a file path), recorded in the manifest.
        resume: continue the run in this folder: its manifest must exist and name
        the same scene hash; checkpoints and writer files of frames after the last
        complete one, and temporary files, are removed.
        overwrite: for a fresh run in a folder that holds a previous run, remove
        that run's entries (``run.json``, ``summary.json``, ``state/``, ``frames/``)
        first. A fresh run in a non-empty folder is an error otherwise, and so is
        any non-empty folder that is not a run folder.
        """
        created = not self.path.exists()
        try:
            self._lock()
            if resume:
                self._begin_resume(scene_hash)
            else:
                self._begin_fresh(scene_hash, source, overwrite)
        except BaseException as exc:
            self.release()
            if created and self.path.is_dir() and not any(self.path.iterdir()):
                self.path.rmdir()
            if isinstance(exc, OSError):
                raise RunFolderError(f"{self.path}: cannot use the folder for the run's output: {exc}; choose a "
                                     "folder that can be written") from None
            raise
        self._clock = _time.perf_counter()
        return self.last_complete_frame()

    @property
    def locked(self) -> bool:
        """True while this object holds the folder's lock."""
        return self._lock_fd is not None

    def _lock(self) -> None:
        """Take the folder's lock (creating the folder), or raise :class:`RunFolderError` naming the holder."""
        import fcntl

        if self._lock_fd is not None:
            return
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path}: exists and is not a folder; choose a folder for the run's output")
        self.path.mkdir(parents=True, exist_ok=True)
        lock = self.inside(self.path / LOCK)
        while True:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_lock(fd)
                os.close(fd)
                raise RunFolderError(_locked_message(self.path, lock, holder)) from None
            except OSError as exc:  # a file system without flock: fall back on the PID the file names
                if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    os.close(fd)
                    raise
                holder = _read_lock(fd)
                if holder.get("pid") not in (None, os.getpid()) and _alive(holder):
                    os.close(fd)
                    raise RunFolderError(_locked_message(self.path, lock, holder)) from None
            # the holder may have removed the file between our open and flock: lock the file that is there
            try:
                same = os.stat(lock, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        old = _read_lock(fd)
        self.stale_lock = old if old.get("pid") not in (None, os.getpid()) else None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": _now()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._lock_fd = fd

    def __del__(self):
        self.release()

    def release(self) -> None:
        """Give the folder's lock up (removing the lock file); nothing when it is not held.
        :meth:`end`, :meth:`stop` and :meth:`fail` release it too."""
        fd, self._lock_fd = getattr(self, "_lock_fd", None), None
        if fd is None:
            return
        try:
            lock = self.path / LOCK
            if os.stat(lock, follow_symlinks=False).st_ino == os.fstat(fd).st_ino:
                lock.unlink()
        except OSError:
            pass
        finally:
            os.close(fd)

    def _begin_fresh(self, scene_hash: str, source: str, overwrite: bool) -> None:
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path}: exists and is not a folder; choose a folder for the run's output")
        entries = sorted(p.name for p in self.path.iterdir() if p.name != LOCK) if self.path.is_dir() else []
        if entries:
            if MANIFEST not in entries:
                raise RunFolderError(
                    f"{self.path}: the folder is not empty and is not a run folder (no {MANIFEST}); "
                    "choose a new or empty folder for the run's output")
            if not overwrite:
                raise RunFolderError(
                    f"{self.path}: holds a previous run; resume it (--resume), allow overwriting it "
                    "(--overwrite), or choose another folder")
            for name in RUN_ENTRIES:
                p = self.inside(self.path / name)
                if p.is_symlink():  # a link that stays inside: remove the link, not what it points to
                    p.unlink()
                elif p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
            self._remove_temporaries(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        now = _now()
        self._manifest = {
            "format": FORMAT,
            "version": VERSION,
            "scene": {"source": str(source), "hash": str(scene_hash)},
            "status": "running",
            "message": "",
            "started": now,
            "updated": now,
            "resumed": [],
            "frames_completed": 0,
            "frames": [],
            "files": [],
        }
        self._resumed = False
        self._save_manifest()

    def _begin_resume(self, scene_hash: str) -> None:
        m = self._read_manifest()
        old = m["scene"].get("hash", "")
        if old != scene_hash:
            raise RunFolderError(
                f"{self.path}: cannot resume: the run was made from a different scene (scene hash "
                f"{old[:12]}..., this scene {str(scene_hash)[:12]}...); the scene or a model file it reads "
                "changed. Run without --resume into a new folder, or with --overwrite to replace this run")
        self._manifest = m
        last = self.last_complete_frame()
        self._prune_after(-1 if last is None else last)
        summary = self.inside(self.path / SUMMARY)
        if summary.exists() or summary.is_symlink():
            summary.unlink()
        m["status"] = "running"
        m["message"] = ""
        m.pop("summary", None)
        m["resumed"].append({"at": _now(), "after_frame": last})
        self._resumed = True
        self._save_manifest()

    def _read_manifest(self) -> dict:
        p = self.inside(self.manifest_path)
        if not p.is_file():
            raise RunFolderError(f"{self.path}: nothing to resume (no {MANIFEST}); run without --resume")
        try:
            m = json.loads(p.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise RunFolderError(f"{p}: not a valid run manifest ({e}); run with --overwrite to start again") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise RunFolderError(f"{p}: not an smem run manifest (format {FORMAT!r} expected)")
        if m.get("version") != VERSION:
            raise RunFolderError(f"{p}: run manifest version {m.get('version')!r}, this smem reads {VERSION}")
        frames = m.get("frames")
        if not isinstance(frames, list) or [e.get("frame") for e in frames] != list(range(len(frames))):
            raise RunFolderError(f"{p}: the manifest's frames are not 0, 1, 2, ...; run with --overwrite")
        m.setdefault("resumed", [])
        m.setdefault("files", [])
        return m

    def _prune_after(self, last: int) -> None:
        """Remove checkpoints and frame files numbered after ``last``, and temporary files."""
        for folder in [self.path / STATE_DIR, *self._frame_folders()]:
            if not folder.is_dir():
                continue
            self.inside(folder)
            for p in folder.iterdir():
                k = frame_of(p.name)
                if p.is_file() and k is not None and k > last:
                    p.unlink()
            self._remove_temporaries(folder)
        self._remove_temporaries(self.path)

    def _frame_folders(self) -> list[Path]:
        root = self.path / FRAMES_DIR
        return sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []

    @staticmethod
    def _remove_temporaries(folder: Path) -> None:
        """Remove temporary files left in ``folder`` by an interrupted atomic write."""
        for p in folder.iterdir():
            if p.is_file() and _TEMP_FILE.match(p.name):
                p.unlink()

    # ------------------------------------------------------------------ writing

    def write_file(self, path: str | os.PathLike, write: Callable[[Path], None], frame: int | None = None) -> Path:
        """Write one file of the run atomically (see :func:`atomic_write`) and record it.

        path: inside the run folder (absolute, or relative to it); frame: the frame
        the file belongs to (listed with that frame once it is complete, or at once
        if it already is), or None for a file of the whole run such as an index.
        """
        self._require()
        target = Path(path) if Path(path).is_absolute() else self.path / path
        rel = self.relative(target)
        if rel.startswith("../") or rel == "..":
            raise ValueError(f"{target}: outside the run folder {self.path}")
        self.inside(target)
        atomic_write(target, write, sync=self.sync)
        m = self._manifest
        if frame is None:
            if rel not in m["files"]:
                m["files"].append(rel)
        elif frame < len(m["frames"]):
            files = m["frames"][frame]["files"]
            if rel not in files:
                files.append(rel)
        else:
            files = self._pending.setdefault(int(frame), [])
            if rel not in files:
                files.append(rel)
        return target

    @stage("checkpoint")
    def frame_done(self, frame: int, time: float, state: dict[str, Any]) -> None:
        """Record ``frame`` (simulated ``time`` [s]) as complete: write its checkpoint
        ``state`` (a dict of arrays, e.g. ``q`` (N, 3), ``v`` (N, 3), ``t``, ``step``), then
        the manifest that lists it. Frames must come in order 0, 1, 2, ...."""
        m = self._require()
        expected = len(m["frames"])
        if frame != expected:
            raise RunFolderError(f"{self.path}: frame {frame} done, but frame {expected} is the next one")
        arrays = {str(k): np.asarray(v) for k, v in state.items()}
        if any(a.dtype == object for a in arrays.values()):
            raise TypeError("checkpoint state must be numeric arrays (no Python objects)")

        def save(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)

        atomic_write(self.inside(self.state_path(frame)), save, sync=self.sync)
        now = _time.perf_counter()
        files = self._pending.pop(int(frame), [])
        m["frames"].append({"frame": int(frame), "time": float(time), "wall_s": now - self._clock, "files": files})
        self._clock = now
        m["frames_completed"] = len(m["frames"])
        self._save_manifest()

    def finish(self, summary: dict | None = None) -> Path:
        """Write ``summary.json`` (``summary`` made JSON-safe, see :func:`json_safe`; e.g. DOFs,
        quadrature points, preprocessing time per stage [s], per-step times [s], energies),
        then mark the run finished. Returns the summary's path."""
        return self.end("finished", "", summary)

    def end(self, status: str, reason: str = "", summary: dict | None = None) -> Path:
        """End the run however it ended: write ``summary.json`` (``summary`` plus ``status`` and
        ``reason``), then mark the manifest ``status`` with ``reason`` as its message.

        status: one of ``finished``, ``stopped``, ``diverged``, ``failed``. Returns the summary's path.
        """
        if status not in STATUSES or status == "running":
            raise ValueError(f"status {status!r}: one of {STATUSES[1:]}")
        self._require()
        data = json_safe({**dict(summary or {}), "status": status, "reason": str(reason)})
        target = atomic_write_text(self.inside(self.path / SUMMARY), json.dumps(data, indent=1, allow_nan=False) + "\n", self.sync)
        self._manifest["summary"] = SUMMARY
        self._set_status(status, reason)
        self.release()
        return target

    def stop(self, message: str = "stopped by the user") -> None:
        """Mark the run stopped (interrupted on purpose; it can be resumed) and release the lock."""
        self._set_status("stopped", message)
        self.release()

    def fail(self, message: str) -> None:
        """Mark the run failed with ``message`` (the complete frames stay valid and resumable) and release
        the lock."""
        self._set_status("failed", message)
        self.release()

    # ------------------------------------------------------------------ internals

    def _set_status(self, status: str, message: str) -> None:
        if status not in STATUSES:
            raise ValueError(f"status {status!r}: one of {STATUSES}")
        m = self._require()
        m["status"] = status
        m["message"] = str(message)
        self._save_manifest()

    def _require(self) -> dict:
        if self._manifest is None:
            raise RunFolderError(f"{self.path}: the run has not begun (call begin first)")
        return self._manifest

    def _save_manifest(self) -> None:
        m = self._require()
        m["updated"] = _now()
        atomic_write_text(self.inside(self.manifest_path), json.dumps(json_safe(m), indent=1, allow_nan=False) + "\n", self.sync)
