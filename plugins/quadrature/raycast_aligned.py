"""Ray-cast quadrature aligned with the parts: composite Gauss rules split where parts begin and end.

The blending weights change character where a part ends (the closest point on it
moves from its interior onto its boundary: the distance is only C1 there), and a
single Gauss rule over a whole inside interval does not see that. This rule is the
ray-cast rule of :mod:`.raycast` (same rays, hits, Newton refinement on the exact
surfaces and inside test) with two changes (docs/convergence.md):

- along a ray, each inside interval is split at the *breakpoints*: the coordinates
  along the ray axis where a part's bounding box begins or ends (``breakpoints``:
  ``"part_boxes"``, or ``"none"`` for the plain rule); breakpoints closer than
  ``min_segment`` (a fraction of the model's bounding-box diagonal) to each other or
  to an interval end are merged. Each piece gets ``points_per_interval``
  Gauss-Legendre points.
- across the rays, each grid cell carries ``transverse_points`` x ``transverse_points``
  rays at the Gauss-Legendre points of the cell (weights: cell area times the
  product of the 1-D weights), instead of one ray through its centre; with 1 it is
  the plain grid. The grid cells can also be cut at the part-box breakpoints of the
  two transverse axes (``align_cells``): the cells then tile the intervals between
  breakpoints, ``grid`` cells spread over them in proportion to their length (at
  least one each). With ``cells_per_part`` each block between two neighbouring
  breakpoints of each transverse axis gets its own cells, enough for the parts
  that lie in it, so a thin part refines its own blocks and not the whole strip
  of a tensor grid across the model (where every block of a strip needs the same
  cells, as on every study case, the cells are the tensor grid's).

For a box-like model whose parts meet on planes (the slab cantilever) the pieces of
the rule then coincide with the parts, so the kinks of the weights at part
boundaries lie on cell faces and the composite Gauss rule converges at its full
order away from the weights' cutoff surfaces.
"""
from __future__ import annotations

import time

import numpy as np

from smem_core.errors import SmemError
from smem_core.params import Param, fill_defaults
from smem_core.stages.quadrature import QuadratureRule, VolumeQuadrature, empty_quadrature_error

from .moments import apply_moment_fit, moment_fit_param
from .raycast import GRID_SCHEMA, RAY_INSIDE_PARAMS, RayGrid, cast_intervals, caster_for, choose_axis, interval_rule


def part_breakpoints(model, axis: int, tol: float) -> np.ndarray:
    """Sorted distinct coordinates along ``axis`` where a part's bounding box begins or ends
    (values closer than ``tol`` merged)."""
    boxes = np.stack([p.bounding_box() for p in model.parts])
    v = np.sort(np.concatenate([boxes[:, 0, axis], boxes[:, 1, axis]]))
    if v.size == 0:
        return v
    keep = [v[0]]
    for x in v[1:]:
        if x - keep[-1] > tol:
            keep.append(x)
    return np.asarray(keep)


def split_intervals(a: np.ndarray, b: np.ndarray, breaks: np.ndarray, tol: float):
    """Pieces of the intervals ``[a, b]`` (m,) cut at ``breaks`` (sorted); a break within ``tol`` of
    an end or of the previous cut is skipped. Returns (owner (n,), lo (n,), hi (n,))."""
    owner, lo, hi = [], [], []
    for i, (ai, bi) in enumerate(zip(a, b)):
        inner = breaks[(breaks > ai + tol) & (breaks < bi - tol)]
        cuts = [ai]
        for x in inner:
            if x - cuts[-1] > tol:
                cuts.append(x)
        if bi - cuts[-1] <= tol and len(cuts) > 1:
            cuts.pop()
        cuts.append(bi)
        c = np.asarray(cuts)
        owner.append(np.full(c.size - 1, i))
        lo.append(c[:-1])
        hi.append(c[1:])
    if not owner:
        z = np.zeros(0)
        return np.zeros(0, np.int64), z, z
    return np.concatenate(owner), np.concatenate(lo), np.concatenate(hi)


