"""A trimmed NURBS surface: a :class:`NurbsSurface` restricted to a region of its parameter domain.

The region is bounded by closed polylines in ``(u, v)`` (trimming loops): loop 0 is the outer
boundary, counter-clockwise; the others are holes, clockwise. Each loop is an ``(n + 1, 2)``
array whose last point repeats the first (so an open loop can be told from a closed one). A
point of the part is one whose parameters lie inside the outer loop and outside every hole.

Everything that depends on the region follows it:

* :meth:`TrimmedNurbsSurface.sample`: knot-span cells wholly inside keep the tensor rule of the
  untrimmed surface; cells the boundary crosses are clipped to the region (shapely) and the
  clipped polygon is cut into triangles (constrained Delaunay), each integrated by a collapsed
  (Duffy) tensor Gauss rule. The area weights sum to the area of the trimmed surface up to the
  polyline approximation of the trimming curves (second order in the loop spacing).
* :meth:`TrimmedNurbsSurface.tessellate`: the untrimmed parameter grid's cells that lie well
  inside the region, two triangles each, and a constrained Delaunay triangulation (shapely) of
  the band that remains along the loops. Boundary vertices are exactly the loop points (no
  point is added on a loop, so faces that sample a shared edge at the same points meet without
  gaps); the mesh is conforming (every grid vertex on the band's outline is a band vertex).
* :meth:`TrimmedNurbsSurface.closest_points`: the untrimmed closest point where it lies in the
  region, otherwise the closest point of the boundary polyline mapped onto the surface.

Lengths are model units; parameters those of the knots.
"""
from __future__ import annotations

import warnings as _warnings

import numpy as np
import scipy.sparse as sp

from smem_core.errors import GeometryError
from smem_core.geometry import Samples, Tessellation

from .rules import gauss_legendre
from .surface import NurbsSurface

#: relative (to the domain's width) gap above which a loop counts as open
CLOSE_TOL = 1e-4
#: relative distance outside the domain clipped silently / clipped with a warning (beyond: an error)
OUTSIDE_SILENT, OUTSIDE_WARN = 1e-9, 1e-2


def _signed_area(loop: np.ndarray) -> float:
    """Shoelace area of a closed (n + 1, 2) polyline; > 0 when counter-clockwise."""
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def check_loops(loops, domain, label: str) -> tuple[list[np.ndarray], list[str]]:
    """Validated loops (each (n + 1, 2), closed exactly, outer CCW, holes CW) and warnings.

    Raises :class:`GeometryError` naming the part and the loop for a loop that is not an
    (n, 2) array of finite numbers, has fewer than 3 distinct points, is open, crosses
    itself or another loop, lies outside the outer loop (a hole), or leaves the parameter
    domain by more than 1 % of its width (less is clipped onto the domain, with a warning).
    """
    import shapely

    lo = np.array([domain[0][0], domain[1][0]], float)
    hi = np.array([domain[0][1], domain[1][1]], float)
    width = hi - lo
    if not isinstance(loops, (list, tuple)) or len(loops) == 0:
        raise GeometryError("trimming loops must be a non-empty list (outer loop first, then holes)", part=label)
    out, notes = [], []
    for k, raw in enumerate(loops):
        what = "outer loop 0" if k == 0 else f"hole loop {k}"
        try:
            L = np.array(raw, dtype=float)
        except (TypeError, ValueError):
            raise GeometryError(f"trimming {what} is not an (n, 2) array of numbers", part=label) from None
        if L.ndim != 2 or L.shape[1] != 2 or L.shape[0] < 4:
            raise GeometryError(
                f"trimming {what} must be an (n, 2) array of (u, v) points, at least 3 distinct ones and the "
                f"first repeated at the end; got shape {L.shape}", part=label)
        if not np.all(np.isfinite(L)):
            raise GeometryError(f"trimming {what} has a point that is not finite (NaN or inf)", part=label)
        gap = np.abs(L[-1] - L[0]) / width
        if gap.max() > CLOSE_TOL:
            raise GeometryError(
                f"trimming {what} is open: its last point {L[-1].tolist()} is not its first {L[0].tolist()} "
                f"(a loop must end where it starts)", part=label)
        L[-1] = L[0]
        # drop repeated consecutive points (zero-length segments)
        keep = np.concatenate([[True], np.abs(np.diff(L, axis=0)).max(axis=1) > 1e-14 * width.max()])
        keep[-1] = True
        L = L[keep]
        if L.shape[0] < 4:
            raise GeometryError(f"trimming {what} has fewer than 3 distinct points", part=label)
        out_by = np.maximum(lo - L, L - hi) / width  # (n, 2) > 0 outside
        worst = float(out_by.max())
        if worst > OUTSIDE_WARN:
            j = int(np.argmax(out_by.max(axis=1)))
            raise GeometryError(
                f"trimming {what} leaves the parameter domain u in [{lo[0]:g}, {hi[0]:g}], v in [{lo[1]:g}, "
                f"{hi[1]:g}]: point {j} = {L[j].tolist()}", part=label)
        if worst > OUTSIDE_SILENT:
            notes.append(f"part {label}: trimming {what} leaves the parameter domain by up to {worst:.2g} of its "
                         "width; clipped onto the domain")
        L = np.clip(L, lo, hi)
        ring = shapely.LinearRing(L)
        if not ring.is_simple:
            raise GeometryError(f"trimming {what} crosses itself ({shapely.is_valid_reason(shapely.Polygon(L))})",
                                part=label)
        area = _signed_area(L)
        if abs(area) <= 1e-14 * width.prod():
            raise GeometryError(f"trimming {what} encloses no area", part=label)
        if (area > 0) != (k == 0):
            L = L[::-1].copy()  # outer counter-clockwise, holes clockwise
        out.append(L)
    poly = shapely.Polygon(out[0], out[1:])
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        outer = shapely.Polygon(out[0])
        bad = [k for k in range(1, len(out)) if not outer.contains(shapely.Polygon(out[k]))]
        which = f"hole loop {bad[0]} is not inside the outer loop" if bad else "the loops cross or touch each other"
        raise GeometryError(f"trimming loops are not a valid region: {which} ({reason})", part=label)
    return out, notes


