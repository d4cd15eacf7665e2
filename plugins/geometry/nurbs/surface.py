"""A rational B-spline (NURBS) surface as a boundary primitive.

Tensor-product surface of degrees ``(pu, pv)`` on clamped knot vectors with an
``(nu, nv)`` grid of control points ``P_ij`` and positive weights ``w_ij``::

    S(u, v) = sum_ij N_i(u) N_j(v) w_ij P_ij / sum_ij N_i(u) N_j(v) w_ij

Control points are flattened row-major: grid index ``(i, j)`` is DOF point
``i * nv + j``. Lengths are in model units; parameters are those of the knots.
"""
from __future__ import annotations

from math import comb

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from smem_core.errors import GeometryError
from smem_core.geometry import Part, Samples, Tessellation

from .basis import basis_derivatives, distinct_spans, find_spans
from .newton_kernel import DONE, MAX_DEGREE, evaluate_kernel, newton_closest_kernel
from .rules import rule_nodes

#: |x_u x x_v| below this fraction of max(|x_u|, |x_v|)^2 counts as a degenerate point
_DEGENERATE = 1e-10
#: closest-point batches of at least this many points run the Newton iterations in a compiled kernel (its
#: first use in a process costs about 0.7 s loading it from taichi's cache, 3 s compiling it: numpy takes
#: about 6 us per point, so smaller batches stay there)
KERNEL_MIN_POINTS = 8192


