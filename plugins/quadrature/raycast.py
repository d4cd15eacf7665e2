"""Ray-cast volume quadrature (Khosravifard & Hematiyan 2010).

A grid of parallel rays crosses the model's bounding box, one ray per cell
centre of an ``n1 x n2`` grid over the two axes perpendicular to the ray
axis. The crossings of a ray with the surface split it into inside
intervals; each interval carries quadrature points along the ray with
volume ``cell area x interval weight``.

Inside test, from the crossings sorted along the ray:

- ``"winding"``: a crossing that enters (hit sign -1) adds one, one that
  leaves (+1) subtracts one; the ray is inside where the count is > 0. The
  union of overlapping closed parts comes out right.
- ``"parity"``: inside after an odd number of crossings (even-odd rule),
  for models whose normals are not consistently oriented.

A ray through an edge that two parts share crosses both there; such
coincident crossings of different parts count once (parity: always;
winding: where the ray would not close otherwise, so that closed solids
sharing a face keep both crossings). A ray whose crossings still do not
close (winding count not back to 0, or an odd number of crossings: open
models, holes) keeps its closed intervals, drops the open tail, and is
counted in the report as unmatched.

Report: rays, rays_hit, hits, intervals, unmatched_rays, dropped_intervals,
merged_rays, refined_hits, points, total_volume [length^3], cell_area
[length^2], time_s [s], and the settings used.

Axes: ``"x" | "y" | "z"``, or ``"auto"``: the longest extent of the bounding
box (the grid then spans the two shorter extents, so cells are smallest for
a given grid). With ray axis ``a``, ``grid[0]`` divides axis ``(a+1) % 3`` and
``grid[1]`` axis ``(a+2) % 3`` (x: (y, z), y: (z, x), z: (x, y)).

Hits are cast on the tessellation, whose volume error is O(h^2) in its
edge length h. ``refine`` Newton steps move each hit onto the exact surface
of its part (``S(u, v) = o + t d`` solved from the tessellation's parameters
for a NURBS part; tangent-plane steps through :meth:`Part.closest_points`
for other parts); what remains of the tessellation is the rays that miss its
polygonal silhouette, O(h^3) or better (measured 3.3 on a sphere).

Along a ray, n Gauss-Legendre points integrate polynomials of degree 2n - 1
exactly (volume, centroid and inertia need degree 2: n >= 2), so the error
is that of the cross-section sum over the cells, whose integrand (the chord
length) has a square-root edge at the silhouette: measured orders 1.7 to 2
in the cell size for a sphere and a torus, 1.3 for a cylinder cast along
its axis (the chord length jumps at the wall). n uniform midpoints are exact
for degree 1 only: the inertia keeps an O(1/n^2) error however fine the
grid, unless n grows with it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from smem_core.errors import SmemError
from smem_core.params import Param, fill_defaults
from smem_core.stages.quadrature import QuadratureRule, VolumeQuadrature, empty_quadrature_error

from .moments import apply_moment_fit, moment_fit_param

AXES = {"x": 0, "y": 1, "z": 2}


# ---------------------------------------------------------------- rules along an interval


def interval_rule(rule: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of an n-point rule on [0, 1]: ``"gauss_legendre"`` or ``"midpoint"``
    (n uniform cells, one point at each cell's midpoint). Weights sum to 1."""
    if n < 1:
        raise ValueError("points per interval must be >= 1")
    if rule == "gauss_legendre":
        x, w = np.polynomial.legendre.leggauss(n)
        return 0.5 * (x + 1.0), 0.5 * w
    if rule == "midpoint":
        return (np.arange(n) + 0.5) / n, np.full(n, 1.0 / n)
    raise ValueError(f"unknown rule {rule!r}: use 'gauss_legendre' or 'midpoint'")


# ---------------------------------------------------------------- ray grid


