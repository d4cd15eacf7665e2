"""Shared (per-origin) shape-matching fits: one polynomial per deformation origin (docs/convergence.md).

The paper fits one polynomial per part (:func:`smem_core.kinematics.fitting.build_fit`):
part ``p`` gets ``M(xi) c_p + t_o`` from its own samples, with ``t_o`` the centroid of its
origin's samples. A planar part's samples do not determine how its polynomial varies
normal to the part, so even a globally quadratic displacement is not reproduced by the
blend ``sum_p w_p (M c_p + t_o)``; the cantilever study measured that as the main
source of stiffness that is left once the clamp acts on the deformation map.

Here every origin ``o`` gets ONE polynomial, fitted jointly to the samples of all of its
parts, with the constant fitted as well::

    P_o(X) = t_o + M(xi_o) c_o,   xi_o = (X - Xbar_o) / l_o,
    (t_o, c_o) = argmin sum_{s in o} a_s |t + M(xi_o(X_s)) c - b_s|^2

(weighted least squares over the monomials ``1, xi, xi^2`` of the order, solved by SVDs
with unit-scaled columns, the affine columns first and the quadratic ones on what they
leave; quadratic directions with a singular-value ratio below ``rank_tolerance`` are
dropped, so an affine motion stays exact where the samples do not determine a quadratic,
e.g. on a cylinder, a sphere or an L-shaped pair of faces). A set of parts that encloses
a volume (the four faces of a slab, a closed surface) determines a quadratic
uniquely, so every quadratic displacement is reproduced exactly by the blend (the
weights are a partition of unity), and so is every affine one by any set.

With ``local=True`` (``kinematics.fit: "shared_local"``) each part ``q`` of origin ``o`` adds its
own least-squares fit of what the shared polynomial leaves at its samples::

    P_q(X) = P_o(X) + M(xi_q) d_q,   d_q = argmin sum_{s in q} a_s |M(xi_q(X_s)) d - (b_s - P_o(X_s))|^2

(minimum norm where the part's samples leave a direction undetermined, e.g. across a planar
part). The residual vanishes for every quadratic motion, so the reproduction above still holds,
while a cell's faces can now move apart from one quadratic: a square section twisted by one
shared quadratic cannot warp (its lowest warping mode, ``y z (y^2 - z^2)``, is quartic) and stores
the unwarped section's torsion energy, 19 % too much; with the local fits it converges
(docs/convergence.md).

The result is a :class:`~smem_core.kinematics.fitting.Fit` with the usual layout
(rows ``p * nm + j`` for part ``p``, ``P * nm + o`` for ``t_o``): each part's rows hold its
origin's coefficients rescaled to the part's local coordinates ``xi_p = (X - Xbar_o) / l_p``
(linear rows times ``l_p / l_o``, quadratic rows times ``(l_p / l_o)^2``), so
:func:`smem_core.kinematics.deformation.operators` evaluates ``sum_o W_o(X) P_o(X)``,
``W_o = sum_{p in o} w_p``, unchanged. The translation row is the fitted constant, not
the centroid (they agree for rigid translations).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import SmemError
from ..geometry import Samples
from .fitting import COLUMN_FLOOR, Fit, column_floor, monomials, n_monomials, origin_centers, part_lengths

#: singular-value ratio (of the column-scaled, area-weighted matrix) below which a direction is dropped
RANK_TOLERANCE = 1e-8


def scaled_columns(B: np.ndarray, floor: float = COLUMN_FLOOR) -> tuple[np.ndarray, np.ndarray]:
    """Columns of B scaled to unit norm, and the scales. A column below ``floor`` of the largest norm is zeroed,
    not scaled up: it is the rounding noise of a monomial that vanishes on the samples (xi_x on the plane
    x = 0.1 is 1e-17, not 0; see :func:`~smem_core.kinematics.fitting.column_floor`), and scaled to unit norm
    it would look like an independent column."""
    norms = np.linalg.norm(B, axis=0)
    keep = norms > floor * (norms.max() if norms.size else 0.0)
    inv = np.where(keep, 1.0 / np.where(keep, norms, 1.0), 0.0)
    return B * inv, inv


def design_matrix(points: np.ndarray, center: np.ndarray, length: float, order: int) -> np.ndarray:
    """(m, 1 + nm) columns ``1, M((X - center) / length)`` of a shared fit at the points (m, 3)."""
    return np.concatenate([np.ones((points.shape[0], 1)), monomials((points - center) / length, order)], axis=1)


def _tpinv(B: np.ndarray, tol: float) -> tuple[np.ndarray, float, int]:
    """Truncated pseudo-inverse of B (singular values below ``tol`` times the largest dropped), the smallest
    kept singular-value ratio and the number of dropped directions."""
    U, s, Vt = np.linalg.svd(B, full_matrices=False)
    if s.size == 0 or s[0] <= 0:
        return np.zeros((B.shape[1], B.shape[0])), 0.0, int(B.shape[1])
    keep = s > tol * s[0]
    return (Vt[keep].T / s[keep]) @ U[:, keep].T, float(s[keep].min() / s[0]), int(np.count_nonzero(~keep))


def _pinv_fit(phi: np.ndarray, a: np.ndarray, tol: float, floor: float = COLUMN_FLOOR) -> tuple[np.ndarray, float, int]:
    """``L`` (nc, m) with ``c = L r`` the minimum-norm (in scaled columns) weighted least-squares fit of
    ``r`` by the columns of ``phi`` (m, nc) with weights ``a`` (m,). Returns L, the ratio of the smallest
    kept to the largest singular value, and the number of dropped directions."""
    sa = np.sqrt(np.asarray(a, dtype=float))
    B, inv = scaled_columns(sa[:, None] * phi, floor)
    Linv, ratio, dropped = _tpinv(B, tol)
    return (Linv * inv[:, None]) * sa[None, :], ratio, dropped


def _affine_safe_fit(phi: np.ndarray, a: np.ndarray, tol: float,
                     floor: float = COLUMN_FLOOR) -> tuple[np.ndarray, float, int, int]:
    """As :func:`_pinv_fit` for ``phi = [1, xi, higher monomials]``, but among the least-squares fits the one
    with the smallest scaled *higher* coefficients: those are fitted to what the affine columns leave, so a
    direction the samples do not determine (x^2 + y^2 - r^2 on a cylinder, (y - c)(z - c) on an L-shaped pair
    of faces) is dropped from them only, and data given by an affine map is fitted by that map exactly (the
    minimum-norm fit moves part of the constant and linear coefficients into the dropped direction). The same
    fit as :func:`_pinv_fit` where every direction is determined. Returns L, the smallest kept ratio, the
    dropped higher directions and the dropped affine directions."""
    sa = np.sqrt(np.asarray(a, dtype=float))
    B = sa[:, None] * phi
    BA, iA = scaled_columns(B[:, :4], floor)
    BQ, iQ = scaled_columns(B[:, 4:], floor)
    LA, rA, dropA = _tpinv(BA, tol)
    if BQ.shape[1]:
        LQ, rQ, dropQ = _tpinv(BQ - BA @ (LA @ BQ), tol)
        cQ = LQ - (LQ @ BA) @ LA  # LQ (I - BA LA)
    else:
        cQ, rQ, dropQ = np.zeros((0, B.shape[0])), 1.0, 0
    cA = LA - (LA @ BQ) @ cQ  # LA (I - BQ cQ)
    L = np.vstack([cA * iA[:, None], cQ * iQ[:, None]]) * sa[None, :]
    return L, min(rA, rQ), dropQ, dropA


def _local_residual_map(smp: Samples, blocks, center, lo: float, lq: float, order: int, tol: float):
    """The part's own least-squares fit of what its origin's shared polynomial leaves at its samples.

    Returns ``Lq`` (nm, m): monomials ``M((X - Xbar_o) / l_q)`` fitted to the part's m samples (weighted,
    minimum norm where the part's samples do not determine a direction), and ``R = Lq @ phi_o`` (nm, 1 + nm)
    that subtracts the shared polynomial's values (``phi_o``: its constant and monomials at the samples).
    """
    xq = (smp.points - center) / lq
    Lq, _, _ = _pinv_fit(monomials(xq, order), smp.weights, tol, column_floor(smp.points, lq))
    phi_o = design_matrix(smp.points, center, lo, order)
    return Lq, Lq @ phi_o


def build_shared_fit(
    parts,
    samples: list[Samples],
    part_origin: np.ndarray,
    order: int,
    *,
    offsets: np.ndarray | None = None,
    lengths: np.ndarray | None = None,
    rank_tolerance: float = RANK_TOLERANCE,
    local: bool = False,
) -> tuple[Fit, dict]:
    """One joint least-squares polynomial per origin (see the module docs).

    Same arguments as :func:`~smem_core.kinematics.fitting.build_fit`; ``local`` adds each part's
    fit of the shared polynomial's residual (see the module docs). Returns the fit and a
    report: per-origin rank ratio and dropped directions. Raises :class:`SmemError` when an
    origin's samples cannot determine even its affine fit (all its parts' samples on a plane or a line).
    """
    nm = n_monomials(order)
    P = len(samples)
    part_origin = np.asarray(part_origin, dtype=np.int64).reshape(-1)
    O = int(part_origin.max()) + 1 if P else 0
    if offsets is None:
        offsets = np.concatenate([[0], np.cumsum([s.basis.shape[1] for s in samples])]).astype(np.int64)
    N = int(offsets[-1])
    ell = part_lengths(parts) if lengths is None else np.asarray(lengths, dtype=float)
    centers = origin_centers(samples, part_origin, O)
    rows, cols, vals = [], [], []
    ratios = np.ones(O)
    dropped = np.zeros(O, dtype=np.int64)
    l_o = np.zeros(O)
    for o in range(O):
        members = np.flatnonzero(part_origin == o)
        pts = np.concatenate([samples[p].points for p in members])
        a = np.concatenate([samples[p].weights for p in members])
        lo = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) or float(ell[members].max())
        l_o[o] = lo
        phi = design_matrix(pts, centers[o], lo, order)
        Lf, ratios[o], dropped[o], affine_dropped = _affine_safe_fit(phi, a, rank_tolerance, column_floor(pts, lo))
        # affine part must be determined: the constant and the three linear columns kept
        if affine_dropped > 0:
            raise SmemError(f"origin {o}: the samples of its parts {members.tolist()} lie in a plane, on a line "
                            "or in a point; an affine fit is not determined. Assign these parts to a larger origin "
                            "(kinematics.origins)")
        # columns of the stacked bases of the members
        start = 0
        blocks = []
        for p in members:
            m = samples[p].points.shape[0]
            blk = sp.csr_matrix(Lf[:, start:start + m]) @ samples[p].basis  # (1 + nm, n_p)
            blocks.append((p, blk.tocoo()))
            start += m
        for p, blk in blocks:
            # translation row
            sel = blk.row == 0
            rows.append(np.full(int(sel.sum()), P * nm + o))
            cols.append(offsets[p] + blk.col[sel])
            vals.append(blk.data[sel])
        for q in members:
            r = ell[q] / lo
            scale = np.concatenate([np.full(3, r), np.full(nm - 3, r * r)])
            for p, blk in blocks:
                sel = blk.row > 0
                j = blk.row[sel] - 1
                rows.append(q * nm + j)
                cols.append(offsets[p] + blk.col[sel])
                vals.append(blk.data[sel] * scale[j])
            if local:
                Lq, R = _local_residual_map(samples[q], blocks, centers[o], lo, ell[q], order, rank_tolerance)
                own = (sp.csr_matrix(Lq) @ samples[q].basis).tocoo()
                rows.append(q * nm + own.row)
                cols.append(offsets[q] + own.col)
                vals.append(own.data)
                for p, blk in blocks:
                    c = (sp.csr_matrix(R) @ blk.tocsr()).tocoo()
                    rows.append(q * nm + c.row)
                    cols.append(offsets[p] + c.col)
                    vals.append(-c.data)
    Pi = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(P * nm + O, N)).tocsr()
    Pi.sum_duplicates()
    cond = np.repeat(ratios[part_origin][:, None], int(order), axis=1)
    fit = Fit(Pi=Pi, order=int(order), part_origin=part_origin, centers=centers, lengths=ell, conditioning=cond)
    report = {"fit": "shared_local" if local else "shared", "origins": O, "worst_rank_ratio": float(ratios.min()) if O else 1.0,
              "dropped_directions": int(dropped.sum()),
              "origins_with_dropped_directions": int(np.count_nonzero(dropped))}
    return fit, report