def _edges(pieces: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Edges of ``counts[i]`` equal cells in each piece ``[pieces[i], pieces[i + 1]]``."""
    edges = [np.linspace(pieces[i], pieces[i + 1], counts[i] + 1)[:-1] for i in range(pieces.size - 1)]
    return np.concatenate(edges + [[pieces[-1]]])


def cell_edges(lo: float, hi: float, n: int, breaks: np.ndarray | None, tol: float,
               per_piece: int = 1, spans: np.ndarray | None = None, per_part: int = 0) -> np.ndarray:
    """Edges of ``n`` cells over [lo, hi] along one axis, as one strip of a tensor grid: with ``breaks``, every
    break inside is an edge and the cells are spread over the pieces in proportion to their lengths (at least
    ``per_piece`` each); with ``spans`` ((m, 2) the parts' extents along the axis) and ``per_part``, every part
    of non-zero extent spans at least ``per_part`` cells (:func:`block_counts` with the other axis one piece)."""
    pieces, base = _pieces(lo, hi, n, breaks, tol, per_piece)
    if breaks is None or spans is None:
        return _edges(pieces, base)
    counts = block_counts(pieces, base, spans, np.array([-np.inf, np.inf]), np.zeros((len(spans), 2)), per_part, tol)
    return _edges(pieces, counts[:, 0])


def _pieces(lo: float, hi: float, n: int, breaks: np.ndarray | None, tol: float, per_piece: int):
    """(edges of the pieces between breaks (m + 1,), cells per piece from the grid alone (m,))."""
    if breaks is None:
        breaks, per_piece = np.zeros(0), 1
    inner = breaks[(breaks > lo + tol) & (breaks < hi - tol)]
    pieces = np.concatenate([[lo], inner, [hi]])
    return pieces, np.maximum(int(per_piece), np.round(n * np.diff(pieces) / (hi - lo)).astype(int))


def block_counts(pieces: np.ndarray, base: np.ndarray, spans: np.ndarray, other: np.ndarray,
                 other_spans: np.ndarray, per_part: int, tol: float) -> np.ndarray:
    """(m, k) cells along this axis in each block (piece i here x piece j of the other transverse axis).

    pieces (m + 1,), other (k + 1,): piece edges; base (m,): the grid's cells per piece; spans, other_spans
    (P, 2): the parts' extents along this axis and the other. A part of non-zero extent here that spans
    piece i and touches piece j of the other axis makes block (i, j) at least ``per_part`` cells per its
    extent: a thin part refines the blocks it lies in, not the whole strip of the tensor grid."""
    counts = np.repeat(base[:, None], other.size - 1, axis=1)
    if per_part <= 0:
        return counts
    extent = spans[:, 1] - spans[:, 0]
    lengths = np.diff(pieces)
    touch = (other_spans[:, 0][:, None] <= other[1:][None, :] + tol) & \
        (other_spans[:, 1][:, None] >= other[:-1][None, :] - tol)  # (P, k)
    for i in range(lengths.size):
        a, b = pieces[i], pieces[i + 1]
        over = (extent > tol) & (spans[:, 0] <= a + tol) & (spans[:, 1] >= b - tol)
        if not over.any():
            continue
        width = np.where(touch[over], extent[over][:, None], np.inf).min(axis=0) / per_part  # (k,)
        need = np.where(np.isfinite(width), np.ceil(lengths[i] / width - 1e-9), 0).astype(int)
        counts[i] = np.maximum(counts[i], need)
    return counts


#: a surface whose normal is within this cosine of perpendicular to the rays runs along them
GRAZING_COS = 0.05


def grazing_areas(model, tol: float) -> tuple[np.ndarray, float]:
    """(3,) per ray axis, the surface area [length^2] that runs along the rays (``|n . axis| <``
    :data:`GRAZING_COS`), leaving out planar parts perpendicular to a transverse axis (their edges lie on
    aligned cell edges); and the total surface area.

    Rays along a wall see a chord length that jumps from zero to the wall's length at the wall: the
    cross-section integrand is an indicator there, which a tensor Gauss rule over cells integrates
    at first order (a cylinder cast along its axis: +3.5 % in volume). Rays across the wall see a
    chord that falls to zero like a square root. The best axis has the least such area.
    """
    out = np.zeros(3)
    total = 0.0
    for part in model.parts:
        s = part.sample("gauss_legendre", 1)
        total += float(s.weights.sum())
        n = s.normals
        box = part.bounding_box()
        for axis in range(3):
            flat = [b for b in range(3) if b != axis and box[1, b] - box[0, b] <= tol]
            if flat:
                continue
            out[axis] += float(s.weights[np.abs(n[:, axis]) < GRAZING_COS].sum())
    return out, total


def auto_axis(model, box: np.ndarray, tol: float) -> tuple[int, dict]:
    """The ray axis with the least grazing area (:func:`grazing_areas`); ties (within 1 % of the total area)
    go to the longest extent of the box. Returns the axis and the areas (for the report)."""
    g, total = grazing_areas(model, tol)
    total = total or 1.0
    ext = np.asarray(box[1] - box[0], dtype=float)
    best = min(range(3), key=lambda a: (round(g[a] / (0.01 * total)), -ext[a], a))
    return int(best), {"grazing_area": [float(x) for x in g]}


class AlignedRaycastQuadrature(QuadratureRule):
    """Ray-cast quadrature with composite Gauss pieces between the parts' box planes (see the module docs)."""

    type = "raycast_aligned"
    params = {
        "grid": Param("json", "cells [n1, n2] across the two axes perpendicular to the ray axis",
                      default=[8, 8], schema=GRID_SCHEMA),
        "points_per_interval": Param("integer", "Gauss-Legendre points on each piece of an inside interval",
                                     default=4, minimum=1),
        "transverse_points": Param("integer", "rays per cell and transverse direction, at the cell's "
                                   "Gauss-Legendre points (1: one ray through the centre)", default=2, minimum=1),
        "breakpoints": Param("string", "where inside intervals are cut: at the planes where parts' "
                             "bounding boxes begin or end, or nowhere", default="part_boxes",
                             choices=("part_boxes", "none")),
        "align_cells": Param("boolean", "also put the grid's cell edges on the part-box planes of the two "
                             "transverse axes", default=True),
        "min_segment": Param("number", "breakpoints closer than this fraction of the model's bounding-box "
                             "diagonal are merged (a curved model's many patch boxes would otherwise cut it into "
                             "slivers)", default=0.02, exclusive_minimum=0, maximum=0.5),
        "cells_per_piece": Param("integer", "with align_cells: at least this many cells between two "
                                 "neighbouring part-box planes", default=2, minimum=1, maximum=64),
        "cells_per_part": Param("integer", "with align_cells: every part spans at least this many cells along "
                                "each transverse axis (0: no such bound), in the blocks of the grid it lies in (a thin part "
                                "does not refine the whole strip across the model); unlike cells_per_piece it does not "
                                "multiply the slivers between many overlapping parts' boxes", default=0,
                                minimum=0, maximum=64),
        "axis": Param("string", "ray direction; auto: the axis along which the least surface runs parallel to "
                      "the rays (a cylinder is cast across, not along its axis), ties going to the longest "
                      "extent of the bounding box", default="auto", choices=("auto", "x", "y", "z")),
        "moment_fit": moment_fit_param(),
        **RAY_INSIDE_PARAMS,
    }

    def estimate(self, model) -> list:
        """At least: rays n1 x n2 x transverse_points^2, quadrature points rays x points_per_interval (aligned
        cells and breakpoints only add to both)."""
        from smem_core.preflight import ray_estimates

        cfg = fill_defaults(self.params, self.config)
        rays = float(np.prod([float(n) for n in cfg["grid"]])) * float(cfg["transverse_points"]) ** 2
        return ray_estimates(rays, rays * int(cfg["points_per_interval"]), "$.quadrature.grid",
                             "lower quadrature.grid or quadrature.transverse_points",
                             "$.quadrature.points_per_interval",
                             "lower quadrature.points_per_interval, the grid or transverse_points")

    def build(self, model, caster=None, **context) -> VolumeQuadrature:
        cfg = fill_defaults(self.params, self.config)
        t_start = time.perf_counter()
        caster, mesh = caster_for(model, caster, context)
        box = np.asarray(caster.box, dtype=float)
        try:
            shape = tuple(int(n) for n in cfg["grid"])
        except (TypeError, ValueError):
            shape = ()
        if len(shape) != 2 or min(shape) < 1:
            raise SmemError(f'quadrature "raycast_aligned": grid must be two integers >= 1, got {cfg["grid"]!r}')
        diag = float(np.linalg.norm(box[1] - box[0])) or 1.0
        tol = float(cfg["min_segment"]) * diag
        axis_info: dict = {}
        if cfg["axis"] == "auto":
            axis, axis_info = auto_axis(model, box, tol)
        else:
            axis = choose_axis(box, cfg["axis"])
        cut = cfg["breakpoints"] == "part_boxes"
        a1, a2 = (axis + 1) % 3, (axis + 2) % 3
        per = int(cfg["cells_per_piece"])
        per_part = int(cfg["cells_per_part"])
        boxes = np.stack([p.bounding_box() for p in model.parts])
        aligned = cut and cfg["align_cells"]
        b1 = part_breakpoints(model, a1, tol) if aligned else None
        b2 = part_breakpoints(model, a2, tol) if aligned else None
        p1, n1 = _pieces(box[0, a1], box[1, a1], shape[0], b1, tol, per)
        p2, n2 = _pieces(box[0, a2], box[1, a2], shape[1], b2, tol, per)
        s1, s2 = (boxes[:, :, a1], boxes[:, :, a2]) if aligned else (boxes[:, :0], boxes[:, :0])
        k1 = block_counts(p1, n1, s1, p2, s2, per_part if aligned else 0, tol)  # (m1, m2)
        k2 = block_counts(p2, n2, s2, p1, s1, per_part if aligned else 0, tol).T  # (m1, m2)
        nt = int(cfg["transverse_points"])
        gx, gw = interval_rule("gauss_legendre", nt)
        tensor = bool(np.all(k1 == k1[:, :1]) and np.all(k2 == k2[:1, :]))
        if tensor:  # every block of a strip needs the same cells: one tensor grid
            blocks = [(_edges(p1, k1[:, 0]), _edges(p2, k2[0, :]))]
        else:
            blocks = [(np.linspace(p1[i], p1[i + 1], k1[i, j] + 1), np.linspace(p2[j], p2[j + 1], k2[i, j] + 1))
                      for i in range(p1.size - 1) for j in range(p2.size - 1)]
        ext = box[1] - box[0]
        start = box[0, axis] - 0.01 * max(ext[axis], diag, 1e-300)
        parts_o, parts_a = [], []
        for e1, e2 in blocks:
            c1 = (e1[:-1, None] + np.diff(e1)[:, None] * gx[None, :]).ravel()
            w1 = (np.diff(e1)[:, None] * gw[None, :]).ravel()
            c2 = (e2[:-1, None] + np.diff(e2)[:, None] * gx[None, :]).ravel()
            w2 = (np.diff(e2)[:, None] * gw[None, :]).ravel()
            g1, g2 = np.meshgrid(c1, c2, indexing="ij")
            o = np.zeros((g1.size, 3))
            o[:, a1] = g1.ravel()
            o[:, a2] = g2.ravel()
            parts_o.append(o)
            parts_a.append(np.outer(w1, w2).ravel())
        origins = np.concatenate(parts_o)
        origins[:, axis] = start
        area = np.concatenate(parts_a)
        if not tensor:  # row-major like the tensor grid's, so that the same cells give the same points in order
            order = np.lexsort((origins[:, a2], origins[:, a1]))
            origins, area = origins[order], area[order]
        n_cells = int(sum((e1.size - 1) * (e2.size - 1) for e1, e2 in blocks))
        cells = [int(blocks[0][0].size - 1), int(blocks[0][1].size - 1)] if tensor else [n_cells]
        grid = RayGrid(axis, (a1, a2), (len(origins), 1) if not tensor else (cells[0] * nt, cells[1] * nt),
                       origins, np.array([np.nan, np.nan]), float(start))
        iv, stats = cast_intervals(model, caster, mesh, grid, cfg["inside_rule"], int(cfg["refine"]))
        breaks = part_breakpoints(model, axis, tol) - start if cut else np.zeros(0)
        owner, lo, hi = split_intervals(iv.a, iv.b, breaks, tol)
        x, w = interval_rule("gauss_legendre", int(cfg["points_per_interval"]))
        Lp = hi - lo
        t = (lo[:, None] + Lp[:, None] * x[None, :]).ravel()
        ray = iv.ray[owner]
        vol = (area[ray][:, None] * Lp[:, None] * w[None, :]).ravel()
        pts = origins[np.repeat(ray, len(x))].copy()
        pts[:, axis] += t
        if len(vol) == 0:
            raise empty_quadrature_error("raycast_aligned", f"{stats['rays']} rays, {stats['hits']} hits")
        vol, fit_info = apply_moment_fit(cfg["moment_fit"], pts, vol, model, stats)
        report = {"type": self.type, "axis": "xyz"[axis], "grid": list(shape), "cells": cells,
                  "cell_blocks": 1 if tensor else len(blocks), "transverse_points": nt, "points_per_interval": int(len(x)),
                  "breakpoints": cfg["breakpoints"], "pieces": int(lo.size),
                  "inside_rule": cfg["inside_rule"], "refine": int(cfg["refine"]), **stats,
                  "cells_per_piece": per, "cells_per_part": per_part, **axis_info, **fit_info,
                  "points": int(len(vol)), "total_volume": float(vol.sum()),
                  "time_s": time.perf_counter() - t_start}
        return VolumeQuadrature(points=pts, volumes=vol, report=report)