@dataclass(frozen=True)
class RayGrid:
    """Parallel rays through the cell centres of a grid over a box face.

    axis:    ray axis (0, 1, 2); the rays run along +axis
    axes:    (2,) the grid's axes ((axis+1) % 3, (axis+2) % 3)
    shape:   (n1, n2) cells along axes[0], axes[1]
    origins: (n1 * n2, 3) ray origins (before the box, row-major in (i1, i2)) [length]
    cell:    (2,) cell size along axes [length]
    start:   coordinate of the origins along the axis [length]
    """

    axis: int
    axes: tuple[int, int]
    shape: tuple[int, int]
    origins: np.ndarray
    cell: np.ndarray
    start: float

    @property
    def direction(self) -> np.ndarray:
        d = np.zeros(3)
        d[self.axis] = 1.0
        return d

    @property
    def directions(self) -> np.ndarray:
        return np.broadcast_to(self.direction, self.origins.shape)

    @property
    def cell_area(self) -> float:
        return float(self.cell[0] * self.cell[1])


def choose_axis(box: np.ndarray, axis: str | int) -> int:
    """Ray axis index for ``"x" | "y" | "z" | "auto"`` (auto: longest extent of the (2, 3) box)."""
    if isinstance(axis, (int, np.integer)):
        return int(axis)
    if axis == "auto":
        return int(np.argmax(box[1] - box[0]))
    if axis not in AXES:
        raise ValueError(f"axis must be one of 'x', 'y', 'z', 'auto', got {axis!r}")
    return AXES[axis]


def ray_grid(box: np.ndarray, axis: int, shape: tuple[int, int]) -> RayGrid:
    """Rays along ``axis`` through the centres of ``shape`` cells covering the (2, 3) ``box``."""
    box = np.asarray(box, dtype=float)
    a1, a2 = (axis + 1) % 3, (axis + 2) % 3
    n1, n2 = int(shape[0]), int(shape[1])
    ext = box[1] - box[0]
    cell = np.array([ext[a1] / n1, ext[a2] / n2])
    c1 = box[0, a1] + (np.arange(n1) + 0.5) * cell[0]
    c2 = box[0, a2] + (np.arange(n2) + 0.5) * cell[1]
    g1, g2 = np.meshgrid(c1, c2, indexing="ij")
    start = box[0, axis] - 0.01 * max(ext[axis], np.linalg.norm(ext), 1e-300)
    origins = np.zeros((n1 * n2, 3))
    origins[:, a1] = g1.ravel()
    origins[:, a2] = g2.ravel()
    origins[:, axis] = start
    return RayGrid(axis, (a1, a2), (n1, n2), origins, cell, float(start))


# ---------------------------------------------------------------- intervals


@dataclass(frozen=True)
class Intervals:
    """Inside intervals ``[a, b]`` along rays (ray parameter t).

    ray: (m,) int64 ray index; a, b: (m,) f64, b - a > min_length, sorted by (ray, a)
    unmatched_rays: rays whose crossings do not close
    dropped: open tail intervals dropped
    merged_rays: rays whose coincident crossings of different parts were counted once
    overlap_rays: rays along which parts overlap (winding count above 1 somewhere)
    """

    ray: np.ndarray
    a: np.ndarray
    b: np.ndarray
    unmatched_rays: int
    dropped: int
    merged_rays: int = 0
    overlap_rays: int = 0


def _levels(t_keep, sign, offsets, counts, inside_rule):
    """Per crossing: inside after it (bool (h,)), and per ray: closed (bool (r,))."""
    h = len(sign)
    local = np.arange(h) - np.repeat(offsets[:-1], counts)
    if inside_rule == "winding":
        level = _winding(sign, offsets, counts)
        final = np.zeros(len(counts), np.int64)
        has = counts > 0
        final[has] = level[offsets[1:][has] - 1]
        return level > 0, final == 0
    return (local % 2) == 0, (counts % 2) == 0


def _winding(sign, offsets, counts):
    """(h,) winding count after each crossing along its ray (entering, sign -1, adds one)."""
    csum = np.cumsum(-np.asarray(sign).astype(np.int64))
    base = np.concatenate([[0], csum])[offsets[:-1]]
    return csum - np.repeat(base, counts)


def _consistent(sign, offsets, counts):
    """(r,) rays whose winding count never falls below 0 and ends at 0."""
    n_rays = len(counts)
    if len(sign) == 0:
        return np.ones(n_rays, dtype=bool)
    level = _winding(sign, offsets, counts)
    ray = np.repeat(np.arange(n_rays), counts)
    low = np.zeros(n_rays, np.int64)
    np.minimum.at(low, ray, level)
    final = np.zeros(n_rays, np.int64)
    has = counts > 0
    final[has] = level[offsets[1:][has] - 1]
    return (low >= 0) & (final == 0)