def _duffy(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n*n, 2) barycentric-free reference points (s, t) and (n*n,) weights of the collapsed Gauss rule
    on the triangle {(0,0), (1,0), (1,1)} mapped as ``x = s, y = s t`` (weight includes the Jacobian s)."""
    x, w = gauss_legendre(n, 0.0, 1.0)
    S, T = np.meshgrid(x, x, indexing="ij")
    W = np.outer(w, w) * S
    return np.stack([S.reshape(-1), T.reshape(-1)], 1), W.reshape(-1)


class TrimmedNurbsSurface(NurbsSurface):
    """A NURBS surface trimmed by closed loops in parameter space (see the module docs).

    loops: list of (n_k + 1, 2) closed polylines in (u, v), the outer one first. Validated by
    :func:`check_loops`; ``trim_warnings`` lists what was corrected (for ``Model.warnings``).
    """

    def __init__(self, degrees, knots, control_points, weights=None, name: str = "", loops=None,
                 _checked: bool = False):
        super().__init__(degrees, knots, control_points, weights, name)
        label = self.name or "<unnamed>"
        if loops is None:
            (u0, u1), (v0, v1) = self.domain
            loops = [np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1], [u0, v0]])]
        if _checked:
            checked, notes = [np.array(L, dtype=float) for L in loops], []
        else:
            checked, notes = check_loops(loops, self.domain, label)
        for L in checked:
            L.flags.writeable = False
        self._loops = tuple(checked)
        self.trim_warnings: list[str] = notes
        self._poly = None
        self._boundary3d = None

    @classmethod
    def from_surface(cls, surface: NurbsSurface, loops, name: str | None = None) -> "TrimmedNurbsSurface":
        """``surface`` trimmed by ``loops`` (same degrees, knots, control points and weights)."""
        return cls(surface.degrees, surface.knots, surface.grid, surface.weights,
                   surface.name if name is None else name, loops)

    # ----------------------------------------------------------------- data
    @property
    def loops(self) -> tuple[np.ndarray, ...]:
        """The trimming loops, each (n + 1, 2) with the first point repeated last; outer (CCW) first."""
        return self._loops

    def untrimmed(self) -> NurbsSurface:
        """The underlying surface without its trims."""
        return NurbsSurface(self.degrees, self.knots, self.grid, self.weights, self.name)

    def _polygon(self):
        import shapely

        if self._poly is None:
            self._poly = shapely.Polygon(self._loops[0], self._loops[1:])
            shapely.prepare(self._poly)
        return self._poly

    def contains(self, params: np.ndarray) -> np.ndarray:
        """(k,) True where (k, 2) parameters lie in the trimmed region (boundary included)."""
        import shapely

        p = np.asarray(params, dtype=float).reshape(-1, 2)
        poly = self._polygon()
        inside = shapely.contains_xy(poly, p[:, 0], p[:, 1])
        if not inside.all():  # points on the boundary count as inside
            w = np.array([b - a for a, b in self.domain])
            near = shapely.distance(poly.boundary, shapely.points(p[~inside])) <= 1e-12 * w.max()
            inside[np.flatnonzero(~inside)[near]] = True
        return inside

    def with_control_points(self, points: np.ndarray) -> "TrimmedNurbsSurface":
        """Same knots, weights and loops with new (nu * nv, 3) or (nu, nv, 3) control points."""
        base = super().with_control_points(points)
        return TrimmedNurbsSurface(base.degrees, base.knots, base.grid, base.weights, self.name, self._loops,
                                   _checked=True)

    def describe(self) -> dict:
        d = super().describe()
        d["trimmed"] = True
        d["loops"] = [int(L.shape[0] - 1) for L in self._loops]
        return d

    def __repr__(self) -> str:
        nu, nv = self.shape
        return (f"TrimmedNurbsSurface(name={self.name!r}, degrees={self.degrees}, control_points=({nu}, {nv}), "
                f"loops={len(self._loops)})")

    def split(self, nu: int, nv: int) -> list:
        """The surface cut into ``nu x nv`` pieces (knot insertion), each trimmed by the region clipped
        to its parameter box; pieces outside the region are left out, pieces wholly inside are untrimmed.
        A piece whose clipped region falls apart gets one part per component (``<name>[i,j]#c``)."""
        import shapely

        pieces = self.untrimmed().split(nu, nv)
        if len(pieces) == 1:
            return [self]
        poly = self._polygon()
        out = []
        for piece in pieces:
            (a0, a1), (b0, b1) = piece.domain
            n = 16  # box edges densified so that the cut follows the surface between loop crossings
            t = np.linspace(0.0, 1.0, n + 1)[:-1]
            box = np.concatenate([np.stack([a0 + t * (a1 - a0), np.full(n, b0)], 1),
                                  np.stack([np.full(n, a1), b0 + t * (b1 - b0)], 1),
                                  np.stack([a1 - t * (a1 - a0), np.full(n, b1)], 1),
                                  np.stack([np.full(n, a0), b1 - t * (b1 - b0)], 1)])
            cell = shapely.Polygon(box)
            if poly.contains(cell):
                out.append(piece)
                continue
            clipped = shapely.intersection(poly, cell)
            comps = [g for g in getattr(clipped, "geoms", [clipped]) if g.geom_type == "Polygon" and g.area > 0]
            for c, g in enumerate(comps):
                loops = [np.asarray(g.exterior.coords)] + [np.asarray(r.coords) for r in g.interiors]
                name = piece.name if len(comps) == 1 else f"{piece.name}#{c}"
                out.append(TrimmedNurbsSurface(piece.degrees, piece.knots, piece.grid, piece.weights, name, loops))
        return out

    # ----------------------------------------------------------- sampling
    def _cells(self):
        """Per knot-span cell ((a0, a1), (b0, b1)): 'in', 'out' or the clipped shapely geometry."""
        import shapely

        su, sv = self.spans()
        poly = self._polygon()
        A0, B0 = np.meshgrid(su[:, 0], sv[:, 0], indexing="ij")
        A1, B1 = np.meshgrid(su[:, 1], sv[:, 1], indexing="ij")
        boxes = shapely.box(A0.ravel(), B0.ravel(), A1.ravel(), B1.ravel())
        inside = shapely.contains(poly, boxes)
        touch = shapely.intersects(poly, boxes)
        return su, sv, inside.reshape(A0.shape), touch.reshape(A0.shape), boxes.reshape(A0.shape)

    def sample(self, rule: str = "gauss_legendre", extra: int = 1) -> Samples:
        """Samples of the trimmed surface: the tensor rule on whole cells, collapsed Gauss on the
        triangles of clipped cells (``max(degree) + 1 + extra`` points per direction, Gauss-Legendre
        whatever ``rule``); area weights [length^2] sum to the trimmed area."""
        import shapely

        from .rules import rule_nodes

        su, sv, inside, touch, boxes = self._cells()
        (pu, pv) = self.degrees
        nu_, nv_ = pu + 1 + int(extra), pv + 1 + int(extra)
        us, vs, ws = [], [], []
        # whole cells: tensor rule
        ru = [rule_nodes(rule, nu_, a, b) for a, b in su]
        rv = [rule_nodes(rule, nv_, a, b) for a, b in sv]
        for i, j in np.argwhere(inside):
            U, V = np.meshgrid(ru[i][0], rv[j][0], indexing="ij")
            us.append(U.ravel())
            vs.append(V.ravel())
            ws.append(np.outer(ru[i][1], rv[j][1]).ravel())
        # clipped cells: triangles of the clipped region
        ref, rw = _duffy(max(nu_, nv_))
        poly = self._polygon()
        for i, j in np.argwhere(touch & ~inside):
            clipped = shapely.intersection(poly, boxes[i, j])
            tris = shapely.constrained_delaunay_triangles(clipped)
            for g in getattr(tris, "geoms", []):
                c = np.asarray(g.exterior.coords)[:3]  # (3, 2)
                e1, e2 = c[1] - c[0], c[2] - c[1]
                jac = abs(e1[0] * (c[2] - c[0])[1] - e1[1] * (c[2] - c[0])[0])  # twice the triangle's area
                if jac <= 0:
                    continue
                pts = c[0] + ref[:, :1] * e1 + (ref[:, :1] * ref[:, 1:]) * e2
                us.append(pts[:, 0])
                vs.append(pts[:, 1])
                ws.append(rw * jac)
        if not us:
            raise GeometryError("the trimmed region covers no knot span", part=self.name or "<unnamed>")
        u, v, wq = np.concatenate(us), np.concatenate(vs), np.concatenate(ws)
        S, Su, Sv = self.derivatives(u, v, order=1)
        weights = np.linalg.norm(np.cross(Su, Sv), axis=1) * wq
        return Samples(points=S, normals=self.normals(u, v), weights=weights, params=np.stack([u, v], 1),
                       basis=self.basis_matrix(u, v))

    def area(self, rtol: float = 1e-12) -> float:
        """Area of the trimmed surface [length^2] (samples with ``extra`` 2, 4, 8 until two agree to rtol)."""
        prev = None
        for extra in (2, 4, 8):
            a = float(self.sample("gauss_legendre", extra).weights.sum())
            if prev is not None and abs(a - prev) <= rtol * abs(a):
                break
            prev = a
        return a

    # ------------------------------------------------------------ tessellation
    def tessellate(self, resolution: int = 8) -> Tessellation:
        """A conforming triangulation of the trimmed region on the untrimmed ``resolution`` grid.

        Cells of the grid inside the region and farther than a sixth of a cell from every loop
        are kept whole, two triangles each (split as the untrimmed tessellation splits them). The
        rest of the region, a band along the loops bounded by the loop segments and by grid edges
        of the whole cells, gets a constrained Delaunay triangulation (:func:`_band_triangles`).
        Boundary vertices are exactly the loop points: nothing is added on a loop, so faces that
        sample a shared edge at the same points meet without gaps. Vertices are the loop points
        and the grid points used, each once; triangles are counter-clockwise about ``x_u x x_v``.
        """
        import shapely
        from scipy.spatial import cKDTree

        label = self.name or "<unnamed>"
        tu, tv = self._grid_params(resolution)
        du = np.diff(tu).min() if tu.size > 1 else 1.0
        dv = np.diff(tv).min() if tv.size > 1 else 1.0
        # geometry in cell units so that anisotropic cells are treated alike
        scale = np.array([1.0 / du, 1.0 / dv])
        su_, sv_ = tu * scale[0], tv * scale[1]
        loops_s = [L * scale for L in self._loops]
        poly_s = shapely.Polygon(loops_s[0], loops_s[1:])
        shapely.prepare(poly_s)
        nu_, nv_ = tu.size, tv.size
        A0, B0 = np.meshgrid(su_[:-1], sv_[:-1], indexing="ij")
        A1, B1 = np.meshgrid(su_[1:], sv_[1:], indexing="ij")
        boxes = shapely.box(A0, B0, A1, B1)  # (nu_ - 1, nv_ - 1)
        whole = shapely.contains_properly(poly_s, boxes)
        # a sixth of a cell: a band triangle against a whole cell keeps a height of at least that. On the
        # trimmed test models 1/6, 1/8 and 1/12 gave the same meshes, with fewer angles under 5 degrees
        # than 1/4, 1/3 or 1/2 (28 % against 37 % on the plate with a hole read from a B-rep)
        whole[whole] = shapely.distance(poly_s.boundary, boxes[whole]) > 1.0 / 6.0
        whole = _without_pinches(whole)
        # whole cells: two triangles on the grid's vertex numbering i * nv_ + j
        i, j = np.nonzero(whole)
        a = i * nv_ + j
        b, c, d = a + nv_, a + nv_ + 1, a + 1
        cell_tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        # the band: the region less the whole cells (their union keeps every grid vertex on its outline).
        # Clipping each boundary cell to the region instead would add points where grid lines cross the
        # loops, which the neighbouring face does not have: gaps between faces.
        band = poly_s if not whole.any() else shapely.difference(poly_s, shapely.coverage_union_all(boxes[whole]))
        corners = _band_triangles(band, label)  # (m, 3, 2), cell units
        # vertex numbering: loop points first (exact values), then the grid's; a band corner is the
        # loop or grid point it was computed from (merged by position, so shared points are one vertex)
        U, V = np.meshgrid(tu, tv, indexing="ij")
        grid = np.stack([U.ravel(), V.ravel()], 1)
        loop_pts = np.concatenate([L[:-1] for L in self._loops])
        known = np.concatenate([loop_pts, grid])
        dist, idx = cKDTree(known * scale).query(corners.reshape(-1, 2))
        if corners.size and dist.max() > 1e-7:
            k = int(np.argmax(dist))
            raise GeometryError(
                "the trimmed region could not be triangulated on its loop and grid points (the triangulation "
                f"made a new point at (u, v) = {(corners.reshape(-1, 2)[k] / scale).tolist()}); check the "
                "trimming loops", part=label)
        tris = np.concatenate([idx.reshape(-1, 3), cell_tris + loop_pts.shape[0]]).astype(np.int64)
        # the same point may stand twice in `known` (a loop point on the grid, a hole touching the outer
        # loop): one index per distinct position
        _, first, inverse = np.unique(known, axis=0, return_index=True, return_inverse=True)
        tris = first[inverse.reshape(-1)][tris]
        used, tris = np.unique(tris, return_inverse=True)
        tris = tris.reshape(-1, 3)
        uv = known[used]
        # counter-clockwise in (u, v)
        p = uv[tris]
        cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
        tris[cross < 0] = tris[cross < 0][:, [0, 2, 1]]
        basis = self.basis_matrix(uv[:, 0], uv[:, 1])
        verts = basis @ self.control_points
        e1 = verts[tris[:, 1]] - verts[tris[:, 0]]
        e2 = verts[tris[:, 2]] - verts[tris[:, 0]]
        area = np.linalg.norm(np.cross(e1, e2), axis=1)
        keep = area > 1e-10 * area.max() if area.size else area > 0
        return Tessellation(vertices=verts, triangles=tris[keep], params=uv, basis=sp.csr_matrix(basis))

    # ------------------------------------------------------------ closest points
    def closest_points(self, X: np.ndarray, seeds: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Closest points ``Y`` (k, 3) of the trimmed surface and their parameters (k, 2).

        The untrimmed closest point where its parameters lie in the region; elsewhere the closest
        point on the boundary polyline (loop points mapped onto the surface, straight between them)
        whose parameters are interpolated along the loop segment and evaluated on the surface.
        """
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        Y, P = super().closest_points(X, seeds)
        out = np.flatnonzero(~self.contains(P))
        if out.size:
            if self._boundary3d is None:
                pa = np.concatenate([L[:-1] for L in self._loops])
                pb = np.concatenate([L[1:] for L in self._loops])
                self._boundary3d = (pa, pb, self.evaluate(pa[:, 0], pa[:, 1]), self.evaluate(pb[:, 0], pb[:, 1]))
            pa, pb, A, B = self._boundary3d
            AB = B - A
            L2 = np.maximum(np.einsum("ij,ij->i", AB, AB), 1e-300)
            for chunk in np.array_split(out, max(1, out.size * A.shape[0] // 2_000_000 + 1)):
                x = X[chunk]
                t = np.clip(np.einsum("kij,ij->ki", x[:, None, :] - A[None], AB) / L2, 0.0, 1.0)  # (c, s)
                d = np.linalg.norm(A[None] + t[..., None] * AB[None] - x[:, None, :], axis=2)
                s = np.argmin(d, axis=1)
                ts = t[np.arange(chunk.size), s]
                P[chunk] = pa[s] + ts[:, None] * (pb[s] - pa[s])
            Y[out] = self.evaluate(P[out, 0], P[out, 1])
        return Y, P

    def on_boundary(self, params: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """(k,) True where (k, 2) parameters lie on a trimming loop (within ``tol`` of the domain width)."""
        import shapely

        p = np.asarray(params, dtype=float).reshape(-1, 2)
        w = max(b - a for a, b in self.domain)
        return shapely.distance(self._polygon().boundary, shapely.points(p)) <= tol * w


def _without_pinches(whole: np.ndarray) -> np.ndarray:
    """(nu, nv) cell mask less the cells that meet another kept cell only at a corner.

    Two kept cells diagonal to each other with both other cells of their 2 x 2 block in the band
    would pinch the band to a point; one of the two joins the band instead (repeated until none
    is left), so that every band polygon has simple, non-touching rings.
    """
    w = whole.copy()
    while True:
        a, b, c, d = w[:-1, :-1], w[1:, :-1], w[:-1, 1:], w[1:, 1:]
        ad = a & d & ~b & ~c  # (i, j) and (i + 1, j + 1) kept
        bc = b & c & ~a & ~d  # (i + 1, j) and (i, j + 1) kept
        if not (ad.any() or bc.any()):
            return w
        w[:-1, :-1][ad] = False
        w[1:, :-1][bc] = False


def _band_triangles(band, label: str) -> np.ndarray:
    """(m, 3, 2) corners of a constrained Delaunay triangulation of a (multi)polygon with holes,
    using its ring vertices only (no point added).

    GEOS's constrained Delaunay triangulator through shapely (BSD; GEOS is LGPL, linked
    dynamically): already a dependency, it triangulates polygons with holes without new points,
    which keeps loop points the only boundary vertices.
    """
    import shapely

    if band.is_empty:
        return np.zeros((0, 3, 2))
    try:
        tris = shapely.constrained_delaunay_triangles(band)
    except shapely.errors.GEOSException as e:
        raise GeometryError(f"the trimmed region could not be triangulated ({e}); check the trimming loops",
                            part=label) from None
    polys = shapely.get_parts(tris)
    if polys.size == 0:
        return np.zeros((0, 3, 2))
    coords = shapely.get_coordinates(polys)
    if coords.shape[0] != 4 * polys.size:
        raise GeometryError("the trimmed region's triangulation returned a polygon that is not a triangle",
                            part=label)
    return coords.reshape(-1, 4, 2)[:, :3]


def unwrap_loop(surface: NurbsSurface, uv: np.ndarray) -> np.ndarray:
    """(n, 2) parameters of a loop projected onto ``surface``, made continuous in its closed directions.

    A point on a seam projects to either end of the domain; unwrapping by continuity (steps under
    half the period) puts a seam crossed twice at both ends, and the whole loop is then shifted by
    the whole number of periods that leaves the least of it outside the domain.
    """
    uv = np.array(uv, dtype=float)
    dom = np.array(surface.domain)
    period = dom[:, 1] - dom[:, 0]
    for a, closed in enumerate(surface.closed()):
        if closed:
            uv[:, a] = np.unwrap(uv[:, a], period=period[a])
            shifts = np.arange(-2, 3) * period[a]
            outside = [np.sum(np.maximum(dom[a, 0] - (uv[:, a] + k), 0) + np.maximum(uv[:, a] + k - dom[a, 1], 0))
                       for k in shifts]
            uv[:, a] += shifts[int(np.argmin(outside))]
    return uv


def warn_trims(parts, warnings_out: list[str] | None = None) -> None:
    """Append every trimmed part's ``trim_warnings`` to ``warnings_out`` (or emit them as warnings)."""
    for p in parts:
        for msg in getattr(p, "trim_warnings", []):
            if warnings_out is None:
                _warnings.warn(msg, stacklevel=2)
            else:
                warnings_out.append(msg)
