"""Ray casting and closest points on a triangle soup (taichi kernels, f64).

:class:`RayCaster` builds a :class:`~smem_core.kernels.bvh.BVH` (numpy) over
the triangles and answers four queries with taichi kernels:

- :meth:`RayCaster.all_hits`: every crossing of every ray, sorted by (ray, t);
- :meth:`RayCaster.first_hit`: the nearest crossing, optionally ignoring one part per ray;
- :meth:`RayCaster.nearest_per_part`: for every point, every part within a radius,
  with the exact closest point on that part;
- :meth:`RayCaster.closest`: the closest point on one given part per point.

Rays are ``x(t) = origin + t * direction`` (directions need not be unit: ``t``
is then in units of ``|direction|``). Lengths are in model units.

:meth:`RayCaster.all_hits` loses no hit: the kernel stores up to ``room``
hits per ray and counts them all; rays with more are cast again with exactly
the room they need (one traversal for almost every ray, instead of a count
pass and a fill pass). Sorting and deduplication happen per ray in the kernel.

Robustness: the ray-triangle test is Moller-Trumbore with the barycentric
bounds widened by ``eps`` (relative), so a ray through a shared edge or vertex
hits every triangle around it; :meth:`all_hits` then drops repeated hits of one
ray on the same part with the same sign at equal ``t`` (within ``tolerance``
times the scene diagonal), so the crossing counts once. Rays (nearly) in a
triangle's plane do not hit it. Triangles of zero area are ignored.
"""

from dataclasses import dataclass

import numpy as np
import taichi as ti

from ..runtime import ensure_taichi
from .bvh import MAX_DEPTH, BVH, build_bvh

_STACK = MAX_DEPTH + 4
_BIG = 1e300
_INF = float("inf")

f64 = ti.f64
i32 = ti.i32
_F2 = ti.types.ndarray(dtype=f64, ndim=2)
_F1 = ti.types.ndarray(dtype=f64, ndim=1)
_I1 = ti.types.ndarray(dtype=i32, ndim=1)
_L1 = ti.types.ndarray(dtype=ti.i64, ndim=1)
_B1 = ti.types.ndarray(dtype=ti.i8, ndim=1)


# ---------------------------------------------------------------- taichi helpers


@ti.func
def _vec(a: ti.template(), i, c0: ti.template()):
    return ti.Vector([a[i, c0], a[i, c0 + 1], a[i, c0 + 2]], dt=f64)


@ti.func
def _safe_inv(d):
    r = ti.Vector([0.0, 0.0, 0.0], dt=f64)
    for c in ti.static(range(3)):
        r[c] = ti.select(d[c] != 0.0, 1.0 / d[c], _BIG)
    return r


@ti.func
def _ray_box(nodes: ti.template(), k, o, inv, t0, t1):
    """Entry parameter of the ray into node k's box clipped to [t0, t1]; inf if it misses."""
    a = (_vec(nodes, k, 0) - o) * inv
    b = (_vec(nodes, k, 3) - o) * inv
    tn = ti.max(ti.min(a, b).max(), t0)
    tf = ti.min(ti.max(a, b).min(), t1)
    return ti.select(tn <= tf, tn, ti.math.inf)


@ti.func
def _point_box2(nodes: ti.template(), k, p):
    """Squared distance from point p to node k's box."""
    d = ti.max(ti.max(_vec(nodes, k, 0) - p, p - _vec(nodes, k, 3)), 0.0)
    return d.dot(d)


@ti.func
def _ray_tri(tris: ti.template(), j, o, d, dnorm, eps, par):
    """Moller-Trumbore with widened bounds: (t, det); t = inf when missed. det = -d . n."""
    e1 = _vec(tris, j, 3)
    e2 = _vec(tris, j, 6)
    p = d.cross(e2)
    det = e1.dot(p)
    t = ti.math.inf
    if ti.abs(det) > par * tris[j, 9] * dnorm:
        inv_det = 1.0 / det
        s = o - _vec(tris, j, 0)
        u = s.dot(p) * inv_det
        if u >= -eps and u <= 1.0 + eps:
            q = s.cross(e1)
            v = d.dot(q) * inv_det
            if v >= -eps and u + v <= 1.0 + eps:
                t = e2.dot(q) * inv_det
    return t, det