class NurbsSurface(Part):
    """One rational tensor-product B-spline surface (any degree >= 1, clamped knots)."""

    family = "nurbs"

    def __init__(
        self,
        degrees: tuple[int, int],
        knots: tuple[np.ndarray, np.ndarray],
        control_points: np.ndarray,  # (nu, nv, 3)
        weights: np.ndarray | None = None,  # (nu, nv), None = all ones
        name: str = "",
    ):
        self.name = str(name)
        label = self.name or "<unnamed>"

        def fail(msg: str) -> GeometryError:
            return GeometryError(msg, part=label)

        try:
            degs = tuple(int(d) for d in degrees)
        except (TypeError, ValueError):
            raise fail(f"degrees must be two integers >= 1, got {degrees!r}") from None
        if len(degs) != 2 or min(degs) < 1 or any(d != float(e) for d, e in zip(degs, degrees)):
            raise fail(f"degrees must be two integers >= 1, got {degrees!r}")

        grid = np.array(control_points, dtype=float)
        if grid.ndim != 3 or grid.shape[2] != 3 or min(grid.shape[:2]) < 1:
            raise fail(f"control points must have shape (nu, nv, 3), got {grid.shape}")
        if not np.all(np.isfinite(grid)):
            bad = np.argwhere(~np.isfinite(grid).all(axis=2))[0]
            raise fail(f"control point {tuple(int(b) for b in bad)} is not finite (NaN or inf); all must be finite")
        if weights is None:
            w = np.ones(grid.shape[:2])
        else:
            w = np.array(weights, dtype=float)
            if w.shape != grid.shape[:2]:
                raise fail(f"weights must have shape {grid.shape[:2]} (one per control point), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            bad = np.argwhere(~(np.isfinite(w) & (w > 0)))[0]
            raise fail(f"weight {tuple(int(b) for b in bad)} = {float(w[tuple(bad)])}; weights must be finite and > 0")

        if not isinstance(knots, (tuple, list)) or len(knots) != 2:
            raise fail("knots must be a pair (knots_u, knots_v) of 1-D arrays")
        kn = []
        for d, (axis, p, n, k) in enumerate(zip("uv", degs, grid.shape[:2], knots)):
            kn.append(_check_knots(np.array(k, dtype=float), p, n, axis, fail))

        self._degrees: tuple[int, int] = degs
        self._knots = tuple(_frozen(k) for k in kn)
        self._grid = _frozen(grid)
        self._weights = _frozen(w)
        pw = np.concatenate([grid * w[..., None], w[..., None]], axis=2)
        self._pw = _frozen(pw)
        self._closed: tuple[bool, bool] | None = None

    # ----------------------------------------------------------------- data
    @property
    def degrees(self) -> tuple[int, int]:
        """(pu, pv) polynomial degrees."""
        return self._degrees

    @property
    def knots(self) -> tuple[np.ndarray, np.ndarray]:
        """(knots_u (nu + pu + 1,), knots_v (nv + pv + 1,)), read-only."""
        return self._knots

    @property
    def grid(self) -> np.ndarray:
        """(nu, nv, 3) control net, read-only."""
        return self._grid

    @property
    def weights(self) -> np.ndarray:
        """(nu, nv) positive weights, read-only."""
        return self._weights

    @property
    def shape(self) -> tuple[int, int]:
        """(nu, nv) control points per direction."""
        return self._grid.shape[0], self._grid.shape[1]

    @property
    def control_points(self) -> np.ndarray:
        """(nu * nv, 3) control points, row-major (index ``i * nv + j``)."""
        return self._grid.reshape(-1, 3)

    @property
    def domain(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((u0, u1), (v0, v1)) parameter domain."""
        out = []
        for k, p in zip(self._knots, self._degrees):
            out.append((float(k[p]), float(k[-p - 1])))
        return out[0], out[1]

    def spans(self) -> tuple[np.ndarray, np.ndarray]:
        """((su, 2), (sv, 2)) the distinct non-empty knot intervals per direction."""
        return distinct_spans(self._knots[0]), distinct_spans(self._knots[1])

    def with_control_points(self, points: np.ndarray) -> "NurbsSurface":
        """Same knots and weights with new (nu * nv, 3) or (nu, nv, 3) control points."""
        pts = np.asarray(points, dtype=float)
        nu, nv = self.shape
        if pts.size != nu * nv * 3:
            raise GeometryError(
                f"expected {nu * nv} control points ((nu*nv, 3) or ({nu}, {nv}, 3)), got shape {pts.shape}",
                part=self.name or "<unnamed>",
            )
        return NurbsSurface(self._degrees, self._knots, pts.reshape(nu, nv, 3), self._weights, self.name)

    def split(self, nu: int, nv: int) -> list["NurbsSurface"]:
        """The surface cut into ``nu x nv`` exact pieces of equal parameter length (knot insertion),
        named ``<name>[i,j]``, row-major in (i, j) (:mod:`.refine`)."""
        from .refine import split_part

        return split_part(self, int(nu), int(nv))

    def iso_lengths(self) -> tuple[float, float]:
        """(longest u iso-curve, longest v iso-curve) [model length] (:func:`.refine.iso_lengths`)."""
        from .refine import iso_lengths

        return iso_lengths(self)

    def describe(self) -> dict:
        """JSON-ready summary of the surface."""
        su, sv = self.spans()
        nu, nv = self.shape
        return {
            "family": self.family,
            "name": self.name,
            "degrees": list(self._degrees),
            "control_points": [nu, nv],
            "n_control_points": nu * nv,
            "rational": bool(np.ptp(self._weights) > 0),
            "spans": [int(su.shape[0]), int(sv.shape[0])],
            "domain": [list(d) for d in self.domain],
        }

    def __repr__(self) -> str:
        nu, nv = self.shape
        return f"NurbsSurface(name={self.name!r}, degrees={self._degrees}, control_points=({nu}, {nv}))"

    # ----------------------------------------------------------- evaluation
    def _local(self, u: np.ndarray, v: np.ndarray, nd: int):
        """Basis derivatives (m, nd+1, p+1) per direction and the (m, pu+1, pv+1) local indices."""
        (pu, pv), (ku, kv), (nu, nv) = self._degrees, self._knots, self.shape
        su = find_spans(ku, pu, nu, u)
        sv = find_spans(kv, pv, nv, v)
        Nu = basis_derivatives(ku, pu, su, u, nd)
        Nv = basis_derivatives(kv, pv, sv, v, nd)
        iu = su[:, None] - pu + np.arange(pu + 1)
        iv = sv[:, None] - pv + np.arange(pv + 1)
        return Nu, Nv, iu, iv

    def _homogeneous_derivatives(self, Nu: np.ndarray, Nv: np.ndarray, iu: np.ndarray, iv: np.ndarray,
                                 order: int) -> dict:
        """{(k, l): (m, 4) d^(k+l) Sw / du^k dv^l} of the homogeneous surface ``Sw = sum N_a N_b Pw_ab``.

        Nu, Nv (m, order+1, p+1) and iu, iv (m, p+1) from :meth:`_local`. The sums run over v first, then
        over u, one local control point at a time (gathered as (m, 4) rows of the flattened net): the
        same products in the same order as the tensor contraction, without the (m, pu+1, pv+1, 4) copy.
        """
        nv = self._pw.shape[1]
        flat = self._pw.reshape(-1, 4)
        base = iu[:, 0] * nv + iv[:, 0]  # (m,) flat index of each point's first local control point
        pu1, pv1 = iu.shape[1], iv.shape[1]
        # T[l][a] = sum_b Nv[:, l, b] Pw[iu_a, iv_b]: (m, 4)
        T: list[list] = [[None] * pu1 for _ in range(order + 1)]
        for a in range(pu1):
            for b in range(pv1):
                P = flat[base + (a * nv + b)]
                for l in range(order + 1):
                    term = Nv[:, l, b, None] * P
                    if b == 0:
                        T[l][a] = term
                    else:
                        T[l][a] += term
        A = {}
        for l in range(order + 1):
            for k in range(order + 1 - l):
                acc = Nu[:, k, 0, None] * T[l][0]
                for a in range(1, pu1):
                    acc += Nu[:, k, a, None] * T[l][a]
                A[k, l] = acc
        return A

    def _params(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        u, v = np.broadcast_arrays(np.asarray(u, dtype=float), np.asarray(v, dtype=float))
        return u.reshape(-1), v.reshape(-1)

    def _all_derivatives(self, u: np.ndarray, v: np.ndarray, order: int) -> dict:
        """{(k, l): (m, 3) d^(k+l) S / du^k dv^l} for k + l <= order (P&T A4.4)."""
        A = self._homogeneous_derivatives(*self._local(u, v, order), order)
        w = {kl: a[:, 3] for kl, a in A.items()}
        S: dict = {}
        for k in range(order + 1):
            for l in range(order + 1 - k):
                val = A[k, l][:, :3].copy()
                for j in range(1, l + 1):
                    val -= comb(l, j) * w[0, j][:, None] * S[k, l - j]
                for i in range(1, k + 1):
                    val -= comb(k, i) * w[i, 0][:, None] * S[k - i, l]
                    for j in range(1, l + 1):
                        val -= comb(k, i) * comb(l, j) * w[i, j][:, None] * S[k - i, l - j]
                S[k, l] = val / w[0, 0][:, None]
        return S

    def evaluate(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(m, 3) surface points at parameters ``u, v`` (broadcast, flattened)."""
        u, v = self._params(u, v)
        h = self._homogeneous_derivatives(*self._local(u, v, 0), 0)[0, 0]
        return h[:, :3] / h[:, 3:]

    def derivatives(self, u: np.ndarray, v: np.ndarray, order: int = 1) -> tuple[np.ndarray, ...]:
        """Rational surface derivatives, each (m, 3).

        order 1: ``(S, S_u, S_v)``; order 2: ``(S, S_u, S_v, S_uu, S_uv, S_vv)``.
        """
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {order}")
        u, v = self._params(u, v)
        S = self._all_derivatives(u, v, order)
        out = (S[0, 0], S[1, 0], S[0, 1])
        if order == 2:
            out += (S[2, 0], S[1, 1], S[0, 2])
        return out

    def normals(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(m, 3) unit normals ``x_u x x_v / |x_u x x_v|``.

        Where the surface is degenerate (``|x_u x x_v|`` below 1e-10 of
        ``max(|x_u|, |x_v|)^2``, e.g. at a sphere's pole) the normal is the limit
        from inside the domain: with ``d`` the direction from ``(u, v)`` to the
        centre of the domain, the first-order term
        ``(S_uu d_u + S_uv d_v) x S_v + S_u x (S_uv d_u + S_vv d_v)`` of the Taylor
        expansion of ``x_u x x_v``; where that vanishes too (both tangents zero),
        the normal at the parameter moved 1e-3 of the way towards the centre.
        """
        u, v = self._params(u, v)
        _, Su, Sv = self.derivatives(u, v, order=1)
        n = np.cross(Su, Sv)
        bad = _degenerate(n, Su, Sv)
        if np.any(bad):
            (u0, u1), (v0, v1) = self.domain
            ub, vb = u[bad], v[bad]
            du, dv = 0.5 * (u0 + u1) - ub, 0.5 * (v0 + v1) - vb
            _, Sub, Svb, Suu, Suv, Svv = self.derivatives(ub, vb, order=2)
            first = np.cross(Suu * du[:, None] + Suv * dv[:, None], Svb) + np.cross(
                Sub, Suv * du[:, None] + Svv * dv[:, None]
            )
            scale = np.maximum(np.linalg.norm(Suu, axis=1), np.linalg.norm(Svv, axis=1))
            scale = np.maximum(scale, np.linalg.norm(Suv, axis=1)) * np.hypot(du, dv)
            tangent = np.maximum(np.linalg.norm(Sub, axis=1), np.linalg.norm(Svb, axis=1))
            still = np.linalg.norm(first, axis=1) <= _DEGENERATE * scale * np.maximum(tangent, scale)
            if np.any(still):
                t = 1e-3
                _, a, b = self.derivatives(ub[still] + t * du[still], vb[still] + t * dv[still], order=1)
                first[still] = np.cross(a, b)
            n[bad] = first
        length = np.linalg.norm(n, axis=1)
        return n / np.where(length > 0, length, 1.0)[:, None]

    def basis_matrix(self, u: np.ndarray, v: np.ndarray, du: int = 0, dv: int = 0) -> sp.csr_matrix:
        """(m, nu * nv) sparse rational basis: ``evaluate(u, v) == B @ control_points``.

        With ``du=1`` or ``dv=1`` (not both): the first derivative of the basis, so
        ``S_u == B @ control_points`` (rows then sum to zero).
        """
        if (du, dv) not in ((0, 0), (1, 0), (0, 1)):
            raise ValueError(f"basis_matrix supports (du, dv) in (0,0), (1,0), (0,1); got ({du}, {dv})")
        u, v = self._params(u, v)
        m = u.shape[0]
        nu, nv = self.shape
        Nu, Nv, iu, iv = self._local(u, v, 1)
        wl = self._weights[iu[:, :, None], iv[:, None, :]]  # (m, pu+1, pv+1)
        num = Nu[:, 0, :, None] * Nv[:, 0, None, :] * wl
        W = num.sum(axis=(1, 2))
        vals = num / W[:, None, None]
        if du or dv:
            dnum = (Nu[:, 1, :, None] * Nv[:, 0, None, :] if du else Nu[:, 0, :, None] * Nv[:, 1, None, :]) * wl
            dW = dnum.sum(axis=(1, 2))
            vals = (dnum - vals * dW[:, None, None]) / W[:, None, None]
        cols = (iu[:, :, None] * nv + iv[:, None, :]).reshape(m, -1)
        nb = cols.shape[1]
        indptr = np.arange(m + 1, dtype=np.int64) * nb
        return sp.csr_matrix((vals.reshape(-1), cols.reshape(-1), indptr), shape=(m, nu * nv))

    # ----------------------------------------------------------- sampling
    def _rule_params(self, rule: str, extra: int) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """Per direction: (params, weights) of the rule on every non-empty knot span."""
        out = []
        for p, spans in zip(self._degrees, self.spans()):
            n = p + 1 + int(extra)
            nodes = [rule_nodes(rule, n, a, b) for a, b in spans]
            out.append((np.concatenate([x for x, _ in nodes]), np.concatenate([w for _, w in nodes])))
        return tuple(out)

    def sample(self, rule: str = "gauss_legendre", extra: int = 1) -> Samples:
        """Tensor-product samples, ``degree + 1 + extra`` per knot span and direction.

        Area weights ``|x_u x x_v| w_u w_v`` [length^2] sum to the surface area.
        Gauss-Lobatto samples on shared span ends appear once per span.
        """
        (tu, wu), (tv, wv) = self._rule_params(rule, extra)
        U, V = np.meshgrid(tu, tv, indexing="ij")
        u, v = U.reshape(-1), V.reshape(-1)
        S, Su, Sv = self.derivatives(u, v, order=1)
        jac = np.linalg.norm(np.cross(Su, Sv), axis=1)
        weights = jac * np.outer(wu, wv).reshape(-1)
        return Samples(
            points=S,
            normals=self.normals(u, v),
            weights=weights,
            params=np.stack([u, v], axis=1),
            basis=self.basis_matrix(u, v),
        )

    def area(self, rtol: float = 1e-12) -> float:
        """Surface area [length^2]: Gauss-Legendre with ``extra`` = 2, 4, ..., 64 per span
        until two successive values agree to ``rtol`` (the last value otherwise)."""
        prev = None
        for extra in (2, 4, 8, 16, 32, 64):
            (tu, wu), (tv, wv) = self._rule_params("gauss_legendre", extra)
            U, V = np.meshgrid(tu, tv, indexing="ij")
            _, Su, Sv = self.derivatives(U.reshape(-1), V.reshape(-1), order=1)
            a = float(np.linalg.norm(np.cross(Su, Sv), axis=1) @ np.outer(wu, wv).reshape(-1))
            if prev is not None and abs(a - prev) <= rtol * abs(a):
                break
            prev = a
        return a

    def _grid_params(self, resolution: int) -> tuple[np.ndarray, np.ndarray]:
        """Per direction: ``resolution`` equal subdivisions of every non-empty span (shared ends once)."""
        res = int(resolution)
        if res < 1:
            raise ValueError(f"resolution must be >= 1, got {resolution}")
        out = []
        for spans in self.spans():
            t = (spans[:, :1] + (spans[:, 1:] - spans[:, :1]) * (np.arange(res) / res)).reshape(-1)
            out.append(np.concatenate([t, spans[-1:, 1]]))
        return out[0], out[1]

    def tessellate(self, resolution: int = 8) -> Tessellation:
        """Triangles on a parameter grid, ``resolution`` cells per span and direction.

        Triangles are counter-clockwise about ``x_u x x_v``; zero-area triangles
        (at degenerate edges such as a sphere's poles) are left out.
        """
        tu, tv = self._grid_params(resolution)
        U, V = np.meshgrid(tu, tv, indexing="ij")
        u, v = U.reshape(-1), V.reshape(-1)
        basis = self.basis_matrix(u, v)
        verts = basis @ self.control_points
        nu_, nv_ = tu.shape[0], tv.shape[0]
        i, j = np.meshgrid(np.arange(nu_ - 1), np.arange(nv_ - 1), indexing="ij")
        a = (i * nv_ + j).reshape(-1)
        b, c, d = a + nv_, a + nv_ + 1, a + 1
        tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        e1 = verts[tris[:, 1]] - verts[tris[:, 0]]
        e2 = verts[tris[:, 2]] - verts[tris[:, 0]]
        area = np.linalg.norm(np.cross(e1, e2), axis=1)
        keep = area > 1e-10 * area.max() if area.size else area > 0
        return Tessellation(vertices=verts, triangles=tris[keep].astype(np.int64), params=np.stack([u, v], 1),
                            basis=basis)

    # ----------------------------------------------------- closest points
    def closed(self) -> tuple[bool, bool]:
        """(closed_u, closed_v): whether the edges ``u = u0`` and ``u = u1`` (resp. v) coincide."""
        if self._closed is None:
            (u0, u1), (v0, v1) = self.domain
            t = np.linspace(0.0, 1.0, 9)
            L = float(np.linalg.norm(np.ptp(self.control_points, axis=0))) or 1.0
            cu = np.abs(self.evaluate(u0, v0 + t * (v1 - v0)) - self.evaluate(u1, v0 + t * (v1 - v0))).max()
            cv = np.abs(self.evaluate(u0 + t * (u1 - u0), v0) - self.evaluate(u0 + t * (u1 - u0), v1)).max()
            self._closed = (bool(cu <= 1e-10 * L), bool(cv <= 1e-10 * L))
        return self._closed

    def closest_points(self, X: np.ndarray, seeds: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Closest points ``Y`` (k, 3) and their parameters (k, 2) for query points ``X`` (k, 3).

        Safeguarded Newton on ``|S(u, v) - X|^2`` (Gauss-Newton where the Hessian
        is not positive definite), with bounds handled by an active set and
        clamping, closed directions wrapped around, and backtracking. Seeds:
        ``seeds`` (k, 2) or the nearest point of a grid of 8 cells per span.
        """
        X = np.asarray(X, dtype=float).reshape(-1, 3)
        if seeds is None:
            tu, tv = self._grid_params(8)
            U, V = np.meshgrid(tu, tv, indexing="ij")
            gp = np.stack([U.reshape(-1), V.reshape(-1)], 1)
            _, nearest = cKDTree(self.evaluate(gp[:, 0], gp[:, 1])).query(X)
            x = gp[nearest]
        else:
            x = np.array(seeds, dtype=float).reshape(-1, 2)
            if x.shape[0] != X.shape[0]:
                raise ValueError(f"seeds must have shape ({X.shape[0]}, 2), got {np.shape(seeds)}")
        x = newton_closest(self, X, x)
        if X.shape[0] >= KERNEL_MIN_POINTS and max(self.degrees) <= MAX_DEGREE:
            return evaluate_kernel(self._pw, self.knots, self.degrees, x), x
        return self.evaluate(x[:, 0], x[:, 1]), x


# ---------------------------------------------------------------- helpers
def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _show(k: np.ndarray, limit: int = 12) -> str:
    """Knot values for a message, shortened in the middle when long."""
    vals = [f"{x:g}" for x in k]
    if len(vals) > limit:
        vals = vals[: limit // 2] + ["..."] + vals[-limit // 2:]
    return "[" + ", ".join(vals) + "]"


def _check_knots(k: np.ndarray, p: int, n: int, axis: str, fail) -> np.ndarray:
    """Validate one clamped knot vector for ``n`` control points of degree ``p``."""
    if k.ndim != 1:
        raise fail(f"knots_{axis} must be a 1-D array, got shape {k.shape}")
    if n < p + 1:
        raise fail(f"degree {p} in {axis} needs at least {p + 1} control points in {axis}, got {n}")
    if k.shape[0] != n + p + 1:
        raise fail(
            f"knots_{axis} must have n + degree + 1 = {n} + {p} + 1 = {n + p + 1} values, got {k.shape[0]}"
        )
    if not np.all(np.isfinite(k)):
        raise fail(f"knots_{axis} must be finite, got {_show(k)}")
    if np.any(np.diff(k) < 0):
        i = int(np.argmax(np.diff(k) < 0))
        raise fail(f"knots_{axis} must be non-decreasing; knot {i + 1} = {k[i + 1]} < knot {i} = {k[i]}")
    if np.ptp(k[: p + 1]) != 0 or np.ptp(k[-p - 1:]) != 0:
        raise fail(
            f"knots_{axis} must be clamped: the first and the last {p + 1} (degree + 1) knots equal, got {_show(k)}"
        )
    if not k[p] < k[-p - 1]:
        raise fail(f"knots_{axis} span an empty domain [{k[p]}, {k[-p - 1]}]; the end knots must differ")
    _, counts = np.unique(k, return_counts=True)
    if counts.max() > p + 1:
        raise fail(
            f"knots_{axis}: a knot repeated {counts.max()} times; multiplicity must be at most degree + 1 = {p + 1}"
        )
    return k


def _degenerate(n: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) True where the cross product ``n = a x b`` is negligible against the tangents."""
    ref = np.maximum(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)) ** 2
    return np.linalg.norm(n, axis=1) <= _DEGENERATE * ref


class _ParamBox:
    """The parameter domain: clamping in open directions, wrapping in closed ones."""

    def __init__(self, surf: NurbsSurface):
        dom = np.array(surf.domain)  # (2, 2): rows u, v
        self.lo, self.hi = dom[:, 0], dom[:, 1]
        self.width = self.hi - self.lo
        self.periodic = np.array(surf.closed())

    def project(self, p: np.ndarray) -> np.ndarray:
        """(k, 2) parameters brought into the domain."""
        wrapped = self.lo + np.mod(p - self.lo, self.width)
        wrapped = np.where(p == self.hi, p, wrapped)  # keep the upper end where it is reached exactly
        return np.where(self.periodic, wrapped, np.clip(p, self.lo, self.hi))

    def diff(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(k, 2) shortest parameter difference ``a - b`` (through the seam where closed)."""
        d = a - b
        return np.where(self.periodic, d - self.width * np.round(d / self.width), d)


def _newton_direction(g, Auu, Auv, Avv, fixed) -> np.ndarray:
    """(k, 2) solution of ``A d = -g`` over the free parameters (fixed ones get 0)."""
    step = np.zeros_like(g)
    both = ~fixed.any(axis=1)
    det = Auu * Avv - Auv**2
    step[both, 0] = (-Avv * g[:, 0] + Auv * g[:, 1])[both] / det[both]
    step[both, 1] = (Auv * g[:, 0] - Auu * g[:, 1])[both] / det[both]
    only_u = fixed[:, 1] & ~fixed[:, 0]
    only_v = fixed[:, 0] & ~fixed[:, 1]
    step[only_u, 0] = -g[only_u, 0] / Auu[only_u]
    step[only_v, 1] = -g[only_v, 1] / Avv[only_v]
    return step


def newton_closest(surf: NurbsSurface, X: np.ndarray, x: np.ndarray, max_iter: int = 100) -> np.ndarray:
    """:func:`_newton_closest` with the common case in a compiled kernel (the same iterations).

    Batches of at least :data:`KERNEL_MIN_POINTS` points on a surface of degrees up to
    :data:`~smem_plugins.geometry.nurbs.newton_kernel.MAX_DEGREE` run in the kernel; the points it
    hands back (a Newton direction without decrease) go on in numpy from the iteration they
    reached. Returns (k, 2) parameters.
    """
    if X.shape[0] < KERNEL_MIN_POINTS or max(surf.degrees) > MAX_DEGREE:
        return _newton_closest(surf, X, x, max_iter)
    box = _ParamBox(surf)
    bounds = np.concatenate([box.lo, box.hi, box.periodic.astype(float)])
    x, status = newton_closest_kernel(surf._pw, surf.knots, surf.degrees, bounds, X, x, max_iter)
    for it in np.unique(status[status != DONE]):
        rows = np.flatnonzero(status == it)
        x[rows] = _newton_closest(surf, X[rows], x[rows], max_iter - int(it))
    return x


def _newton_closest(surf: NurbsSurface, X: np.ndarray, x: np.ndarray, max_iter: int = 100) -> np.ndarray:
    """Minimise ``|S(x) - X|^2`` over the parameter box from start ``x`` (k, 2); returns (k, 2)."""
    box = _ParamBox(surf)
    half = 0.5 * box.width  # longest step per parameter

    def fval(p: np.ndarray, Xs: np.ndarray) -> np.ndarray:
        r = surf.evaluate(p[:, 0], p[:, 1]) - Xs
        return np.einsum("ij,ij->i", r, r)

    def fval_derivatives(p: np.ndarray, Xs: np.ndarray) -> tuple[np.ndarray, tuple]:
        # the full step is usually accepted: its derivatives serve the next iteration (the same f bit for bit)
        D = surf.derivatives(p[:, 0], p[:, 1], order=2)
        r = D[0] - Xs
        return np.einsum("ij,ij->i", r, r), D

    def limit(d: np.ndarray) -> np.ndarray:  # scale the whole step (keeps its direction)
        return d * np.minimum(1.0, (half / np.maximum(np.abs(d), 1e-300)).min(axis=1))[:, None]

    dot = lambda a, b: np.einsum("ij,ij->i", a, b)  # noqa: E731
    x = box.project(x.copy())
    active = np.arange(X.shape[0])
    carried = np.zeros(0, dtype=np.int64)  # rows of the active set whose derivatives come from the last full step
    derivs: tuple = ()  # those derivatives, (len(carried), 3) each
    for _ in range(max_iter):
        if active.size == 0:
            break
        xa, Xa = x[active], X[active]
        S, Su, Sv, Suu, Suv, Svv = _derivatives_reusing(surf, xa, carried, derivs)
        r = S - Xa
        f = dot(r, r)
        # rounding noise of f: lets a Newton step whose decrease f cannot resolve be taken
        noise = 1e-14 * (f + np.sqrt(f) * (np.linalg.norm(S, axis=1) + np.linalg.norm(Xa, axis=1)))
        g = np.stack([dot(Su, r), dot(Sv, r)], 1)
        G = (dot(Su, Su), dot(Su, Sv), dot(Sv, Sv))  # Gauss-Newton matrix
        H = (G[0] + dot(Suu, r), G[1] + dot(Suv, r), G[2] + dot(Svv, r))  # Hessian / 2
        # bounds that the gradient pushes against are held fixed (closed directions have none)
        fixed = ~box.periodic & (((xa <= box.lo) & (g > 0)) | ((xa >= box.hi) & (g < 0)))
        # the Hessian where it is positive definite on the free parameters (a point held on a bound by the
        # gradient needs the 1 x 1 block only: Gauss-Newton there converges linearly, in up to 100 steps)
        # (not at a degenerate point, a pole, where the free parameter does not move the point: there the escape
        # below must get its chance)
        full_pd = (H[0] > 0) & (H[0] * H[2] - H[1] ** 2 > 1e-12 * (H[0] ** 2 + H[2] ** 2))
        degenerate = _degenerate(np.cross(Su, Sv), Su, Sv)
        pd = np.where(degenerate, full_pd,
                      np.where(fixed[:, 1] & ~fixed[:, 0], H[0] > 0,
                               np.where(fixed[:, 0] & ~fixed[:, 1], H[2] > 0, full_pd)))
        Auu, Auv, Avv = (np.where(pd, h, gn) for h, gn in zip(H, G))
        mu = 1e-12 * (Auu + Avv) + 1e-300
        Auu, Avv = Auu + mu, Avv + mu
        step = limit(_newton_direction(g, Auu, Auv, Avv, fixed))
        # converged: the Newton step is below what the parameters resolve
        tiny = ((np.abs(step) / box.width).max(axis=1) <= 1e-13) & ~degenerate
        x[active[tiny]] = box.project(xa[tiny] + step[tiny])
        # a pole held on a bound: the one free parameter does not move the point (its tangent vanishes), so
        # steps in it would only wander within the rounding allowance; the escape below runs at once
        nu, nv = np.linalg.norm(Su, axis=1), np.linalg.norm(Sv, axis=1)
        pole = ((fixed[:, 0] & ~fixed[:, 1] & (nv <= _DEGENERATE * nu))
                | (fixed[:, 1] & ~fixed[:, 0] & (nu <= _DEGENERATE * nv)))
        newx, ok, full, full_derivs = _backtrack(xa, Xa, step, f, noise, g, box, fval, skip=tiny | pole,
                                                 fval_first=fval_derivatives)
        # fallback: diagonally scaled steepest descent where the Newton direction gave no decrease
        bad = ~ok & ~tiny & ~pole
        if np.any(bad):
            sd = limit(np.where(fixed[bad], 0.0, -g[bad] / np.stack([Auu[bad], Avv[bad]], 1)))
            nx2, ok2, _, _ = _backtrack(xa[bad], Xa[bad], sd, f[bad], noise[bad], g[bad], box, fval)
            newx[bad] = np.where(ok2[:, None], nx2, xa[bad])
            ok[bad] = ok2
        # a degenerate point (a pole) where neither direction helps: look around it
        stuck = ~ok & ~tiny & degenerate
        if np.any(stuck):
            u_deg = nu[stuck] < nv[stuck]
            newx[stuck], ok[stuck] = _escape(surf, xa[stuck], Xa[stuck], u_deg, f[stuck] - noise[stuck])
        moved = np.abs(box.diff(newx, xa)) / box.width
        x[active[~tiny]] = newx[~tiny]
        done = tiny | ~ok | (moved.max(axis=1) <= 1e-13)
        active = active[~done]
        # the rows kept, renumbered in the new active set
        kept = ~done[full]
        carried = (np.cumsum(~done) - 1)[full[kept]]
        derivs = full_derivs if kept.all() else tuple(a[kept] for a in full_derivs)
    return x


def _derivatives_reusing(surf: NurbsSurface, x: np.ndarray, carried: np.ndarray, derivs: tuple) -> tuple:
    """``surf.derivatives(x, order=2)`` at x (k, 2), with rows ``carried`` (increasing indices) known: ``derivs``."""
    k = x.shape[0]
    if carried.size == 0:
        return surf.derivatives(x[:, 0], x[:, 1], order=2)
    if carried.size == k:  # increasing and all there: 0 ... k - 1
        return derivs
    new = np.ones(k, dtype=bool)
    new[carried] = False
    out = tuple(np.empty((k,) + a.shape[1:]) for a in derivs)
    for o, a, b in zip(out, derivs, surf.derivatives(x[new, 0], x[new, 1], order=2)):
        o[carried] = a
        o[new] = b
    return out


def _escape(surf: NurbsSurface, x: np.ndarray, X: np.ndarray, u_degenerate: np.ndarray, f: np.ndarray):
    """Leave a degenerate point (e.g. a pole, where one tangent vanishes and Newton stalls).

    Candidates: the other parameter moved towards the domain centre by
    1e-2 ... 1e-8 of the domain, times 17 values of the degenerate parameter
    across the domain; the best one is taken where it lowers ``f`` (m,).
    Returns (new x (m, 2), improved (m,)).
    """
    dom = np.array(surf.domain)
    centre = dom.mean(axis=1)
    deg_axis = np.where(u_degenerate, 0, 1)  # (m,) index of the degenerate parameter
    oth_axis = 1 - deg_axis
    m = x.shape[0]
    rows = np.arange(m)
    sweep = np.linspace(0.0, 1.0, 17)
    best_f, best_x = f.copy(), x.copy()
    for t in (1e-2, 1e-4, 1e-6, 1e-8):
        oth = x[rows, oth_axis] + t * (centre[oth_axis] - x[rows, oth_axis])
        # the candidates depend on the point only through (degenerate axis, other parameter): the many
        # points held at one pole share them, so the surface is evaluated once per distinct pair
        key, inverse = np.unique(np.stack([deg_axis, oth], 1), axis=0, return_inverse=True)
        ax = key[:, 0].astype(np.int64)
        cand = np.empty((key.shape[0], sweep.size, 2))  # (distinct, 17, 2)
        cand[np.arange(key.shape[0]), :, 1 - ax] = key[:, 1:]
        cand[np.arange(key.shape[0]), :, ax] = dom[ax, 0][:, None] + (dom[ax, 1] - dom[ax, 0])[:, None] * sweep
        pts = surf.evaluate(cand[..., 0], cand[..., 1]).reshape(key.shape[0], sweep.size, 3)
        inverse = inverse.reshape(-1)
        r = pts[inverse].reshape(-1, 3) - np.repeat(X, sweep.size, axis=0)
        fc = np.einsum("ij,ij->i", r, r).reshape(m, -1)
        k = np.argmin(fc, axis=1)
        better = fc[rows, k] < best_f
        best_f[better] = fc[rows, k][better]
        best_x[better] = cand[inverse[better], k[better]]
    return best_x, best_f < f


def _backtrack(x, X, d, f, noise, g, box: _ParamBox, fval, skip=None, max_halvings: int = 40, fval_first=None):
    """Armijo backtracking along the projected path ``box.project(x + t d)``.

    ``f`` (m,) current values, ``noise`` (m,) their rounding tolerance (granted
    to the full step only, so a converged Newton step is taken); rows in
    ``skip`` are not searched. ``fval_first(p, X) -> (f, extra)``, if given,
    evaluates the full step and returns per-row arrays ``extra`` besides.
    Returns (new x (m, 2), accepted (m,), the rows accepted at the full step
    (increasing indices), ``extra`` at those rows).
    """
    t = np.ones(x.shape[0])
    newx = x.copy()
    ok = np.zeros(x.shape[0], dtype=bool)
    full = np.zeros(0, dtype=np.int64)
    extra: tuple = ()
    search = np.abs(d).max(axis=1) > 0  # a zero direction cannot improve
    if skip is not None:
        search &= ~skip
    todo = np.flatnonzero(search)
    for i in range(max_halvings):
        # stop where the trial step no longer changes the parameters
        todo = todo[np.abs(t[todo, None] * d[todo]).max(axis=1) > 1e-16 * np.abs(x[todo]).max(axis=1)]
        if todo.size == 0:
            break
        trial = box.project(x[todo] + t[todo, None] * d[todo])
        disp = box.diff(trial, x[todo])
        if i == 0 and fval_first is not None:
            ft, first = fval_first(trial, X[todo])
        else:
            ft, first = fval(trial, X[todo]), None
        slope = np.minimum(np.einsum("ij,ij->i", g[todo], disp), 0.0)
        allow = np.where(t[todo] == 1.0, noise[todo], 0.0)
        acc = (ft <= f[todo] + allow + 1e-4 * slope) & (np.abs(disp).max(axis=1) > 0)
        newx[todo[acc]] = trial[acc]
        ok[todo[acc]] = True
        if first is not None:
            full, extra = todo[acc], tuple(a[acc] for a in first)
        todo = todo[~acc]
        t[todo] *= 0.5
    return newx, ok, full, extra