def inside_intervals(ray: np.ndarray, t: np.ndarray, sign: np.ndarray, offsets: np.ndarray,
                     inside_rule: str = "winding", min_length: float = 0.0, part: np.ndarray | None = None,
                     merge_tol: float = 0.0) -> Intervals:
    """Inside intervals from crossings sorted by (ray, t).

    ray, t, sign: (h,) crossings (sign +1 leaves, -1 enters); offsets: (r + 1,)
    start of each ray's crossings; part: (h,) part of each crossing. Intervals
    not longer than ``min_length`` are dropped.

    Crossings of *different* parts within ``merge_tol`` along a ray (a ray
    through the seam where two patches of one surface meet) count once. With
    ``"parity"`` always, whatever their signs. With ``"winding"`` only crossings
    of the same sign merge, on the rays where the merged crossings are
    consistent (the count never falls below 0 and ends at 0), or where the
    unmerged ones do not close either. Two closed solids that share a face
    keep both crossings: the ray entering both at their common bottom face
    but leaving them at different heights would, merged, leave once too
    often. Two solids whose faces coincide where a ray both enters and leaves
    them are then taken as one along that ray (the union is right, the
    overlap is not seen there).
    """
    if inside_rule not in ("winding", "parity"):
        raise ValueError(f"inside_rule must be 'winding' or 'parity', got {inside_rule!r}")
    ray = np.asarray(ray, dtype=np.int64)
    counts = np.diff(offsets)
    n_rays = len(counts)
    merged_rays = 0
    if part is not None and len(t) > 1:
        same = np.zeros(len(t), dtype=bool)
        same[1:] = (ray[1:] == ray[:-1]) & (t[1:] - t[:-1] <= merge_tol) & (part[1:] != part[:-1])
        if inside_rule == "winding":
            same[1:] &= sign[1:] == sign[:-1]
        if same.any():
            use = np.zeros(n_rays, dtype=bool)
            use[ray[same]] = True
            if inside_rule == "winding":
                keep_m = ~same
                counts_m = np.bincount(ray[keep_m], minlength=n_rays)
                offsets_m = np.concatenate([[0], np.cumsum(counts_m)])
                merged_ok = _consistent(sign[keep_m], offsets_m, counts_m)
                _, closed = _levels(t, sign, offsets, counts, inside_rule)
                use &= merged_ok | ~closed
            drop = same & use[ray]
            if drop.any():
                merged_rays = int(np.count_nonzero(np.bincount(ray[drop], minlength=n_rays)))
                keep = ~drop
                ray, t, sign = ray[keep], t[keep], sign[keep]
                counts = np.bincount(ray, minlength=n_rays)
                offsets = np.concatenate([[0], np.cumsum(counts)])
    h = len(t)
    inside, closed = _levels(t, sign, offsets, counts, inside_rule)
    unmatched = int(np.count_nonzero(~closed & (counts > 0)))
    overlap = 0
    if inside_rule == "winding" and h:
        level = _winding(sign, offsets, counts)
        overlap = int(np.unique(ray[level > 1]).size)
    local = np.arange(h) - np.repeat(offsets[:-1], counts)
    before = np.zeros(h, dtype=bool)
    if h > 1:
        before[1:] = inside[:-1]
    before[local == 0] = False
    trans = np.flatnonzero(inside != before)
    # per ray the transitions alternate start, end, start, ...; an odd count leaves an open tail
    n_tr = np.bincount(ray[trans], minlength=n_rays)
    tr_first = np.concatenate([[0], np.cumsum(n_tr)])[:-1]
    k = np.arange(len(trans)) - np.repeat(tr_first, n_tr)
    is_start = (k % 2) == 0
    paired = is_start & (k + 1 < np.repeat(n_tr, n_tr))
    dropped = int(np.count_nonzero(is_start & ~paired))
    s_idx = trans[paired]
    e_idx = trans[np.flatnonzero(paired) + 1]
    a, b = t[s_idx], t[e_idx]
    keep = (b - a) > min_length
    return Intervals(ray[s_idx][keep], a[keep], b[keep], unmatched, dropped, merged_rays, overlap)


