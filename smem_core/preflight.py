"""Preflight: what a scene's sizes will cost, estimated before anything is built.

Every scene size that drives memory or time (ray grids, points per interval,
voxel grids, a generator's ``slabs`` or ``divisions``, ``geometry.refine``,
``tessellation.resolution``) is turned into counts (rays, quadrature points,
parts, triangles) and bytes before the model is generated or preprocessed.
A count above its limit (:data:`LIMITS`, chosen so preprocessing stays within
minutes) or a total above the machine's available memory is refused with a
:class:`PreflightError` naming the JSON path, the estimate and how to lower it,
unless forced (``smem run/info --force``, or :func:`forced` from Python).

The bytes per item are peak allocations measured with ``tracemalloc`` on the
box and slab-beam generators (``BYTES_PER_*``); they are estimates to order of
magnitude, which is all a refusal needs.
"""
from __future__ import annotations

import contextvars
import math
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator

from .errors import SmemError

if TYPE_CHECKING:  # pragma: no cover
    from .geometry import Model
    from .scene import Scene

#: peak bytes per quadrature point of preprocessing (weights, fits, Gamma and G): 5.8-7.4 kB measured
BYTES_PER_POINT = 6_000
#: bytes per cast ray (origin, direction, hits, intervals)
BYTES_PER_RAY = 200
#: bytes per tessellation triangle (vertices, parameters, BVH)
BYTES_PER_TRIANGLE = 150
#: bytes per model part (surface, samples, tessellation bookkeeping, fit blocks)
BYTES_PER_PART = 20_000

#: the largest count of each kind preflight lets through without force
LIMITS = {
    "rays": 4_000_000,
    "quadrature points": 2_000_000,
    "parts": 50_000,
    "triangles": 20_000_000,
}

_FORCE: contextvars.ContextVar[bool] = contextvars.ContextVar("smem_preflight_force", default=False)


class PreflightError(SmemError):
    """A scene whose estimated size or memory is over the limits (pass ``--force`` to run it anyway)."""


@dataclass(frozen=True)
class SizeEstimate:
    """One estimated size.

    path:  JSON path of the scene value that drives it (``"$.quadrature.grid"``)
    what:  a key of :data:`LIMITS` ("rays", "quadrature points", "parts", "triangles")
    count: estimated number of items
    bytes: estimated peak memory they take [bytes]
    hint:  how to lower it (a sentence fragment)
    """

    path: str
    what: str
    count: float
    bytes: float
    hint: str


@contextmanager
def forced(value: bool = True) -> Iterator[None]:
    """Within this block preflight reports nothing and refuses nothing (``--force``)."""
    token = _FORCE.set(bool(value))
    try:
        yield
    finally:
        _FORCE.reset(token)


def is_forced() -> bool:
    return _FORCE.get()


def human_bytes(n: float) -> str:
    """``3.1e11`` -> ``"310 GB"`` (decimal units)."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} bytes"


def _count(n: float) -> str:
    return f"{n:,.0f}" if n < 1e7 else f"{n:.3g}"


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation: psutil's ``available`` when psutil is installed,
    else ``MemAvailable`` of /proc/meminfo; None where neither is known."""
    try:
        import psutil  # optional: only when already installed

        return int(psutil.virtual_memory().available)
    except Exception:  # noqa: BLE001 - not installed, or no answer on this platform
        pass
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


# ------------------------------------------------------------------ estimates
def parts_estimate(count: float, path: str, hint: str) -> SizeEstimate:
    return SizeEstimate(path, "parts", float(count), float(count) * BYTES_PER_PART, hint)


def ray_estimates(rays: float, points: float, path: str, hint: str, points_path: str | None = None,
                  points_hint: str | None = None) -> list[SizeEstimate]:
    """The rays and the quadrature points of a ray-cast rule."""
    return [
        SizeEstimate(path, "rays", float(rays), float(rays) * BYTES_PER_RAY, hint),
        SizeEstimate(points_path or path, "quadrature points", float(points), float(points) * BYTES_PER_POINT,
                     points_hint or hint),
    ]


def _spans(knots) -> int:
    import numpy as np

    k = np.asarray(knots, dtype=float)
    return max(1, int(np.count_nonzero(np.diff(np.unique(k)) > 0)))


