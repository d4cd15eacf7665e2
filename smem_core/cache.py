"""The preprocessing cache: verified entries, a size limit with least-recently-used eviction.

Folder: ``$SMEM_CACHE_DIR`` (default ``~/.cache/smem``), sub-folder ``preprocess/``. An entry
is two files: ``<key>.npz`` (a :class:`~smem_core.dynamics.Discretisation`) and ``<key>.json``
(its SHA-256, size in bytes and creation time; its modification time is the entry's last use).
An entry is verified before it is used: a missing, truncated, empty, altered or unreadable
file is reported, removed and recomputed by the caller. ``$SMEM_CACHE_MAX`` bounds the
folder's size (bytes, or with a suffix ``K``, ``M``, ``G``, ``T`` for powers of 1024; default
``4G``; ``0`` keeps nothing; ``none`` no limit): after each new entry the least recently used
entries are removed until the rest fit.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from .errors import SmemError

SUBDIR = "preprocess"
DEFAULT_MAX = 4 * 1024 ** 3
_UNITS = {"": 1, "B": 1, "K": 1024, "M": 1024 ** 2, "G": 1024 ** 3, "T": 1024 ** 4}


def cache_dir() -> Path:
    """``$SMEM_CACHE_DIR``, default ``~/.cache/smem``."""
    env = os.environ.get("SMEM_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "smem"


def cache_max() -> int | None:
    """The size limit [bytes] from ``$SMEM_CACHE_MAX`` (None: no limit)."""
    raw = os.environ.get("SMEM_CACHE_MAX", "").strip()
    if not raw:
        return DEFAULT_MAX
    if raw.lower() in ("none", "unlimited"):
        return None
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([KMGT]?)(?:I?B)?", raw.upper())
    if not m:
        raise SmemError(f"SMEM_CACHE_MAX={raw!r}: give a size in bytes, e.g. 2G, 500M or 1000000 (0: keep nothing, "
                        "none: no limit)")
    return int(float(m.group(1)) * _UNITS[m.group(2)])


@dataclass
class Entry:
    """One cache entry: its key, data file, size [bytes] and last use (POSIX time [s])."""

    key: str
    path: Path
    size: int
    last_used: float

    @property
    def meta_path(self) -> Path:
        return self.path.with_suffix(".json")


def _folder() -> Path:
    return cache_dir() / SUBDIR


def entry_path(key: str) -> Path:
    """The data file of ``key``'s entry."""
    return _folder() / f"{key}.npz"


def _remove(key: str) -> None:
    for p in (entry_path(key), entry_path(key).with_suffix(".json")):
        try:
            p.unlink()
        except FileNotFoundError:
            pass


def load(key: str):
    """``(discretisation or None, problem)``: the verified entry of ``key``; ``problem`` says why a file
    that was there could not be used (it is then removed), empty when there was no entry or it was fine."""
    from .dynamics.discretisation import Discretisation

    path = entry_path(key)
    meta_path = path.with_suffix(".json")
    if not path.exists() and not meta_path.exists():
        return None, ""
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        expected = meta["sha256"] if isinstance(meta, dict) else None
        if not isinstance(expected, str):
            raise ValueError("no checksum")
    except FileNotFoundError:
        problem = f"cache entry {path} has no checksum file {meta_path.name}"
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        problem = f"cache entry {path}: unreadable checksum file ({exc})"
    else:
        try:
            payload = path.read_bytes()
        except OSError as exc:
            problem = f"cache entry {path} cannot be read ({exc})"
        else:
            digest = hashlib.sha256(payload).hexdigest()
            if digest != expected:
                problem = (f"cache entry {path} is damaged ({len(payload)} bytes, SHA-256 {digest[:12]}..., "
                           f"expected {meta.get('size', '?')} bytes, {expected[:12]}...)")
            else:
                try:
                    disc = Discretisation.load(io.BytesIO(payload))
                except Exception as exc:  # a file whose checksum matches but that this version cannot read
                    problem = f"cache entry {path} cannot be read ({type(exc).__name__}: {exc})"
                else:
                    try:
                        os.utime(meta_path)  # its last use, for the least-recently-used eviction
                    except OSError:
                        pass
                    return disc, ""
    _remove(key)
    return None, problem + "; removed, recomputed"


def store(key: str, disc) -> list[str]:
    """Write ``key``'s entry (data, then its checksum), then evict down to :func:`cache_max`; returns
    what was evicted (messages). Raises OSError when the folder cannot be written."""
    from .output import atomic_write, atomic_write_text

    limit = cache_max()
    if limit == 0:
        return []
    path = entry_path(key)
    sums: dict = {}

    def write(tmp: Path) -> None:
        disc.save(tmp)
        payload = tmp.read_bytes()
        sums.update(sha256=hashlib.sha256(payload).hexdigest(), size=len(payload))

    atomic_write(path, write, sync=False)
    meta = {"format": "smem-cache", "sha256": sums["sha256"], "size": sums["size"],
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    atomic_write_text(path.with_suffix(".json"), json.dumps(meta) + "\n", sync=False)
    return evict(limit, keep=key)


def entries() -> list[Entry]:
    """Every entry in the cache folder, most recently used first."""
    folder = _folder()
    if not folder.is_dir():
        return []
    out = []
    for p in folder.glob("*.npz"):
        meta = p.with_suffix(".json")
        try:
            size = p.stat().st_size + (meta.stat().st_size if meta.exists() else 0)
            used = meta.stat().st_mtime if meta.exists() else p.stat().st_mtime
        except FileNotFoundError:
            continue
        out.append(Entry(p.stem, p, size, used))
    return sorted(out, key=lambda e: -e.last_used)


def evict(limit: int | None, keep: str | None = None) -> list[str]:
    """Remove the least recently used entries until the rest take at most ``limit`` bytes (never ``keep``)."""
    if limit is None:
        return []
    done = []
    listed = entries()
    total = sum(e.size for e in listed)
    for e in reversed(listed):
        if total <= limit:
            break
        if e.key == keep:
            continue
        _remove(e.key)
        total -= e.size
        done.append(f"evicted {e.path.name} ({e.size} bytes) to keep the cache under {limit} bytes")
    return done


def clear() -> tuple[int, int]:
    """Remove every entry (and leftover temporary files); returns ``(entries, bytes)`` removed."""
    listed = entries()
    for e in listed:
        _remove(e.key)
    folder = _folder()
    if folder.is_dir():
        for p in folder.iterdir():
            if p.is_file() and (p.name.startswith(".") and ".tmp" in p.name or p.suffix == ".json"):
                p.unlink()
    return len(listed), sum(e.size for e in listed)
