"""Closest points and ray distances between rest points and parts: the inputs of distance weights.

For a point ``X`` and a part ``p`` within reach (docs/design.md section 6):

* ``y_p`` the closest point on ``p`` (the tessellation's closest point, then
  Newton-refined on the part itself from the tessellation's interpolated surface
  parameters), ``d_p = |X - y_p|`` and ``u = (X - y_p) / d_p``;
* ``h_p`` the distance from ``y_p`` along ``u`` to the first crossing of the
  tessellation of another part (``inf`` if none); with rule ``self_inside``
  also whether the ray meets ``p`` itself before any other part.

Gradients with respect to ``X`` are analytic: ``grad d = u`` (the gradient of
the distance to a surface), and, with ``N`` the unit normal of the hit
triangle and ``J = dy/dX`` the Jacobian of the closest-point map,
``grad h = -(J^T N + (h / d) (I - J)^T (I - u u^T) N) / (N . u)``
(differentiating ``N . (y + h u - z) = 0`` with ``du = (I - u u^T)(dX - dy) / d``).
``J`` comes from the surface's second derivatives (implicit differentiation of
the closest-point condition, with parameters on a boundary held fixed) or, for
a part without ``derivatives``, from central differences of its closest points.

Shapes: ``k`` query points, ``h`` (point, part) pairs. Lengths in model units.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .rest import RestGeometry
from .rounding import position_noise

#: distances below this fraction of the model size count as "on the surface"
ON_SURFACE = 1e-12
#: ray hits closer than this fraction of the model size to the ray origin are ignored
RAY_TMIN = 1e-9
#: a Newton-refined closest point farther than the tessellation's by more than this fraction
#: of the part size is rejected (a different local minimum)
REFINE_SLACK = 0.02
#: models with at most this many parts find the parts in reach by one closest-point query per part
FEW_PARTS = 8
#: on a flat part, interpolated parameters within this fraction of the part size of the point are kept
FLAT_PARAM_TOL = 1e-13


@dataclass(frozen=True)
class Proximity:
    """(point, part) pairs within a radius, with closest points and ray distances.

    point, part:   (h,) int64, sorted by (point, part)
    distance:      (h,) ``d`` [length]
    closest:       (h, 3) ``y`` on the part [length]
    params:        (h, 2) surface parameters of ``y``
    direction:     (h, 3) unit ``u = (X - y) / d`` (zero where ``d`` is 0)
    hit:           (h,) ``h`` [length], inf where the ray meets no other part (within the hit limit)
    self_first:    (h,) True where the ray meets the part itself before any other part
    grad_distance: (h, 3) ``grad d`` (dimensionless)
    grad_hit:      (h, 3) ``grad h`` (dimensionless; zero where ``h`` is inf)
    radius:        the search radius [length]
    """

    point: np.ndarray
    part: np.ndarray
    distance: np.ndarray
    closest: np.ndarray
    params: np.ndarray
    direction: np.ndarray
    hit: np.ndarray
    self_first: np.ndarray
    grad_distance: np.ndarray
    grad_hit: np.ndarray
    radius: float

    def __len__(self) -> int:
        return int(self.point.shape[0])

    def subset(self, mask: np.ndarray, radius: float | None = None) -> "Proximity":
        """The pairs where ``mask`` (h,) holds."""
        vals = {f.name: getattr(self, f.name) for f in fields(self)}
        out = {k: (v[mask] if isinstance(v, np.ndarray) else v) for k, v in vals.items()}
        if radius is not None:
            out["radius"] = float(radius)
        return Proximity(**out)


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def closest_point_jacobian(part, X: np.ndarray, Y: np.ndarray, params: np.ndarray, step: float) -> np.ndarray:
    """(h, 3, 3) ``dy/dX`` of the closest-point map of ``part`` at query points X (h, 3).

    Y (h, 3), params (h, 2): the closest points and their parameters. Analytic for a
    part with ``derivatives(u, v, order=2)``, ``domain`` and ``closed()`` (NURBS):
    ``J = T H^+ T^T`` over the free parameters, ``T = [S_u S_v]``,
    ``H = T^T T + [S_ab . (S - X)]``; a parameter on a (non-closed) bound that the
    distance gradient pushes against is held fixed. Otherwise central differences
    with ``step`` [length], Newton seeded at ``params``.
    """
    h = X.shape[0]
    if h == 0:
        return np.zeros((0, 3, 3))
    if not (hasattr(part, "derivatives") and hasattr(part, "domain")):
        J = np.empty((h, 3, 3))
        for a in range(3):
            e = np.zeros(3)
            e[a] = step
            yp, _ = part.closest_points(X + e, seeds=params)
            ym, _ = part.closest_points(X - e, seeds=params)
            J[:, :, a] = (yp - ym) / (2.0 * step)
        return J
    S, Su, Sv, Suu, Suv, Svv = part.derivatives(params[:, 0], params[:, 1], order=2)
    r = S - X
    T = np.stack([Su, Sv], axis=2)  # (h, 3, 2)
    H = np.empty((h, 2, 2))
    H[:, 0, 0] = _rowdot(Su, Su) + _rowdot(Suu, r)
    H[:, 0, 1] = H[:, 1, 0] = _rowdot(Su, Sv) + _rowdot(Suv, r)
    H[:, 1, 1] = _rowdot(Sv, Sv) + _rowdot(Svv, r)
    g = np.stack([_rowdot(Su, r), _rowdot(Sv, r)], axis=1)
    dom = np.array(part.domain, dtype=float)  # (2, 2)
    lo, hi = dom[:, 0], dom[:, 1]
    width = hi - lo
    closed = np.array(part.closed() if hasattr(part, "closed") else (False, False), dtype=bool)
    scale = np.linalg.norm(np.stack([Su, Sv], 1), axis=2) * np.maximum(np.linalg.norm(r, axis=1), 1e-300)[:, None]
    at_lo = params <= lo + 1e-12 * width
    at_hi = params >= hi - 1e-12 * width
    push = 1e-9 * scale
    fixed = ~closed & ((at_lo & (g > push)) | (at_hi & (g < -push)))
    free = ~fixed  # (h, 2)
    mask = free[:, :, None] & free[:, None, :]
    Hf = np.where(mask, H, 0.0)
    # fixed parameters: identity rows so the inverse stays finite; their T columns are zeroed
    Hf[:, 0, 0] = np.where(free[:, 0], Hf[:, 0, 0], 1.0)
    Hf[:, 1, 1] = np.where(free[:, 1], Hf[:, 1, 1], 1.0)
    Tf = T * free[:, None, :]
    Hinv = np.linalg.pinv(Hf, rcond=1e-12, hermitian=True)
    return np.einsum("hia,hab,hjb->hij", Tf, Hinv, Tf)


def _at_bounds(part, params: np.ndarray) -> np.ndarray:
    """(h,) True where a parameter lies on a (non-closed) bound of the part's domain, or on one of its
    trimming loops (a part with ``on_boundary(params)``, such as a trimmed NURBS surface)."""
    dom = np.array(part.domain, dtype=float)
    lo, hi = dom[:, 0], dom[:, 1]
    tol = 1e-9 * (hi - lo)
    closed = np.array(part.closed() if hasattr(part, "closed") else (False, False), dtype=bool)
    at = (params <= lo + tol) | (params >= hi - tol)
    out = np.any(at & ~closed, axis=1)
    if hasattr(part, "on_boundary") and len(params):
        out |= np.asarray(part.on_boundary(params), dtype=bool)
    return out


def grad_ray_distance(u: np.ndarray, d: np.ndarray, h: np.ndarray, N: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(h, 3) ``grad h`` for rays from the closest point along u (h, 3) to planes with unit normals N (h, 3).

    d (h,): distances to the closest point; h (h,): ray lengths; J (h, 3, 3): ``dy/dX``.
    """
    Nu = _rowdot(N, u)
    PN = N - Nu[:, None] * u  # (I - u u^T) N
    JT_N = np.einsum("hji,hj->hi", J, N)
    IJT_PN = PN - np.einsum("hji,hj->hi", J, PN)
    safe = np.where(np.abs(Nu) > 1e-300, Nu, 1e-300)
    return -(JT_N + (h / d)[:, None] * IJT_PN) / safe[:, None]


