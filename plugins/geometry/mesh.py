"""Triangle-mesh boundary primitive (family ``"mesh"``) and the meshio reader.

A :class:`TriangleMeshPart` is a piecewise-linear surface whose vertices are
its control points: a sample is a fixed barycentric combination of the three
vertices of its triangle, so ``basis`` has three entries per row.

Parameters ``params`` of a mesh part, shape (m, 2), are ``(triangle index,
code)``: for samples the code is the index of the quadrature point within
its triangle's rule; for closest points and tessellation vertices it is the
feature of the triangle the point lies on (:data:`FEATURES`).

Lengths are in model units, areas in model units squared.
"""
from __future__ import annotations

import contextlib
import io
import math
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree
from scipy.special import roots_jacobi

from smem_core.errors import GeometryError
from smem_core.geometry import Model, Part, Samples, Tessellation
from smem_core.stages import ModelFileSource

from .model_io import PATH, check_model, part_error, require_file

#: feature codes of a point on a triangle ``(a, b, c)``
FEATURES = {0: "face interior", 1: "vertex a", 2: "vertex b", 3: "vertex c", 4: "edge ab", 5: "edge bc", 6: "edge ca"}

#: rule names accepted by :meth:`TriangleMeshPart.sample` (for the NURBS interface's sake:
#: a triangle rule has no endpoint variant, both names select the same interior rules)
RULES = ("gauss_legendre", "gauss_lobatto")

_SURFACE_CELLS = ("triangle", "quad", "polygon")


# --------------------------------------------------------------------------- quadrature rules


def _strang_fix_6() -> tuple[np.ndarray, np.ndarray]:
    """Degree 3, 6 points: all permutations of one barycentric triple, weights 1/6.

    Strang & Fix, *An Analysis of the Finite Element Method* (1973), Table 4.1.
    """
    t = (0.659027622374092, 0.231933368553031, 0.109039009072877)
    perms = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
    bary = np.array([[t[i], t[j], t[k]] for i, j, k in perms])
    return bary, np.full(6, 1.0 / 6.0)


def _radon_7() -> tuple[np.ndarray, np.ndarray]:
    """Degree 5, 7 points: centroid and two orbits of three, in closed form.

    Radon (1948); Stroud, *Approximate Calculation of Multiple Integrals* (1971), formula T2:5-1.
    """
    s15 = math.sqrt(15.0)
    a1, a2 = (6.0 - s15) / 21.0, (6.0 + s15) / 21.0
    w1, w2 = (155.0 - s15) / 1200.0, (155.0 + s15) / 1200.0
    rows = [[1 / 3, 1 / 3, 1 / 3]]
    for a in (a1, a2):
        b = 1.0 - 2.0 * a
        rows += [[a, a, b], [a, b, a], [b, a, a]]
    return np.array(rows), np.array([9.0 / 40.0] + [w1] * 3 + [w2] * 3)