# ---------------------------------------------------------------- refinement on the exact surface


def refine_hits(model, origins: np.ndarray, t: np.ndarray, parts: np.ndarray, direction: np.ndarray,
                steps: int, seeds: np.ndarray | None = None,
                max_move: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Move ray hits from the tessellation onto the exact surfaces of their parts.

    origins: (h, 3) ray origin of each hit; t: (h,) ray parameter of the hit
    on the tessellation (``direction`` is a unit (3,) vector, so t is a length);
    parts: (h,) part of each hit; seeds: (h, 2) surface parameters of the
    tessellation hits (interpolated from the vertex parameters), or None.

    A part that evaluates derivatives (``derivatives(u, v)`` and ``domain``,
    as a NURBS surface does) gets up to ``steps`` iterations of Newton's method
    on the ray-surface equation ``S(u, v) = o + t d`` in (u, v, t), from the
    seeds (or, without seeds, from the closest surface points), until the
    residual is 1e-12 of the part's size (quadratic convergence, except for
    rays nearly tangent to the surface). Any other part gets ``steps``
    tangent-plane steps through
    :meth:`Part.closest_points`: with y the closest point to the hit x and
    n = (x - y)/|x - y| the normal there, x moves along the ray onto the plane
    through y normal to n. A hit whose iteration does not converge, or moves
    farther than ``max_move`` [length], keeps its tessellation value.
    Returns the refined (h,) t and the (h,) mask of the hits that moved onto the surface.
    """
    t = np.array(t, dtype=float)
    refined = np.zeros(len(t), dtype=bool)
    direction = np.asarray(direction, dtype=float)
    for p in np.unique(parts):
        idx = np.flatnonzero(parts == p)
        part = model.parts[int(p)]
        o = origins[idx]
        if hasattr(part, "derivatives") and hasattr(part, "domain"):
            uv = seeds[idx] if seeds is not None else part.closest_points(o + t[idx, None] * direction)[1]
            tn, ok = _newton_ray_surface(part, o, t[idx], direction, uv, steps)
        else:
            tn, ok = _tangent_plane_steps(part, o, t[idx], direction, steps,
                                          None if seeds is None else seeds[idx])
        ok &= np.abs(tn - t[idx]) <= max_move
        t[idx[ok]] = tn[ok]
        refined[idx[ok]] = True
    return t, refined


def _newton_ray_surface(part, o, t, d, uv, iterations):
    """Newton on S(u, v) - (o + t d) = 0 from (uv, t), at most ``iterations`` steps, each ray until its
    residual is below 1e-12 of the part's size; returns (t, converged) per ray, each (h,)."""
    (u0, u1), (v0, v1) = part.domain
    u = np.clip(uv[:, 0], u0, u1)
    v = np.clip(uv[:, 1], v0, v1)
    t = t.copy()
    scale = float(np.linalg.norm(np.ptp(part.control_points, axis=0))) or 1.0
    done = np.zeros(len(t), dtype=bool)
    failed = np.zeros(len(t), dtype=bool)
    act = np.arange(len(t))
    for _ in range(iterations + 1):
        if len(act) == 0:
            break
        S, Su, Sv = part.derivatives(u[act], v[act], order=1)
        r = S - (o[act] + t[act, None] * d)
        conv = np.linalg.norm(r, axis=1) <= 1e-12 * scale
        done[act[conv]] = True
        J = np.stack([Su, Sv, np.broadcast_to(-d, Su.shape)], axis=2)  # (m, 3, 3)
        det = np.linalg.det(J)
        sing = np.abs(det) <= 1e-14 * np.maximum(np.linalg.norm(Su, axis=1) * np.linalg.norm(Sv, axis=1), 1e-300)
        failed[act[sing & ~conv]] = True
        go = ~conv & ~sing
        a = act[go]
        if len(a) == 0:
            break
        step = np.linalg.solve(J[go], -r[go][:, :, None])[:, :, 0]
        u[a] = np.clip(u[a] + step[:, 0], u0, u1)
        v[a] = np.clip(v[a] + step[:, 1], v0, v1)
        t[a] += step[:, 2]
        act = a
    return t, done & ~failed