@ti.func
def _closest_on_tri(tris: ti.template(), j, p):
    """Exact closest point on triangle j to p (Ericson, Real-Time Collision Detection 5.1.5).

    Returns (closest point, barycentric weights of (v0, v1, v2))."""
    a = _vec(tris, j, 0)
    ab = _vec(tris, j, 3)
    ac = _vec(tris, j, 6)
    ap = p - a
    bp = ap - ab
    cp = ap - ac
    d1 = ab.dot(ap)
    d2 = ac.dot(ap)
    d3 = ab.dot(bp)
    d4 = ac.dot(bp)
    d5 = ab.dot(cp)
    d6 = ac.dot(cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    v = 0.0
    w = 0.0
    if d1 <= 0.0 and d2 <= 0.0:
        v = 0.0
        w = 0.0
    elif d3 >= 0.0 and d4 <= d3:
        v = 1.0
        w = 0.0
    elif d6 >= 0.0 and d5 <= d6:
        v = 0.0
        w = 1.0
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        w = 0.0
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        v = 0.0
        w = d2 / (d2 - d6)
    elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        v = 1.0 - w
    else:
        den = 1.0 / (va + vb + vc)
        v = vb * den
        w = vc * den
    return a + v * ab + w * ac, ti.Vector([1.0 - v - w, v, w], dt=f64)


# ---------------------------------------------------------------- kernels


@ti.kernel
def _k_all_hits(nodes: _F2, tris: _F2, tri_part: _I1, origins: _F2, dirs: _F2, rays: _I1, offs: _I1,
                t_min: f64, t_max: f64, eps: f64, par: f64, tol: f64,
                out_t: _F1, out_code: _I1, raw: _I1, kept: _I1):
    """Hits of rays[i], written to out_[offs[i] : offs[i+1]] sorted by t and deduplicated.

    out_code = sign * (leaf position + 1); raw[i] = hits found (may exceed the room:
    then nothing is kept and the ray must be redone with more room); kept[i] = hits kept."""
    for i in range(rays.shape[0]):
        r = rays[i]
        o = _vec(origins, r, 0)
        d = _vec(dirs, r, 0)
        dnorm = d.norm()
        inv = _safe_inv(d)
        base = offs[i]
        room = offs[i + 1] - base
        n = 0
        stack = ti.Vector.zero(i32, _STACK)
        sp = 0
        if _ray_box(nodes, 0, o, inv, t_min, t_max) < ti.math.inf:
            sp = 1
        while sp > 0:
            sp -= 1
            k = stack[sp]
            b = ti.cast(nodes[k, 7], i32)
            a = ti.cast(nodes[k, 6], i32)
            if b < 0:
                for j in range(a, a - b):
                    t, det = _ray_tri(tris, j, o, d, dnorm, eps, par)
                    if t >= t_min and t <= t_max:
                        if n < room:
                            out_t[base + n] = t
                            out_code[base + n] = ti.select(det > 0.0, -(j + 1), j + 1)
                        n += 1
            else:
                if _ray_box(nodes, a, o, inv, t_min, t_max) < ti.math.inf:
                    stack[sp] = a
                    sp += 1
                if _ray_box(nodes, b, o, inv, t_min, t_max) < ti.math.inf:
                    stack[sp] = b
                    sp += 1
        raw[i] = n
        m = 0
        if n <= room:
            # insertion sort by t
            for s in range(1, n):
                ts = out_t[base + s]
                cs = out_code[base + s]
                q = s - 1
                while q >= 0 and out_t[base + q] > ts:
                    out_t[base + q + 1] = out_t[base + q]
                    out_code[base + q + 1] = out_code[base + q]
                    q -= 1
                out_t[base + q + 1] = ts
                out_code[base + q + 1] = cs
            # drop repeats: same part and sign at (nearly) the same t
            tol_t = tol / ti.max(dnorm, 1e-300)
            for s in range(n):
                ts = out_t[base + s]
                cs = out_code[base + s]
                ps = tri_part[ti.abs(cs) - 1]
                keep = 1
                q = m - 1
                while q >= 0 and keep == 1 and out_t[base + q] >= ts - tol_t:
                    cq = out_code[base + q]
                    if (cq > 0) == (cs > 0) and tri_part[ti.abs(cq) - 1] == ps:
                        keep = 0
                    q -= 1
                if keep == 1:
                    out_t[base + m] = ts
                    out_code[base + m] = cs
                    m += 1
        kept[i] = m


@ti.kernel
def _k_compact(rays: _I1, offs: _I1, kept: _I1, dest: _L1, t_in: _F1, code_in: _I1, tri_part: _I1, leaf_tri: _L1,
               out_ray: _L1, out_t: _F1, out_part: _I1, out_tri: _L1, out_sign: _B1):
    """Copy the kept hits of rays[i] from in_[offs[i]:] to out_[dest[i]:], decoding part, triangle, sign."""
    for i in range(rays.shape[0]):
        for s in range(kept[i]):
            c = code_in[offs[i] + s]
            j = ti.abs(c) - 1
            k = dest[i] + s
            out_ray[k] = rays[i]
            out_t[k] = t_in[offs[i] + s]
            out_part[k] = tri_part[j]
            out_tri[k] = leaf_tri[j]
            out_sign[k] = ti.cast(ti.select(c > 0, 1, -1), ti.i8)


@ti.kernel
def _k_first_hit(nodes: _F2, tris: _F2, tri_part: _I1, origins: _F2, dirs: _F2, exclude: _I1,
                 t_min: f64, t_max: f64, eps: f64, par: f64, out_t: _F1, out_j: _I1):
    """Nearest hit with t in (t_min, t_max) ignoring part exclude[i]; out_j = leaf position or -1."""
    for i in range(origins.shape[0]):
        o = _vec(origins, i, 0)
        d = _vec(dirs, i, 0)
        dnorm = d.norm()
        inv = _safe_inv(d)
        ex = exclude[i]
        best = t_max
        best_j = -1
        stack = ti.Vector.zero(i32, _STACK)
        stack_t = ti.Vector.zero(f64, _STACK)
        sp = 0
        t_root = _ray_box(nodes, 0, o, inv, t_min, t_max)
        if t_root < ti.math.inf:
            stack_t[0] = t_root
            sp = 1
        while sp > 0:
            sp -= 1
            k = stack[sp]
            if stack_t[sp] <= best:
                b = ti.cast(nodes[k, 7], i32)
                a = ti.cast(nodes[k, 6], i32)
                if b < 0:
                    for j in range(a, a - b):
                        if tri_part[j] != ex:
                            t, det = _ray_tri(tris, j, o, d, dnorm, eps, par)
                            if t > t_min and t < best:
                                best = t
                                best_j = j
                else:
                    ta = _ray_box(nodes, a, o, inv, t_min, best)
                    tb = _ray_box(nodes, b, o, inv, t_min, best)
                    near = a
                    far = b
                    tn = ta
                    tf = tb
                    if tb < ta:
                        near = b
                        far = a
                        tn = tb
                        tf = ta
                    if tf < ti.math.inf:
                        stack[sp] = far
                        stack_t[sp] = tf
                        sp += 1
                    if tn < ti.math.inf:
                        stack[sp] = near
                        stack_t[sp] = tn
                        sp += 1
        out_j[i] = best_j
        out_t[i] = ti.select(best_j >= 0, best, ti.math.inf)


@ti.kernel
def _k_closest(nodes: _F2, tris: _F2, points: _F2, roots: _I1,
               out_d2: _F1, out_j: _I1, out_c: _F2, out_b: _F2):
    """Closest point to points[i] among the triangles below node roots[i] (-1: none)."""
    for i in range(points.shape[0]):
        p = _vec(points, i, 0)
        root = roots[i]
        best = ti.math.inf
        best_j = -1
        best_c = ti.Vector([0.0, 0.0, 0.0], dt=f64)
        best_b = ti.Vector([0.0, 0.0, 0.0], dt=f64)
        stack = ti.Vector.zero(i32, _STACK)
        stack_d = ti.Vector.zero(f64, _STACK)
        sp = 0
        if root >= 0:
            stack[0] = root
            stack_d[0] = _point_box2(nodes, root, p)
            sp = 1
        while sp > 0:
            sp -= 1
            k = stack[sp]
            if stack_d[sp] <= best:
                b = ti.cast(nodes[k, 7], i32)
                a = ti.cast(nodes[k, 6], i32)
                if b < 0:
                    for j in range(a, a - b):
                        c, bc = _closest_on_tri(tris, j, p)
                        e = p - c
                        d2 = e.dot(e)
                        if d2 < best:
                            best = d2
                            best_j = j
                            best_c = c
                            best_b = bc
                else:
                    da = _point_box2(nodes, a, p)
                    db = _point_box2(nodes, b, p)
                    near = a
                    far = b
                    dn = da
                    df = db
                    if db < da:
                        near = b
                        far = a
                        dn = db
                        df = da
                    if df <= best:
                        stack[sp] = far
                        stack_d[sp] = df
                        sp += 1
                    if dn <= best:
                        stack[sp] = near
                        stack_d[sp] = dn
                        sp += 1
        out_d2[i] = best
        out_j[i] = best_j
        for q in ti.static(range(3)):
            out_c[i, q] = best_c[q]
            out_b[i, q] = best_b[q]


# ---------------------------------------------------------------- results


@dataclass(frozen=True)
class Hits:
    """Ray-surface crossings, sorted by (ray, t).

    ray:      (h,) int64 index of the ray
    t:        (h,) f64 ray parameter of the crossing (distance in units of |direction|)
    part:     (h,) int32 part of the crossed triangle
    triangle: (h,) int64 index of the crossed triangle (in the caster's input order)
    sign:     (h,) int8 sign of dot(triangle normal, direction): +1 the ray leaves, -1 it enters
    offsets:  (r + 1,) int64, the hits of ray i are ``offsets[i]:offsets[i+1]``
    """

    ray: np.ndarray
    t: np.ndarray
    part: np.ndarray
    triangle: np.ndarray
    sign: np.ndarray
    offsets: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True)