def near_parts(rest: RestGeometry, X: np.ndarray, radius: float):
    """Every (point, part) within ``radius`` on the tessellation, sorted by (point, part)
    (:class:`~smem_core.kernels.raycast.NearParts`).

    Models with at most :data:`FEW_PARTS` parts query each part's closest point (a pruned
    nearest search, whose cost does not grow with the radius); others query it only for the
    parts whose bounding box is within ``radius`` (:meth:`~smem_core.kernels.raycast.RayCaster.nearest_per_part`).
    """
    if rest.n_parts > FEW_PARTS:
        return rest.caster.nearest_per_part(X, radius)
    from ..kernels.raycast import NearParts

    cols = []
    for p in range(rest.n_parts):
        d, tri, c, b = rest.caster.closest(X, p)
        keep = np.flatnonzero(d <= radius)
        cols.append((keep, np.full(keep.size, p), d[keep], tri[keep], c[keep], b[keep]))
    pt, pa, d, tri, c, b = (np.concatenate([col[i] for col in cols]) for i in range(6))
    srt = np.lexsort((pa, pt))
    return NearParts(point=pt[srt].astype(np.int64), part=pa[srt].astype(np.int32), distance=d[srt],
                     triangle=tri[srt].astype(np.int64), closest=c[srt], barycentric=b[srt])