def _conical_product(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Degree ``2n - 1``, ``n^2`` points: the collapsed square (Duffy map) with Gauss-Jacobi
    points in the collapsed direction and Gauss-Legendre points across it.

    Stroud (1971), conical product formulas, section 2.6. Not symmetric; used above degree 5.
    Triangle ``x, y >= 0, x + y <= 1`` as ``x = s, y = (1 - s) t`` with ``dA = (1 - s) ds dt``.
    """
    xs, ws = roots_jacobi(n, 1.0, 0.0)  # weight (1 - xi) on [-1, 1]
    s, ws = 0.5 * (xs + 1.0), 0.25 * ws  # (1 - s) = (1 - xi) / 2, ds = dxi / 2
    xt, wt = np.polynomial.legendre.leggauss(n)
    t, wt = 0.5 * (xt + 1.0), 0.5 * wt
    S, T = np.meshgrid(s, t, indexing="ij")
    x, y = S.ravel(), ((1.0 - S) * T).ravel()
    w = 2.0 * np.outer(ws, wt).ravel()  # the reference triangle has area 1/2
    return np.stack([1.0 - x - y, x, y], axis=1), w


@lru_cache(maxsize=None)
def triangle_rule(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """A triangle rule exact for polynomials of total degree ``degree``.

    Returns ``(bary (q, 3), weights (q,))``: barycentric coordinates of the
    points and weights as fractions of the triangle's area (they sum to one).
    Degrees up to 3 use the 6-point Strang-Fix rule, 4-5 the 7-point Radon
    rule, higher degrees a conical product rule.
    """
    if degree < 0:
        raise ValueError(f"quadrature degree must be >= 0, got {degree}")
    if degree <= 3:
        bary, w = _strang_fix_6()
    elif degree <= 5:
        bary, w = _radon_7()
    else:
        bary, w = _conical_product(degree // 2 + 1)
    bary.setflags(write=False)
    w.setflags(write=False)
    return bary, w


def rule_degree(extra: int) -> int:
    """Polynomial degree of the triangle rule used for ``extra``.

    Matches the NURBS convention ``degree + 1 + extra`` Gauss points per
    direction of a degree-1 patch, exact to degree ``2 (2 + extra) - 1``.
    """
    if extra < 0:
        raise ValueError(f"extra must be >= 0, got {extra}")
    return 2 * extra + 3


# --------------------------------------------------------------------------- closest points


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact closest points on triangles ``(a, b, c)`` to points ``p``, all (k, 3).

    Voronoi-region classification of Ericson, *Real-Time Collision
    Detection* (2005), section 5.1.5, evaluated for all k pairs at once.
    Returns ``(y (k, 3), feature (k,) int)`` with codes of :data:`FEATURES`.
    """
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def ratio(num, den):
        return num / np.where(den == 0.0, 1.0, den)

    in_a = (d1 <= 0) & (d2 <= 0)
    in_b = (d3 >= 0) & (d4 <= d3)
    in_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    in_c = (d6 >= 0) & (d5 <= d6)
    in_ca = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    in_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    # parameters along each edge and inside (unused branches may divide by zero harmlessly)
    t_ab = ratio(d1, d1 - d3)
    t_ca = ratio(d2, d2 - d6)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    den = va + vb + vc
    v_in, w_in = ratio(vb, den), ratio(vc, den)
    conds = [in_a, in_b, in_ab, in_c, in_ca, in_bc]
    # barycentric weights (of a, b, c) in each region, in the precedence order of Ericson
    wa = np.select(conds, [1.0, 0.0, 1.0 - t_ab, 0.0, 1.0 - t_ca, 0.0], 1.0 - v_in - w_in)
    wb = np.select(conds, [0.0, 1.0, t_ab, 0.0, 0.0, 1.0 - t_bc], v_in)
    wc = np.select(conds, [0.0, 0.0, 0.0, 1.0, t_ca, t_bc], w_in)
    feature = np.select(conds, [1, 2, 4, 3, 6, 5], 0).astype(np.int64)
    y = wa[:, None] * a + wb[:, None] * b + wc[:, None] * c
    return y, feature


# --------------------------------------------------------------------------- the part


class TriangleMeshPart(Part):
    """A triangle-mesh surface whose vertices are its control points.

    vertices:  (nv, 3) rest positions [model units]
    triangles: (nt, 3) vertex indices, counter-clockwise seen from the side the normal points to
    name:      label used in messages and output

    Every vertex must be used by a triangle (otherwise its control point
    would carry no area and no mass) and every triangle must have three
    distinct vertices and a non-zero area (its normal must exist).
    """

    family = "mesh"

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, name: str = ""):
        self.name = str(name)
        label = self.name or None
        try:
            v = np.array(vertices, dtype=float)
        except (TypeError, ValueError):
            raise GeometryError("vertices must be an (nv, 3) array of numbers", part=label) from None
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
            raise GeometryError(f"vertices must have shape (nv >= 3, 3), got {v.shape}", part=label)
        bad = ~np.isfinite(v).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise GeometryError(f"vertex {k} is not finite (NaN or inf): {v[k].tolist()}", part=label)
        t = np.asarray(triangles)
        if t.ndim != 2 or t.shape[1] != 3 or t.shape[0] < 1:
            raise GeometryError(f"triangles must have shape (nt >= 1, 3), got {t.shape}", part=label)
        if not np.issubdtype(t.dtype, np.integer):
            if not (np.issubdtype(t.dtype, np.floating) and np.all(t == np.round(t))):
                raise GeometryError("triangles must hold integer vertex indices", part=label)
        t = t.astype(np.int64)
        out = (t < 0) | (t >= v.shape[0])
        if out.any():
            k = int(np.argmax(out.any(axis=1)))
            raise GeometryError(
                f"triangle {k} {t[k].tolist()} refers to a vertex outside 0..{v.shape[0] - 1}", part=label
            )
        rep = (t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 2] == t[:, 0])
        if rep.any():
            k = int(np.argmax(rep))
            raise GeometryError(
                f"triangle {k} {t[k].tolist()} repeats a vertex; a triangle needs 3 distinct vertices", part=label
            )
        used = np.zeros(v.shape[0], dtype=bool)
        used[t.ravel()] = True
        if not used.all():
            k = np.flatnonzero(~used)
            raise GeometryError(
                f"{k.size} vertices (first: {k[0]}) belong to no triangle; remove them "
                "(their control points would carry no area)",
                part=label,
            )
        v.setflags(write=False)
        t.setflags(write=False)
        self._v, self._t = v, t
        zero = ~(np.linalg.norm(self._cross(), axis=1) > 0.0)
        if zero.any():
            k = int(np.argmax(zero))
            raise GeometryError(
                f"triangle {k} {t[k].tolist()} has zero area (collinear vertices); its normal is undefined", part=label
            )

    @classmethod
    def _unchecked(cls, vertices: np.ndarray, triangles: np.ndarray, name: str) -> "TriangleMeshPart":
        """A part with moved vertices of an already validated topology (deformed shapes may be degenerate)."""
        obj = cls.__new__(cls)
        obj.name = name
        obj._v, obj._t = vertices, triangles
        return obj

    # ---- interface ----

    @property
    def vertices(self) -> np.ndarray:
        """(nv, 3) vertex positions (read-only)."""
        return self._v

    @property
    def triangles(self) -> np.ndarray:
        """(nt, 3) vertex indices (read-only)."""
        return self._t

    @property
    def control_points(self) -> np.ndarray:
        """(nv, 3) control points: the vertices."""
        return self._v

    def with_control_points(self, points: np.ndarray) -> "TriangleMeshPart":
        """Same triangles, new (nv, 3) vertices."""
        q = np.array(points, dtype=float).reshape(-1, 3)
        if q.shape != self._v.shape:
            raise ValueError(f"expected {self._v.shape[0]} control points, got {q.shape[0]}")
        q.setflags(write=False)
        return TriangleMeshPart._unchecked(q, self._t, self.name)

    def _cross(self) -> np.ndarray:
        """(nt, 3) ``(b - a) x (c - a)``: twice the area times the unit normal."""
        a, b, c = (self._v[self._t[:, i]] for i in range(3))
        return np.cross(b - a, c - a)

    def triangle_areas(self) -> np.ndarray:
        """(nt,) triangle areas [length^2]."""
        return 0.5 * np.linalg.norm(self._cross(), axis=1)

    def face_normals(self) -> np.ndarray:
        """(nt, 3) unit normals (zero for a triangle degenerated by a deformation)."""
        cr = self._cross()
        nrm = np.linalg.norm(cr, axis=1, keepdims=True)
        return cr / np.where(nrm > 0.0, nrm, 1.0)

    def area(self) -> float:
        """Total area [length^2]."""
        return float(self.triangle_areas().sum())

    def sample(self, rule: str = "gauss_legendre", extra: int = 1) -> Samples:
        """Quadrature samples: a symmetric triangle rule on every triangle.

        The rule is exact for polynomials of degree ``2 extra + 3`` over each
        triangle (:func:`rule_degree`); weights are ``area * w_rule`` and sum
        to the area. ``params[:, 0]`` is the triangle, ``params[:, 1]`` the
        rule point. m = nt * q samples, triangle-major.
        """
        if rule not in RULES:
            raise ValueError(f"unknown quadrature rule {rule!r}; valid rules: {', '.join(RULES)}")
        bary, wq = triangle_rule(rule_degree(int(extra)))
        nt, q = self._t.shape[0], wq.shape[0]
        corners = self._v[self._t]  # (nt, 3, 3)
        points = np.einsum("qc,tcx->tqx", bary, corners).reshape(-1, 3)
        normals = np.repeat(self.face_normals(), q, axis=0)
        weights = np.outer(self.triangle_areas(), wq).ravel()
        params = np.stack(np.meshgrid(np.arange(nt), np.arange(q), indexing="ij"), axis=-1).reshape(-1, 2).astype(float)
        m = nt * q
        cols = np.repeat(self._t, q, axis=0).ravel()  # (m * 3,)
        data = np.tile(bary, (nt, 1)).ravel()
        basis = sp.csr_matrix((data, cols, np.arange(0, 3 * m + 1, 3)), shape=(m, self._v.shape[0]))
        return Samples(points=points, normals=normals, weights=weights, params=params, basis=basis)

    def tessellate(self, resolution: int = 8) -> Tessellation:
        """The mesh itself (``resolution`` is ignored); basis is the identity.

        Vertex params: ``(a triangle using the vertex, corner feature code 1..3)``.
        """
        nv = self._v.shape[0]
        tri = np.repeat(np.arange(self._t.shape[0]), 3)
        corner = np.tile(np.arange(3), self._t.shape[0])
        first_t = np.zeros(nv, dtype=np.int64)
        first_c = np.zeros(nv, dtype=np.int64)
        flat = self._t.ravel()
        # reversed assignment leaves the first occurrence of each vertex
        first_t[flat[::-1]] = tri[::-1]
        first_c[flat[::-1]] = corner[::-1]
        params = np.stack([first_t, first_c + 1], axis=1).astype(float)
        return Tessellation(
            vertices=self._v.copy(), triangles=self._t.copy(), params=params, basis=sp.identity(nv, format="csr")
        )

    def closest_points(
        self, X: np.ndarray, seeds: np.ndarray | None = None, chunk: int = 4096
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact closest points on the mesh to (k, 3) points ``X``; ``seeds`` are not needed.

        Candidate triangles come from a k-d tree: a triangle can be closest only
        if its centroid lies within ``d0 + r_max`` of the query, ``d0`` the
        distance to the nearest vertex and ``r_max`` the largest distance of a
        vertex from its triangle's centroid. Returns ``(Y (k, 3), params (k, 2))``
        with params ``(triangle, feature code)`` (:data:`FEATURES`).
        """
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        k = X.shape[0]
        Y = np.empty((k, 3))
        params = np.empty((k, 2))
        if k == 0:
            return Y, params
        corners = self._v[self._t]  # (nt, 3, 3)
        centroid = corners.mean(axis=1)
        r_max = float(np.linalg.norm(corners - centroid[:, None, :], axis=2).max())
        d0, _ = cKDTree(self._v).query(X)
        ctree = cKDTree(centroid)
        for s in range(0, k, chunk):
            xs = X[s:s + chunk]
            lists = ctree.query_ball_point(xs, d0[s:s + chunk] * (1.0 + 1e-12) + r_max * (1.0 + 1e-12))
            counts = np.fromiter((len(c) for c in lists), dtype=np.int64, count=len(lists))
            cand = np.fromiter((i for c in lists for i in c), dtype=np.int64, count=int(counts.sum()))
            owner = np.repeat(np.arange(xs.shape[0]), counts)
            y, feat = closest_on_triangles(xs[owner], *(corners[cand, i] for i in range(3)))
            d2 = np.einsum("ij,ij->i", y - xs[owner], y - xs[owner])
            order = np.lexsort((d2, owner))
            first = order[np.concatenate([[0], np.cumsum(counts)[:-1]])]
            Y[s:s + chunk] = y[first]
            params[s:s + chunk, 0] = cand[first]
            params[s:s + chunk, 1] = feat[first]
        return Y, params

    def describe(self) -> dict:
        """JSON-ready summary: family, name, counts, area and bounding box."""
        return {
            "family": self.family,
            "name": self.name,
            "n_control_points": int(self._v.shape[0]),
            "n_triangles": int(self._t.shape[0]),
            "area": self.area(),
            "bounding_box": self.bounding_box().tolist(),
        }

    def __repr__(self) -> str:
        return f"TriangleMeshPart(name={self.name!r}, vertices={self._v.shape[0]}, triangles={self._t.shape[0]})"


# --------------------------------------------------------------------------- reading through meshio


def triangulate(cell_type: str, cells: np.ndarray) -> np.ndarray:
    """(nt, 3) triangles of a (nc, k) block of polygons (fan from the first corner; quads split 0-2).

    Assumes convex polygons, as the surface formats written by modellers do.
    """
    cells = np.asarray(cells, dtype=np.int64)
    k = cells.shape[1]
    if k < 3:
        raise ValueError(f"a {cell_type} cell with {k} corners is not a surface cell")
    fans = [cells[:, [0, i, i + 1]] for i in range(1, k - 1)]
    return np.stack(fans, axis=1).reshape(-1, 3)


def clean_mesh(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Merge exactly coincident vertices, drop degenerate triangles and unused vertices.

    Returns ``(vertices (nv, 3), triangles (nt, 3), counts)`` with counts of
    ``merged`` vertices and ``degenerate`` triangles removed.
    """
    used0, local = np.unique(triangles, return_inverse=True)
    uniq, inverse = np.unique(points[used0], axis=0, return_inverse=True)
    tri = inverse.reshape(-1)[local.reshape(triangles.shape)]
    merged = used0.size - uniq.shape[0]
    a, b, c = (uniq[tri[:, i]] for i in range(3))
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    repeated = (tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2]) | (tri[:, 2] == tri[:, 0])
    keep = ~repeated & (area2 > 0.0)
    tri = tri[keep]
    used = np.unique(tri)
    remap = np.full(uniq.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return uniq[used], remap[tri], {"merged": int(merged), "degenerate": int((~keep).sum())}


def read_mesh(path: str | Path, split_blocks: bool = False) -> Model:
    """Read an OBJ/STL/PLY/VTU triangle or polygon mesh through meshio.

    The whole file is one part, unless ``split_blocks`` asks for one part per
    meshio cell block. Quads and polygons are triangulated; exactly
    coincident vertices are merged; zero-area triangles and cells that are
    not surface cells (lines, tetrahedra, ...) are left out with a warning.
    """
    import meshio

    path = require_file(path)
    src = str(path)
    said = io.StringIO()
    try:
        # meshio prints its complaints and may even call sys.exit; both are caught here
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the STL binary-size probe overflows on text files
            mesh = meshio.read(path)
    except (Exception, SystemExit) as e:  # ReadError, ValueError, IndexError, struct.error, SystemExit ...
        printed = said.getvalue().strip().splitlines()
        detail = printed[-1] if isinstance(e, SystemExit) and printed else str(e)
        raise GeometryError(f"not a readable mesh file ({type(e).__name__}: {detail})", source=src) from None
    pts = np.asarray(mesh.points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise GeometryError(f"mesh points have shape {pts.shape}; expected (n, 2) or (n, 3)", source=src)
    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((pts.shape[0], 1))], axis=1)
    blocks, skipped = [], {}
    for block in mesh.cells:
        ctype = block.type
        if ctype in _SURFACE_CELLS or ctype.startswith("polygon"):
            blocks.append(triangulate(ctype, block.data))
        else:
            skipped[ctype] = skipped.get(ctype, 0) + len(block.data)
    if not blocks:
        found = ", ".join(f"{n} {t}" for t, n in skipped.items()) or "no cells"
        raise GeometryError(f"the mesh has no surface cells (triangle, quad, polygon); found {found}", source=src)
    groups = blocks if split_blocks else [np.concatenate(blocks)]
    notes = [f"{n} {t} cells are not surface cells and were left out" for t, n in skipped.items()]
    parts, merged, degenerate = [], 0, 0
    stem = path.stem
    for i, tri in enumerate(groups):
        if tri.size and (tri.min() < 0 or tri.max() >= pts.shape[0]):
            raise GeometryError(f"cells refer to points outside 0..{pts.shape[0] - 1}", source=src, part=i)
        bad = ~np.isfinite(pts[np.unique(tri)]).all(axis=1)
        if bad.any():
            raise GeometryError("mesh vertices are not finite (NaN or inf)", source=src, part=i)
        v, t, counts = clean_mesh(pts, tri)
        merged += counts["merged"]
        degenerate += counts["degenerate"]
        if t.shape[0] == 0:
            raise GeometryError("every triangle has zero area", source=src, part=i)
        name = stem if len(groups) == 1 else f"{stem}.{i}"
        try:
            parts.append(TriangleMeshPart(v, t, name=name))
        except GeometryError as e:
            raise part_error(e, src, i) from None
    if merged:
        notes.append(f"{merged} exactly coincident vertices were merged")
    if degenerate:
        notes.append(f"{degenerate} zero-area triangles were left out")
    model = Model(parts=parts, source=src, warnings=notes)
    check_model(model, src)
    return model


class MeshSource(ModelFileSource):
    """A triangle or polygon mesh file (OBJ, STL, PLY, VTU) as one triangle-mesh part."""

    type = "mesh"
    params = PATH
    suffixes = (".obj", ".stl", ".ply", ".vtu")

    def read(self, path: Path) -> Model:
        return read_mesh(path)
