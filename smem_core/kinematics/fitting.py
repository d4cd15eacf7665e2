"""Shape-matching fits: the sparse operator ``Pi`` from control points to polynomial coefficients.

docs/design.md section 8. Part ``p`` with origin ``o = o(p)`` has local
coordinates ``xi = (X - Xbar_o) / l_p`` (``l_p``: the diagonal of the part's
bounding box, so the fit is unit independent) and the polynomial
``M_p(xi) c_p + t_o`` with monomials ``M`` of degree 1..order:

* order 1: ``(xi1, xi2, xi3)``
* order 2: those and ``(xi1^2, xi2^2, xi3^2, xi1 xi2, xi2 xi3, xi1 xi3)`` (9 in all)

The translation ``t_o`` is the area-weighted centroid of the deformed samples
of every part of origin ``o``; the linear coefficients fit ``b_p - t_o`` by
weighted least squares (weights: the sample areas), the quadratic ones fit
the residual of the linear fit. The coordinates x, y, z decouple, so ``Pi``
is a scalar sparse matrix acting on each coordinate column::

    Z = Pi @ q          q (N, 3) stacked control points, Z (P * nm + O, 3)

Row ``p * nm + j`` of ``Z`` is coefficient ``j`` of part ``p`` (a length, in
model units: the monomials are dimensionless), row ``P * nm + o`` is ``t_o``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import SmemError
from ..geometry import Samples

#: number of monomials of each polynomial order
N_MONOMIALS = {1: 3, 2: 9}

#: a fit whose column-scaled, area-weighted monomial matrix has a smallest singular value below
#: this fraction of its largest is rank deficient
RANK_TOLERANCE = 1e-8

#: index pairs (a, b) of the quadratic monomials xi_a xi_b, in order
_QUADRATIC = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))


def n_monomials(order: int) -> int:
    """Monomials per part for a fit of ``order`` (1 or 2)."""
    if order not in N_MONOMIALS:
        raise SmemError(f"kinematics.order must be 1 (linear) or 2 (quadratic), got {order!r}")
    return N_MONOMIALS[order]


def monomials(xi: np.ndarray, order: int) -> np.ndarray:
    """(m, nm) monomials of the local coordinates ``xi`` (m, 3)."""
    xi = np.asarray(xi, dtype=float)
    cols = [xi[:, 0], xi[:, 1], xi[:, 2]]
    if order >= 2:
        cols += [xi[:, a] * xi[:, b] for a, b in _QUADRATIC]
    return np.stack(cols, axis=1)


def monomial_gradients(xi: np.ndarray, order: int) -> np.ndarray:
    """(m, nm, 3) ``d M_j / d xi_d`` of the monomials at ``xi`` (m, 3)."""
    xi = np.asarray(xi, dtype=float)
    m = xi.shape[0]
    out = np.zeros((m, n_monomials(order), 3))
    for d in range(3):
        out[:, d, d] = 1.0
    if order >= 2:
        for j, (a, b) in enumerate(_QUADRATIC, start=3):
            out[:, j, a] += xi[:, b]
            out[:, j, b] += xi[:, a]
    return out


def monomial_derivative(xi: np.ndarray, order: int, d: int) -> np.ndarray:
    """(m, nm) ``d M_j / d xi_d`` of the monomials at ``xi`` (m, 3), for one direction ``d``."""
    xi = np.asarray(xi, dtype=float)
    out = np.zeros((xi.shape[0], n_monomials(order)))
    out[:, d] = 1.0
    if order >= 2:
        for j, (a, b) in enumerate(_QUADRATIC, start=3):
            if a == d:
                out[:, j] += xi[:, b]
            if b == d:
                out[:, j] += xi[:, a]
    return out


@dataclass(frozen=True)
class Fit:
    """The fitting operator and the rest data needed to evaluate the polynomials.

    Pi:          (P * nm + O, N) CSR; ``Z = Pi @ q`` for stacked control points q (N, 3)
    order:       polynomial order (1 or 2); nm = :attr:`n_monomials`
    part_origin: (P,) origin index of each part
    centers:     (O, 3) rest origins ``Xbar_o`` [length]
    lengths:     (P,) ``l_p``, the bounding-box diagonal of each part [length]
    conditioning:(P, levels) rank measure of each level's fit (smallest / largest singular value)
    """

    Pi: sp.csr_matrix
    order: int
    part_origin: np.ndarray
    centers: np.ndarray
    lengths: np.ndarray
    conditioning: np.ndarray

    @property
    def n_parts(self) -> int:
        return int(self.part_origin.shape[0])

    @property
    def n_origins(self) -> int:
        return int(self.centers.shape[0])

    @property
    def n_monomials(self) -> int:
        return N_MONOMIALS[self.order]

    @property
    def n_coefficients(self) -> int:
        """Rows of ``Z``: ``P * nm + O``."""
        return self.n_parts * self.n_monomials + self.n_origins

    def coefficient_rows(self, part: int) -> slice:
        """Rows of ``Z`` holding the coefficients ``c_p`` (nm rows) of ``part``."""
        nm = self.n_monomials
        return slice(part * nm, (part + 1) * nm)

    def origin_row(self, origin: int) -> int:
        """Row of ``Z`` holding the translation ``t_o``."""
        return self.n_parts * self.n_monomials + int(origin)

    def local_coordinates(self, part: np.ndarray, X: np.ndarray) -> np.ndarray:
        """(m, 3) ``xi = (X - Xbar_o(p)) / l_p`` for pairs of part indices (m,) and rest points (m, 3)."""
        part = np.asarray(part, dtype=np.int64)
        return (np.asarray(X, dtype=float) - self.centers[self.part_origin[part]]) / self.lengths[part][:, None]

    def report(self) -> dict:
        return {
            "order": self.order,
            "origins": self.n_origins,
            "coefficients": self.n_coefficients,
            "pi_nonzeros": int(self.Pi.nnz),
            "worst_conditioning": float(self.conditioning.min()) if self.conditioning.size else 1.0,
        }


def part_lengths(parts) -> np.ndarray:
    """(P,) bounding-box diagonal of each part [length] (zero-size boxes get the model's diagonal)."""
    boxes = np.stack([p.bounding_box() for p in parts])
    diag = np.linalg.norm(boxes[:, 1] - boxes[:, 0], axis=1)
    model = float(np.linalg.norm(boxes[:, 1].max(axis=0) - boxes[:, 0].min(axis=0)))
    return np.where(diag > 0, diag, model if model > 0 else 1.0)


def origin_centers(samples: list[Samples], part_origin: np.ndarray, n_origins: int | None = None) -> np.ndarray:
    """(O, 3) area-weighted centroid of the samples of the parts of each origin [length]."""
    part_origin = np.asarray(part_origin, dtype=np.int64)
    O = int(part_origin.max()) + 1 if n_origins is None else int(n_origins)
    num = np.zeros((O, 3))
    den = np.zeros(O)
    for p, s in enumerate(samples):
        o = part_origin[p]
        num[o] += s.weights @ s.points
        den[o] += s.weights.sum()
    if np.any(den <= 0):
        bad = np.flatnonzero(den <= 0)
        raise SmemError(f"deformation origins {bad.tolist()} have no surface area (no parts, or parts of zero area); "
                        "check kinematics.origins")
    return num / den[:, None]


#: a monomial column below this fraction of the largest column norm is rounding noise (near the coordinate origin)
COLUMN_FLOOR = 1e-12


def column_floor(points: np.ndarray, length: float) -> float:
    """Relative column norm below which a monomial column of ``xi = (X - c) / length`` is rounding noise.

    points (m, 3) [model units]. Far from the coordinate origin the noise of xi reaches
    :func:`~smem_core.kinematics.rounding.position_noise` / length (the face x = 1000.2 of a 0.2 m box has
    xi_x of 1.6e-12, not 0). Returns the larger of :data:`COLUMN_FLOOR` and that, so a fit's rank does not
    depend on where the model stands.
    """
    from .rounding import position_noise

    return max(COLUMN_FLOOR, position_noise(points) / float(length)) if length > 0 else COLUMN_FLOOR


def _weighted_solver(phi: np.ndarray, a: np.ndarray, floor: float = COLUMN_FLOOR) -> tuple[np.ndarray | None, float]:
    """Weighted least-squares operator ``L`` (nc, m) with ``c = L r`` minimising ``sum a (phi c - r)^2``.

    Solved by an SVD of ``sqrt(a) phi`` with its columns scaled to unit norm
    (the normal equations would square the condition number). Returns
    ``(L, ratio)``, ``ratio`` = smallest / largest singular value of the scaled
    matrix (a unit-free rank measure); ``L`` is None when ``ratio`` is below
    :data:`RANK_TOLERANCE` (the fit is rank deficient), or when a column is below ``floor`` of the
    largest (rounding noise, see :func:`column_floor`).
    """
    sa = np.sqrt(np.asarray(a, dtype=float))
    B = sa[:, None] * phi
    norms = np.linalg.norm(B, axis=0)
    if norms.size == 0 or norms.max() <= 0 or norms.min() <= floor * norms.max():
        return None, 0.0
    U, S, Vt = np.linalg.svd(B / norms, full_matrices=False)
    ratio = float(S[-1] / S[0])
    if ratio < RANK_TOLERANCE:
        return None, ratio
    L = (Vt.T / S[None, :]) @ U.T  # (nc, m)
    return (L / norms[:, None]) * sa[None, :], ratio


def linear_rank_ratios(samples: list[Samples], part_origin: np.ndarray, lengths: np.ndarray,
                       centers: np.ndarray | None = None) -> np.ndarray:
    """(P,) rank measure of each part's linear fit (see :func:`_weighted_solver`).

    Below :data:`RANK_TOLERANCE`: the part's samples lie in a plane (or on a line)
    through its origin, and its linear fit is rank deficient.
    """
    part_origin = np.asarray(part_origin, dtype=np.int64)
    if centers is None:
        centers = origin_centers(samples, part_origin)
    out = np.empty(len(samples))
    for p, s in enumerate(samples):
        xi = (s.points - centers[part_origin[p]]) / lengths[p]
        out[p] = _weighted_solver(xi, s.weights, column_floor(s.points, lengths[p]))[1]
    return out


def _part_label(part, index: int) -> str:
    name = getattr(part, "name", "")
    return f"part {index} ({name!r})" if name else f"part {index}"


def build_fit(
    parts,
    samples: list[Samples],
    part_origin: np.ndarray,
    order: int,
    *,
    offsets: np.ndarray | None = None,
    lengths: np.ndarray | None = None,
) -> Fit:
    """Hierarchical weighted least-squares fits of every part, assembled into one sparse ``Pi``.

    parts: the model's parts (for names and lengths); samples[p]: the rest samples of part p
    (``points = basis @ control points``); part_origin (P,): origin of each part;
    offsets (P + 1,): first DOF point of each part (default: stacked in order).
    Raises :class:`SmemError` naming the part when a level of its fit is rank deficient.
    """
    nm = n_monomials(order)
    P = len(samples)
    part_origin = np.asarray(part_origin, dtype=np.int64).reshape(-1)
    if part_origin.shape != (P,):
        raise SmemError(f"origin assignment has {part_origin.shape[0]} entries for {P} parts")
    O = int(part_origin.max()) + 1 if P else 0
    if offsets is None:
        offsets = np.concatenate([[0], np.cumsum([s.basis.shape[1] for s in samples])]).astype(np.int64)
    N = int(offsets[-1])
    ell = part_lengths(parts) if lengths is None else np.asarray(lengths, dtype=float)
    centers = origin_centers(samples, part_origin, O)

    # translation rows: t_o = T_o q, T_o = sum_{p in o} a_p^T J_p / A_o
    area = np.zeros(O)
    for p, s in enumerate(samples):
        area[part_origin[p]] += s.weights.sum()
    T_blocks = []  # (origin, cols, vals) per part
    for p, s in enumerate(samples):
        row = np.asarray(s.basis.T @ s.weights).reshape(-1) / area[part_origin[p]]
        T_blocks.append(row)

    rows, cols, vals = [], [], []
    levels = order
    cond = np.ones((P, levels))
    for p, s in enumerate(samples):
        o = part_origin[p]
        a = np.asarray(s.weights, dtype=float)
        xi = (s.points - centers[o]) / ell[p]
        phi = monomials(xi, order)
        floor = column_floor(s.points, ell[p])
        L1, r1 = _weighted_solver(phi[:, :3], a, floor)
        cond[p, 0] = r1
        if L1 is None:
            raise SmemError(
                f"{_part_label(parts[p], p)}: the linear shape-matching fit is rank deficient (singular value "
                f"ratio {r1:.1e}): the part's samples lie in a plane or on a line through its deformation "
                f"origin {o} at {np.round(centers[o], 12).tolist()}. Share the origin with parts that are not "
                "coplanar with it: set kinematics.origins to \"single\" or \"per_component\" (or \"flow\" with "
                "a larger kinematics.weights cutoff)"
            )
        K = L1
        if order >= 2:
            L2, r2 = _weighted_solver(phi[:, 3:], a, floor)
            cond[p, 1] = r2
            if L2 is None:
                raise SmemError(
                    f"{_part_label(parts[p], p)}: the quadratic shape-matching fit is rank deficient (singular "
                    f"value ratio {r2:.1e}): too few or degenerate samples for 6 quadratic monomials. "
                    "Raise kinematics.samples.extra, or use kinematics.order 1"
                )
            # quadratic level fits the residual (I - phi1 L1)(b - t)
            L2r = L2 - (L2 @ phi[:, :3]) @ L1
            K = np.vstack([L1, L2r])
        # c_p = K (J_p q - 1 t_o) = (K J_p) q - (K 1) T_o q
        KJ = sp.csr_matrix(K) @ s.basis  # (nm, n_p) in part-local columns
        KJ = KJ.tocoo()
        rows.append(p * nm + KJ.row)
        cols.append(offsets[p] + KJ.col)
        vals.append(KJ.data)
        k1 = K.sum(axis=1)  # (nm,)
        if np.any(np.abs(k1) > 1e-14 * np.abs(K).sum(axis=1).max()):
            for q in np.flatnonzero(part_origin == o):
                Tq = T_blocks[q]
                nzc = np.flatnonzero(Tq)
                rr, cc = np.meshgrid(np.arange(nm), nzc, indexing="ij")
                rows.append(p * nm + rr.reshape(-1))
                cols.append(offsets[q] + cc.reshape(-1))
                vals.append(-(k1[:, None] * Tq[None, nzc]).reshape(-1))
    for p, s in enumerate(samples):
        Tq = T_blocks[p]
        nzc = np.flatnonzero(Tq)
        rows.append(np.full(nzc.size, P * nm + part_origin[p]))
        cols.append(offsets[p] + nzc)
        vals.append(Tq[nzc])
    Pi = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(P * nm + O, N)
    ).tocsr()
    Pi.sum_duplicates()
    return Fit(Pi=Pi, order=int(order), part_origin=part_origin, centers=centers, lengths=ell, conditioning=cond)