def nearest_parts(rest: RestGeometry, X: np.ndarray) -> np.ndarray:
    """(k,) the part whose tessellation is nearest to each point."""
    if len(X) == 0:
        return np.zeros(0, dtype=np.int64)
    _, tri, _, _ = rest.caster.closest(X)
    return rest.mesh.triangle_parts[np.maximum(tri, 0)].astype(np.int64)


def proximity(
    rest: RestGeometry,
    X: np.ndarray,
    radius: float,
    *,
    refine: bool = True,
    self_rule: bool = False,
    gradients: bool = True,
    hit_limit: float = np.inf,
    skip_lonely: bool = False,
    rays: bool = True,
) -> Proximity:
    """Closest points, distances and ray distances of every (point, part) pair within ``radius``.

    X: (k, 3) rest points; radius [length] (on the tessellation, so pairs just
    beyond it on the exact surface are included). refine: Newton-refine the closest
    points on the parts. self_rule: also find whether each ray meets its own part
    first (rule ``self_inside``). gradients: compute ``grad d`` and ``grad h``.
    hit_limit [length]: rays look for other parts only this far (``h = inf`` beyond;
    distance weights with cutoff ``alpha`` do not depend on ``h >= alpha``).
    skip_lonely: pairs of points with only one part within ``radius`` keep the
    tessellation's closest point and cast no ray (``h = inf``): their blending weight is
    one whatever the distances, so the work would not change it. rays: False casts no ray at
    all (``h = inf`` and ``grad h = 0`` for every pair; weights from the distances alone).

    Flat parts (:attr:`RestGeometry.flat`) keep the tessellation's closest point, which
    is exact, and are refined only on their outline.
    """
    X = np.ascontiguousarray(X, dtype=float).reshape(-1, 3)
    near = near_parts(rest, X, radius)
    point = near.point.astype(np.int64)
    part = near.part.astype(np.int64)
    tess_closest = np.asarray(near.closest, dtype=float)
    params = rest.seed_params(near.triangle, near.barycentric)
    Y = tess_closest.copy()
    n = point.shape[0]
    Xp = X[point]
    # a point with a single part in reach has weight one on it whatever d and h are: skip its work
    lonely = (np.bincount(point, minlength=X.shape[0])[point] == 1) if skip_lonely else np.zeros(n, dtype=bool)
    work = np.flatnonzero(~lonely)
    order = work[np.argsort(part[work], kind="stable")]
    bounds = np.searchsorted(part[order], np.arange(rest.n_parts + 1))
    on_boundary = np.zeros(n, dtype=bool)
    for p in range(rest.n_parts):
        idx = order[bounds[p]:bounds[p + 1]]
        if idx.size == 0:
            continue
        part_p = rest.parts[p]
        has_domain = hasattr(part_p, "domain")
        if has_domain:
            on_boundary[idx] = _at_bounds(part_p, params[idx])
        if not refine:
            continue
        if rest.flat[p] and has_domain and hasattr(part_p, "evaluate"):
            # the triangles are the surface: the tessellation's point is exact; only points on the
            # outline need exact parameters (for the closest-point Jacobian), and the interpolated
            # ones are exact where they reproduce the point (affinely parametrised patches)
            idx = idx[on_boundary[idx]]
            if idx.size == 0:
                continue
            exact = np.linalg.norm(part_p.evaluate(params[idx, 0], params[idx, 1]) - Y[idx], axis=1) \
                <= max(FLAT_PARAM_TOL * rest.lengths[p], position_noise(Y[idx]))
            idx = idx[~exact]
            if idx.size == 0:
                continue
        y, prm = part_p.closest_points(Xp[idx], seeds=params[idx])
        # the exact surface lies within the tessellation's chord error of its triangles; a refined
        # point much farther than that is a different local minimum: keep the tessellation's there
        better = np.linalg.norm(Xp[idx] - y, axis=1) <= near.distance[idx] + REFINE_SLACK * rest.lengths[p]
        Y[idx] = np.where(better[:, None], y, Y[idx])
        params[idx] = np.where(better[:, None], prm, params[idx])
        if has_domain:
            on_boundary[idx] = _at_bounds(part_p, params[idx])
    diff = Xp - Y
    d = np.linalg.norm(diff, axis=1)
    on = d <= max(ON_SURFACE * rest.size, position_noise(Xp))
    u = np.where(on[:, None], 0.0, diff / np.where(on, 1.0, d)[:, None])

    cast = np.flatnonzero(~on & ~lonely) if rays else np.zeros(0, dtype=np.int64)
    hit = np.full(n, np.inf)
    hit_tri = np.full(n, -1, dtype=np.int64)
    self_first = np.zeros(n, dtype=bool)
    if cast.size:
        tmin = RAY_TMIN * rest.size
        # the ray starts from the tessellation's closest point, not the refined one: on a curved rim that a
        # neighbour shares, the exact point lies outside the neighbour's polygon, and a ray from it would
        # cross that polygon at once (h ~ 0: the parts would not blend across their common edge)
        t, hp, tri = rest.caster.first_hit(tess_closest[cast], u[cast], t_min=tmin, exclude_part=part[cast],
                                           t_max=float(hit_limit))
        hit[cast] = t
        hit_tri[cast] = tri
        if self_rule:
            # start past the tessellation's own sheet near y (its gap to the exact surface)
            gap = 4.0 * np.linalg.norm(Y[cast] - tess_closest[cast], axis=1) + tmin
            t2, hp2, _ = rest.caster.first_hit(Y[cast] + gap[:, None] * u[cast], u[cast], t_min=0.0)
            # other parts beyond the hit limit were not looked for: compare with an unlimited ray
            t_other = t.copy()
            far = ~np.isfinite(t)
            if np.any(far) and np.isfinite(hit_limit):
                t_other[far] = rest.caster.first_hit(Y[cast][far], u[cast][far], t_min=tmin,
                                                     exclude_part=part[cast][far])[0]
            self_first[cast] = (hp2 == part[cast]) & (t2 + gap < t_other)

    grad_d = u.copy()
    grad_h = np.zeros((n, 3))
    if gradients:
        need = np.flatnonzero(np.isfinite(hit) & ~on & ~lonely)
        if need.size:
            N = rest.triangle_normals(hit_tri[need])
            J = np.zeros((need.size, 3, 3))
            step = 1e-6 * rest.size
            pn = part[need]
            for p in np.unique(pn):
                sel = np.flatnonzero(pn == p)
                if rest.flat[p]:
                    # interior of a plane: y is the projection, J = I - n n^T
                    nrm = rest.plane_normals[p]
                    J[sel] = np.eye(3) - np.outer(nrm, nrm)
                    sel = sel[on_boundary[need[sel]]]
                    if sel.size == 0:
                        continue
                ids = need[sel]
                J[sel] = closest_point_jacobian(rest.parts[p], Xp[ids], Y[ids], params[ids], step)
            grad_h[need] = grad_ray_distance(u[need], d[need], hit[need], N, J)
    return Proximity(point=point, part=part, distance=d, closest=Y, params=params, direction=u, hit=hit,
                     self_first=self_first, grad_distance=grad_d, grad_hit=grad_h, radius=float(radius))