class NearParts:
    """Parts near points: one row per (point, part within the radius), sorted by (point, part).

    point:       (h,) int64 index of the query point
    part:        (h,) int32 the part
    distance:    (h,) f64 distance from the point to the part's triangles [length]
    triangle:    (h,) int64 triangle (caster input order) holding the closest point
    closest:     (h, 3) f64 closest point on that part
    barycentric: (h, 3) f64 weights of the triangle's three vertices at the closest point
    """

    point: np.ndarray
    part: np.ndarray
    distance: np.ndarray
    triangle: np.ndarray
    closest: np.ndarray
    barycentric: np.ndarray

    def __len__(self) -> int:
        return int(self.point.shape[0])


# ---------------------------------------------------------------- the caster


def _rows(a, name, width=3) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must have shape (n, {width}), got {a.shape}")
    return a


class RayCaster:
    """Ray and closest-point queries against a triangle soup.

    vertices:       (nv, 3) f64 vertex positions [length]
    triangles:      (nt, 3) int vertex indices, counter-clockwise seen from the normal's side
    triangle_parts: (nt,) int part of each triangle (>= 0)
    n_parts:        number of parts (default ``max(triangle_parts) + 1``)
    eps:            widening of the barycentric bounds of the ray-triangle test (dimensionless)
    tolerance:      hits of one ray on one part with one sign closer than
                    ``tolerance * diagonal`` along the ray count once (dimensionless)
    parallel:       rays with ``|cos(ray, normal)| <= parallel`` do not hit a triangle
    leaf_size:      most triangles per BVH leaf
    split:          BVH split rule, ``"sah"`` or ``"median"`` (see :func:`~smem_core.kernels.bvh.build_bvh`)
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, triangle_parts: np.ndarray,
                 n_parts: int | None = None, *, eps: float = 1e-9, tolerance: float = 1e-9,
                 parallel: float = 1e-12, leaf_size: int = 4, split: str = "sah"):
        self.vertices = _rows(vertices, "vertices")
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.triangle_parts = np.ascontiguousarray(triangle_parts, dtype=np.int64).reshape(-1)
        if self.triangle_parts.shape[0] != self.triangles.shape[0]:
            raise ValueError("triangle_parts must have one entry per triangle")
        if len(self.triangles) and (self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices)):
            raise ValueError("triangle vertex index out of range")
        if len(self.triangle_parts) and self.triangle_parts.min() < 0:
            raise ValueError("part indices must be >= 0")
        self.n_parts = int(n_parts if n_parts is not None else
                           (self.triangle_parts.max() + 1 if len(self.triangle_parts) else 0))
        self.eps = float(eps)
        self.parallel = float(parallel)
        v = self.vertices[self.triangles]  # (nt, 3, 3)
        e1 = v[:, 1] - v[:, 0]
        e2 = v[:, 2] - v[:, 0]
        nrm = np.linalg.norm(np.cross(e1, e2), axis=1)
        edge2 = np.maximum(np.einsum("ij,ij->i", e1, e1), np.einsum("ij,ij->i", e2, e2))
        good = np.flatnonzero(nrm > 1e-14 * edge2)
        if len(self.vertices):
            box = np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])
        else:
            box = np.zeros((2, 3))
        self.box = box  #: (2, 3) bounding box of the vertices
        self.diagonal = float(np.linalg.norm(box[1] - box[0]))
        self.dedupe_length = float(tolerance) * max(self.diagonal, 1e-300)  #: [length]
        self.n_degenerate = int(len(self.triangles) - len(good))
        lo = v[good].min(axis=1)
        hi = v[good].max(axis=1)
        pad = 2.0 * self.eps * max(self.diagonal, 1e-300)
        self.bvh: BVH = build_bvh(lo - pad, hi + pad, self.triangle_parts[good], self.n_parts, leaf_size,
                                  split)
        leaf_tri = good[self.bvh.order]  # original index of each leaf position
        self._leaf_tri = np.ascontiguousarray(leaf_tri, dtype=np.int64)
        self._tris = np.ascontiguousarray(np.concatenate(
            [v[leaf_tri, 0], e1[leaf_tri], e2[leaf_tri], nrm[leaf_tri, None]], axis=1))
        self._tri_part = np.ascontiguousarray(self.triangle_parts[leaf_tri], dtype=np.int32)
        self._nodes = np.ascontiguousarray(self.bvh.nodes)
        self._roots = self.bvh.part_roots.astype(np.int32)
        self._empty = len(leaf_tri) == 0

    # -------------------------------------------------------------- rays

    def all_hits(self, origins: np.ndarray, directions: np.ndarray, t_min: float = 0.0,
                 t_max: float = _INF, room: int = 8, chunk: int = 1 << 18) -> Hits:
        """Every crossing of every ray with ``t_min <= t <= t_max``, sorted by (ray, t).

        origins, directions: (r, 3). ``room``: hits stored per ray on the first
        pass; a ray with more is cast again with exactly the room it needs, so no
        hit is lost. ``chunk``: rays per kernel launch (bounds the memory).
        """
        o = _rows(origins, "origins")
        d = _rows(directions, "directions")
        if o.shape != d.shape:
            raise ValueError("origins and directions must have the same shape")
        nr = len(o)
        if self._empty or nr == 0:
            z = np.zeros(0, np.int64)
            return Hits(z, np.zeros(0), z.astype(np.int32), z, z.astype(np.int8), np.zeros(nr + 1, np.int64))
        ensure_taichi()
        room = max(int(room), 1)
        pieces = []
        counts = np.zeros(nr, np.int64)
        for c0 in range(0, nr, chunk):
            ids = np.arange(c0, min(nr, c0 + chunk), dtype=np.int32)
            t, code, kept, raw, offs = self._cast(o, d, ids, np.full(len(ids), room), t_min, t_max)
            over = raw > room
            kept1 = np.where(over, 0, kept)
            if over.any():  # cast again with room for every hit
                t2, code2, kept2, _, offs2 = self._cast(o, d, ids[over], raw[over], t_min, t_max)
                kept[over] = kept2
            dest = np.concatenate([[0], np.cumsum(kept)])
            out = (np.empty(dest[-1], np.int64), np.empty(dest[-1]), np.empty(dest[-1], np.int32),
                   np.empty(dest[-1], np.int64), np.empty(dest[-1], np.int8))
            self._compact(ids, offs, kept1, dest[:-1], t, code, out)
            if over.any():
                self._compact(ids[over], offs2, kept2, dest[:-1][over], t2, code2, out)
            pieces.append(out)
            counts[ids] = kept
        ray, t, part, tri, sign = (np.concatenate(x) for x in zip(*pieces))
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return Hits(ray=ray, t=t, part=part, triangle=tri, sign=sign, offsets=offsets)

    def _compact(self, ids, offs, kept, dest, t, code, out):
        _k_compact(np.ascontiguousarray(ids, np.int32), offs, np.ascontiguousarray(kept, np.int32),
                   np.ascontiguousarray(dest, np.int64), t, code, self._tri_part, self._leaf_tri, *out)

    def _cast(self, o, d, ids, rooms, t_min, t_max):
        offs = np.concatenate([[0], np.cumsum(rooms)])
        if offs[-1] >= 2**31:
            raise ValueError("too many hits for one launch: use a smaller chunk")
        offs = offs.astype(np.int32)
        out_t = np.empty(int(offs[-1]))
        out_code = np.empty(int(offs[-1]), np.int32)
        raw = np.empty(len(ids), np.int32)
        kept = np.empty(len(ids), np.int32)
        _k_all_hits(self._nodes, self._tris, self._tri_part, o, d, np.ascontiguousarray(ids, np.int32), offs,
                    float(t_min), min(float(t_max), _BIG), self.eps, self.parallel, self.dedupe_length,
                    out_t, out_code, raw, kept)
        return out_t, out_code, kept.astype(np.int64), raw.astype(np.int64), offs

    def first_hit(self, origins: np.ndarray, directions: np.ndarray, t_min: float = 0.0,
                  exclude_part: np.ndarray | None = None, t_max: float = _INF):
        """Nearest crossing with ``t_min < t < t_max`` of each ray.

        exclude_part: (r,) int, a part each ray ignores (-1: none).
        Returns ``(t (r,) f64, part (r,) int32, triangle (r,) int64)``;
        ``t = inf``, ``part = triangle = -1`` where nothing is hit.
        """
        o = _rows(origins, "origins")
        d = _rows(directions, "directions")
        if o.shape != d.shape:
            raise ValueError("origins and directions must have the same shape")
        nr = len(o)
        if exclude_part is None:
            ex = np.full(nr, -1, np.int32)
        else:
            ex = np.ascontiguousarray(np.broadcast_to(exclude_part, (nr,)), dtype=np.int32)
        if self._empty or nr == 0:
            return np.full(nr, _INF), np.full(nr, -1, np.int32), np.full(nr, -1, np.int64)
        ensure_taichi()
        t = np.empty(nr)
        j = np.empty(nr, np.int32)
        _k_first_hit(self._nodes, self._tris, self._tri_part, o, d, ex, float(t_min), min(float(t_max), _BIG),
                     self.eps, self.parallel, t, j)
        hit = j >= 0
        part = np.where(hit, self._tri_part[np.maximum(j, 0)], -1).astype(np.int32)
        tri = np.where(hit, self._leaf_tri[np.maximum(j, 0)], -1).astype(np.int64)
        return t, part, tri

    # -------------------------------------------------------------- points

    def nearest_per_part(self, points: np.ndarray, radius: float) -> NearParts:
        """Every part with a triangle within ``radius`` of each point, with the exact closest point.

        points: (k, 3); radius [length]. The parts whose subtree box lies within ``radius`` of a point
        are its candidates; each (point, candidate) pair gets one pruned closest-point search in that
        part's subtree (as :meth:`closest`), so the cost does not grow with the triangles in reach.
        """
        p = _rows(points, "points")
        k = len(p)
        if self._empty or k == 0:
            z = np.zeros(0, np.int64)
            return NearParts(z, z.astype(np.int32), np.zeros(0), z, np.zeros((0, 3)), np.zeros((0, 3)))
        r2 = float(radius) ** 2
        with_tris = np.flatnonzero(self._roots >= 0)
        lo, hi = self._nodes[self._roots[with_tris], 0:3], self._nodes[self._roots[with_tris], 3:6]
        chunk = max(1, (1 << 22) // max(len(with_tris), 1))  # bounds the (chunk, parts, 3) box gaps
        pts, parts = [], []
        for c0 in range(0, k, chunk):
            x = p[c0:c0 + chunk, None, :]
            gap = np.maximum(np.maximum(lo - x, x - hi), 0.0)
            i, j = np.nonzero(np.einsum("kpi,kpi->kp", gap, gap) <= r2)  # row-major: sorted by (point, part)
            pts.append(i + c0)
            parts.append(with_tris[j])
        pt, part = np.concatenate(pts), np.concatenate(parts)
        d2, j, c, b = self._closest_below(p[pt], self._roots[part])
        keep = d2 <= r2
        return NearParts(point=pt[keep].astype(np.int64), part=part[keep].astype(np.int32),
                         distance=np.sqrt(d2[keep]), triangle=self._leaf_tri[j[keep]], closest=c[keep],
                         barycentric=b[keep])

    def _closest_below(self, p: np.ndarray, roots: np.ndarray):
        """Squared distance (k,), leaf position (k,) int32, closest point (k, 3) and barycentrics (k, 3) of
        each point among the triangles below node ``roots`` (k,) (-1: none)."""
        ensure_taichi()
        k = len(p)
        d2 = np.empty(k)
        j = np.empty(k, np.int32)
        c = np.empty((k, 3))
        b = np.empty((k, 3))
        if k:
            _k_closest(self._nodes, self._tris, p, np.ascontiguousarray(roots, dtype=np.int32), d2, j, c, b)
        return d2, j, c, b

    def closest(self, points: np.ndarray, parts: np.ndarray | None = None):
        """Closest point on one given part per point (``parts=None``: on any part).

        points: (k, 3); parts: (k,) int (or one int for all).
        Returns ``(distance (k,), triangle (k,) int64, closest (k, 3), barycentric (k, 3))``;
        distance = inf and triangle = -1 for a part without triangles.
        """
        p = _rows(points, "points")
        k = len(p)
        if parts is None:
            roots = np.zeros(k, np.int32) if not self._empty else np.full(k, -1, np.int32)
        else:
            pa = np.broadcast_to(np.asarray(parts, dtype=np.int64), (k,))
            if k and (pa.min() < 0 or pa.max() >= self.n_parts):
                raise ValueError(f"part index out of range 0..{self.n_parts - 1}")
            roots = np.ascontiguousarray(self._roots[pa] if k else np.zeros(0, np.int32), dtype=np.int32)
        if k == 0 or self._empty:
            return np.full(k, _INF), np.full(k, -1, np.int64), np.zeros((k, 3)), np.zeros((k, 3))
        d2, j, c, b = self._closest_below(p, roots)
        tri = np.where(j >= 0, self._leaf_tri[np.maximum(j, 0)], -1).astype(np.int64)
        return np.sqrt(d2), tri, c, b