def triangle_estimate(model: "Model", resolution: int) -> SizeEstimate:
    """Triangles of the model's tessellation at ``resolution`` cells per knot span (an upper bound: flat
    polygonal parts take fewer)."""
    tri = 0.0
    for part in model.parts:
        knots = getattr(part, "knots", None)
        su, sv = (_spans(knots[0]), _spans(knots[1])) if knots is not None and len(knots) == 2 else (1, 1)
        tri += 2.0 * (resolution * su) * (resolution * sv)
    return SizeEstimate("$.tessellation.resolution", "triangles", tri, tri * BYTES_PER_TRIANGLE,
                        "lower tessellation.resolution")


def scene_estimates(sc: "Scene") -> list[SizeEstimate]:
    """Estimates known from the scene alone (before the model is built): the generator's parts, and
    the parts after ``geometry.refine`` (the unrefined model is built to count them, when the generator's
    estimate passes)."""
    stage = sc.stage("geometry")
    out: list[SizeEstimate] = []
    estimate = getattr(stage, "estimate", None)
    if callable(estimate):
        out += list(estimate())
    refine = stage.config["refine"]
    if refine and not _refused(out):
        out.append(_refined_parts(stage, refine))
    return out


def _refined_parts(stage, refine: dict) -> SizeEstimate:
    from .refinement import split_counts

    bare = type(stage)(**{**stage.config, "refine": None})
    bare.scene_length_unit = stage.scene_length_unit
    model = bare.load()
    u, v, length, names = int(refine.get("u", 1)), int(refine.get("v", 1)), refine.get("length"), refine.get("parts")
    total = 0
    for p in model.parts:
        if (names is not None and p.name not in names) or not hasattr(p, "split"):
            total += 1
            continue
        a, b = split_counts(p, u, v, None if length is None else float(length))
        total += a * b
    return parts_estimate(total, "$.geometry.refine", "lower geometry.refine (u, v) or raise its length")


def model_estimates(sc: "Scene", model: "Model") -> list[SizeEstimate]:
    """Estimates for preprocessing ``model`` as the scene says: parts, triangles, the quadrature rule's."""
    out = [parts_estimate(len(model.parts), "$.geometry", "use a model with fewer parts")]
    out.append(triangle_estimate(model, int(sc.get("tessellation.resolution"))))
    rule = sc.stage("quadrature")
    estimate = getattr(rule, "estimate", None)
    if callable(estimate):
        out += list(estimate(model))
    return out


# ------------------------------------------------------------------ checks
def _refused(estimates: list[SizeEstimate]) -> list[SizeEstimate]:
    return [e for e in estimates if e.count > LIMITS.get(e.what, math.inf)]


def _sentence(e: SizeEstimate) -> str:
    return (f"{e.path}: this asks for {_count(e.count)} {e.what}, about {human_bytes(e.bytes)} (preflight allows "
            f"{_count(LIMITS[e.what])} {e.what}); {e.hint}, or pass --force to run it anyway")


def check(estimates: list[SizeEstimate], *, memory: bool = True) -> None:
    """Raise :class:`PreflightError` for any count over its limit, or (``memory``) for a total above the
    available memory; nothing when forced."""
    if is_forced():
        return
    over = _refused(estimates)
    if over:
        raise PreflightError("\n".join(_sentence(e) for e in over))
    if not memory:
        return
    need = sum(e.bytes for e in estimates)
    have = available_memory()
    if have is not None and need > have:
        top = max(estimates, key=lambda e: e.bytes)
        raise PreflightError(
            f"{top.path}: preprocessing would need about {human_bytes(need)} of memory, more than the "
            f"{human_bytes(have)} this machine has available; the largest share is {_count(top.count)} {top.what} "
            f"(about {human_bytes(top.bytes)}); {top.hint}, or pass --force to run it anyway")


def check_scene(sc: "Scene") -> list[SizeEstimate]:
    """Refuse a scene whose generator or refinement asks for too much, before the model is built (every
    body of a multi-body scene, its paths named ``$.bodies[i]``)."""
    if is_forced():
        return []
    if sc.multibody:
        out: list[SizeEstimate] = []
        for body in sc.body_scenes():
            with body.naming_errors():
                out += check_scene(body)
        return out
    est = scene_estimates(sc)
    check(est, memory=False)
    return est


def check_model(sc: "Scene", model: "Model") -> list[SizeEstimate]:
    """Refuse preprocessing ``model`` when a count is over its limit or memory would run out."""
    if is_forced():
        return []
    est = model_estimates(sc, model)
    check(est)
    return est