def _tangent_plane_steps(part, o, t, d, steps, seeds):
    """Tangent-plane steps through closest points; returns (t, moved-or-on-surface) per ray."""
    t = t.copy()
    x = o + t[:, None] * d
    ok = np.ones(len(t), dtype=bool)
    sd = seeds
    for _ in range(steps):
        y, sd = part.closest_points(x, sd)
        g = x - y
        dist = np.linalg.norm(g, axis=1)
        move = dist > 1e-15
        n = np.zeros_like(g)
        n[move] = g[move] / dist[move, None]
        dn = n @ d
        ok &= ~move | (np.abs(dn) >= 0.05)
        move &= ok
        dt = np.zeros(len(t))
        dt[move] = -dist[move] / dn[move]
        t += dt
        x += dt[:, None] * d
        if not move.any():
            break
    return t, ok


def hit_seeds(mesh, triangle: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(h, 2) surface parameters at hit points, interpolated from the mesh's vertex params."""
    tri = mesh.triangles[triangle]
    v = mesh.vertices[tri]
    e1 = v[:, 1] - v[:, 0]
    e2 = v[:, 2] - v[:, 0]
    r = points - v[:, 0]
    d11 = np.einsum("ij,ij->i", e1, e1)
    d12 = np.einsum("ij,ij->i", e1, e2)
    d22 = np.einsum("ij,ij->i", e2, e2)
    r1 = np.einsum("ij,ij->i", r, e1)
    r2 = np.einsum("ij,ij->i", r, e2)
    den = d11 * d22 - d12 * d12
    den = np.where(den != 0, den, 1.0)
    bv = (d22 * r1 - d12 * r2) / den
    bw = (d11 * r2 - d12 * r1) / den
    uv = mesh.params[tri]
    return (1 - bv - bw)[:, None] * uv[:, 0] + bv[:, None] * uv[:, 1] + bw[:, None] * uv[:, 2]


# ---------------------------------------------------------------- the stage


#: how rays decide what is inside, shared by the ray-cast and voxel rules
RAY_INSIDE_PARAMS = {
    "inside_rule": Param("string", "winding: union of consistently oriented parts; parity: even-odd, "
                         "ignores orientation", default="winding", choices=("winding", "parity")),
    "refine": Param("integer", "at most this many Newton steps move each hit onto the exact surface "
                    "(0: hits on the tessellation)", default=8, minimum=0),
}

GRID_SCHEMA = {"type": "array", "items": {"type": "integer", "minimum": 1}, "minItems": 2, "maxItems": 2}


def caster_for(model, caster, context: dict):
    """The caster (and mesh, when known) for a build: the given one, or one over a fresh tessellation
    with ``context["resolution"]`` (default 8) subdivisions per knot span.

    In a scene the pipeline passes the caster and mesh built from ``tessellation.resolution``.
    """
    mesh = context.get("mesh")
    if caster is None:
        from smem_core.kernels.scene_mesh import scene_mesh

        mesh = scene_mesh(model, int(context.get("resolution", 8)))
        caster = mesh.caster()
    return caster, mesh


def cast_intervals(model, caster, mesh, grid: RayGrid, inside_rule: str, refine: int) -> tuple[Intervals, dict]:
    """Cast the grid's rays, optionally refine the hits on the exact surfaces, and find the intervals."""
    hits = caster.all_hits(grid.origins, grid.directions)
    t = hits.t
    if refine > 0 and len(t):
        o = grid.origins[hits.ray]
        seeds = None if mesh is None else hit_seeds(mesh, hits.triangle, o + t[:, None] * grid.direction)
        t, refined = refine_hits(model, o, t, hits.part, grid.direction, refine, seeds,
                                 max_move=0.05 * max(caster.diagonal, 1e-300))
        n_refined = int(refined.sum())
        # refinement keeps the crossings of a ray in order unless two were closer than it moved them
        order = np.lexsort((t, hits.ray))
        hits_sign, hits_part, t = hits.sign[order], hits.part[order], t[order]
    else:
        hits_sign, hits_part = hits.sign, hits.part
        n_refined = 0
    iv = inside_intervals(hits.ray, t, hits_sign, hits.offsets, inside_rule,
                          min_length=1e-12 * max(caster.diagonal, 1e-300), part=hits_part,
                          merge_tol=max(caster.dedupe_length, 1e-12 * caster.diagonal))
    stats = {"rays": int(len(grid.origins)), "rays_hit": int(np.count_nonzero(np.diff(hits.offsets))),
             "hits": int(len(hits)), "intervals": int(len(iv.a)), "unmatched_rays": iv.unmatched_rays,
             "dropped_intervals": iv.dropped, "merged_rays": iv.merged_rays, "overlap_rays": iv.overlap_rays,
             "refined_hits": n_refined}
    return iv, stats


class RaycastQuadrature(QuadratureRule):
    """Ray-cast quadrature: parallel rays over the bounding box, points on the inside intervals."""

    type = "raycast"
    params = {
        "grid": Param("json", "rays: [n1, n2] cells across the two axes perpendicular to the ray axis",
                      default=[16, 16], schema=GRID_SCHEMA),
        "points_per_interval": Param("integer", "quadrature points on each inside interval of a ray",
                                     default=4, minimum=1),
        "rule": Param("string", "points along an interval: Gauss-Legendre, or uniform midpoints (the paper)",
                      default="gauss_legendre", choices=("gauss_legendre", "midpoint")),
        "axis": Param("string", "ray direction; auto: the longest extent of the bounding box",
                      default="auto", choices=("auto", "x", "y", "z")),
        "moment_fit": moment_fit_param(),
        **RAY_INSIDE_PARAMS,
    }

    def estimate(self, model) -> list:
        """Rays (grid n1 x n2) and quadrature points (rays x points_per_interval, one interval a ray)."""
        from smem_core.preflight import ray_estimates

        cfg = fill_defaults(self.params, self.config)
        rays = float(np.prod([float(n) for n in cfg["grid"]]))
        return ray_estimates(rays, rays * int(cfg["points_per_interval"]), "$.quadrature.grid",
                             "lower quadrature.grid", "$.quadrature.points_per_interval",
                             "lower quadrature.points_per_interval or the grid")

    def build(self, model, caster=None, **context) -> VolumeQuadrature:
        cfg = fill_defaults(self.params, self.config)
        t_start = time.perf_counter()
        caster, mesh = caster_for(model, caster, context)
        box = caster.box
        axis = choose_axis(box, cfg["axis"])
        try:
            shape = tuple(int(n) for n in cfg["grid"])
        except (TypeError, ValueError):
            shape = ()
        if len(shape) != 2 or min(shape) < 1:
            raise SmemError(f'quadrature "raycast": grid must be two integers >= 1, got {cfg["grid"]!r}')
        grid = ray_grid(box, axis, shape)
        iv, stats = cast_intervals(model, caster, mesh, grid, cfg["inside_rule"],
                                   int(cfg["refine"]))
        x, w = interval_rule(cfg["rule"], int(cfg["points_per_interval"]))
        L = iv.b - iv.a
        t = (iv.a[:, None] + L[:, None] * x[None, :]).ravel()
        vol = (grid.cell_area * L[:, None] * w[None, :]).ravel()
        pts = grid.origins[np.repeat(iv.ray, len(x))].copy()
        pts[:, axis] += t
        if len(vol) == 0:
            raise empty_quadrature_error("raycast", f"{stats['rays']} rays, {stats['hits']} hits, "
                                         f"{stats['unmatched_rays']} unmatched")
        vol, fit_info = apply_moment_fit(cfg["moment_fit"], pts, vol, model, stats)
        report = {"type": self.type, "axis": "xyz"[axis], "grid": list(shape), "rule": cfg["rule"], **fit_info,
                  "points_per_interval": int(len(x)), "inside_rule": cfg["inside_rule"],
                  "refine": int(cfg["refine"]), "cell_area": grid.cell_area, **stats,
                  "points": int(len(vol)), "total_volume": float(vol.sum()),
                  "time_s": time.perf_counter() - t_start}
        return VolumeQuadrature(points=pts, volumes=vol, report=report)
