"""The helpers every model file format shares.

Reading and writing by suffix is the registry's (``Registry.read_model`` /
``write_model``; ``smem.load_model`` / ``smem.write_model``), which asks for the
model file source whose ``suffixes`` / ``write_suffixes`` hold the file's suffix,
so a plugin's format works like a built-in one. The format modules (iges, rhino,
smem_json, mesh) import the helpers here; this module imports none of them.
Every reader ends with :func:`check_model`.
Errors are :class:`~smem_core.errors.GeometryError` naming the file and the part.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_core.params import Param

#: area below this fraction of the squared bounding-box diagonal makes a part degenerate
DEGENERATE_AREA = 1e-12

#: the ``path`` parameter of every model file source
PATH = {"path": Param("path", "model file, relative to the scene file")}


# --------------------------------------------------------------------------- shared helpers


def require_file(path: str | os.PathLike) -> Path:
    """``path`` as a :class:`Path`, or a GeometryError if it is not an existing file."""
    p = Path(path)
    if not p.exists():
        raise GeometryError("file not found", source=str(p))
    if not p.is_file():
        raise GeometryError("is not a file (a model file was expected)", source=str(p))
    return p


def part_error(err: GeometryError, source: str, index: int) -> GeometryError:
    """Re-address a part's own error (which knows only the part's name) to file ``source``, part ``index``."""
    msg = str(err)
    if err.part is not None:
        prefix = f"part {err.part}: "
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
        if err.part not in ("", "<unnamed>"):
            msg = f"(name {err.part!r}) {msg}"
    return GeometryError(msg, source=source, part=index)


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Call ``write(tmp)`` for a temporary file in ``path``'s folder, then move it onto ``path``.

    Nothing is left at ``path`` (nor a temporary file) if ``write`` fails.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise GeometryError("the folder to write into does not exist", source=str(target))
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=folder)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def is_clamped(degree: int, knots: np.ndarray) -> bool:
    """Whether the first and the last ``degree + 1`` knots are equal."""
    k = np.asarray(knots, dtype=float)
    return bool(np.ptp(k[: degree + 1]) == 0 and np.ptp(k[-degree - 1:]) == 0)


def _clamp_start(p: int, U: np.ndarray, Pw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clamp the start of a knot vector at the domain start ``U[p]`` (Pw: (n, ..., 4) along axis 0)."""
    t = U[p]
    s = int(np.sum(U == t))
    U, Pw = U.copy(), Pw.copy()
    for _ in range(max(p - s, 0)):
        # Boehm insertion of t once (Piegl & Tiller, The NURBS Book, eq. 5.15 / A5.1)
        k = int(np.searchsorted(U, t, side="right")) - 1
        mult = int(np.sum(U == t))
        i = np.arange(k - p + 1, k - mult + 1)
        alpha = ((t - U[i]) / (U[i + p] - U[i])).reshape((-1,) + (1,) * (Pw.ndim - 1))
        Q = np.concatenate([Pw[: k - p + 1], alpha * Pw[i] + (1 - alpha) * Pw[i - 1], Pw[k - mult:]])
        Pw, U = Q, np.insert(U, k + 1, t)
    a = int(np.argmax(U == t))  # first knot equal to t: basis functions from a - 1 on reach [t, ...)
    lo = max(a - 1, 0)
    U2 = U[lo:].copy()
    U2[0] = t
    return U2, Pw[lo:]


def clamp_knots(degree: int, knots: np.ndarray, Pw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same B-spline on clamped knots, by knot insertion at both ends of the domain.

    knots: (n + degree + 1,) any non-decreasing vector; Pw: (n, ..., 4) homogeneous
    (weighted) control points along axis 0. The domain ``[U[p], U[n]]`` and the
    geometry on it are kept; control points outside it are dropped.
    """
    U = np.asarray(knots, dtype=float)
    p = int(degree)
    if is_clamped(p, U):
        return U, Pw
    U, Pw = _clamp_start(p, U, Pw)
    Ur, Pr = _clamp_start(p, -U[::-1], Pw[::-1])
    return -Ur[::-1], Pr[::-1].copy()


def check_model(model: Model, source: str | None = None) -> Model:
    """Check a model after reading (or before writing); returns it unchanged.

    Raises GeometryError naming ``source`` and the part for: no parts, control
    points that are NaN or inf, non-finite or non-positive weights, and
    degenerate parts whose area is below ``1e-12 x`` the squared diagonal of
    their bounding box (zero-area surfaces give singular fits and no samples).
    """
    src = source if source is not None else (model.source or None)
    if not model.parts:
        raise GeometryError("the model has no parts (a model needs at least one surface)", source=src)
    for i, part in enumerate(model.parts):
        label = f"{part.family} part {part.name!r}: " if part.name else ""
        cp = np.asarray(part.control_points, dtype=float)
        bad = ~np.isfinite(cp).all(axis=1)
        if bad.any():
            j = int(np.argmax(bad))
            raise GeometryError(
                f"{label}control point {j} = {cp[j].tolist()} is not finite; every coordinate must be a finite number",
                source=src,
                part=i,
            )
        w = getattr(part, "weights", None)
        if w is not None:
            w = np.asarray(w, dtype=float)
            if not (np.isfinite(w).all() and (w > 0).all()):
                j = int(np.argmax(~(np.isfinite(w) & (w > 0)).reshape(-1)))
                raise GeometryError(
                    f"{label}weight {j} = {w.reshape(-1)[j]!r}; weights must be finite and > 0", source=src, part=i
                )
        diag2 = float(np.sum(np.ptp(cp, axis=0) ** 2))
        # the lowest rule of the part's own sampling is accurate enough to tell zero from non-zero area
        area = float(np.sum(part.sample("gauss_legendre", extra=0).weights))
        if not np.isfinite(area) or area <= DEGENERATE_AREA * diag2:
            raise GeometryError(
                f"{label}degenerate surface: area {area:.3g} is below {DEGENERATE_AREA:g} x its bounding-box "
                f"diagonal squared ({diag2:.3g}); remove the part or fix its control points",
                source=src,
                part=i,
            )
    return model


