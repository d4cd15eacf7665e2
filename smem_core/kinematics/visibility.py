"""Fit motions the deformation map does not carry, and the fit without them.

The convergent error term (:mod:`.coupling`, ``coupling.error: "kernel"``) gives mass and stiffness to the
control-point motions in the kernel of ``Pi`` only: every other motion is assumed to move the deformation map
``x(X) = Gamma(X) Pi q`` at the quadrature points, so that inertia and elasticity see it. That fails where
the blend of the parts' polynomials cancels. On a box of six separate patches with the shared-local fits
and unthresholded smooth weights, once the cutoff reaches the box's widths (``m_p = h_p``), the weights of
two opposite faces sum to the same constant on every axis (``theta_min + theta_max = 1``, a smoothstep or
linear ramp being symmetric), so ``W_x = W_y = W_z = 1/3`` everywhere, and every set of
own polynomials with ``P_xmin = P_xmax = f_x``, ``P_ymin = P_ymax = f_y``, ``P_zmin = P_zmax = f_z`` and
``f_x + f_y + f_z = 0`` blends to zero: three motions (``f_x = y^2, f_z = -y^2`` and its like) in which
every face's own polynomial follows its face exactly (the own error is zero) while the solid inside does
not move. They have no mass and no stiffness: a cube alone, or the smaller box of a two-box model (whose
cutoff comes from the larger box's parts), gives a singular mass matrix. A quadrature too coarse for a
small solid (4 Gauss points per axis) adds more such motions (zero at its points only).

:func:`reduce_to_visible` removes them from the fit: it finds the directions ``z`` of the range of ``Pi`` with
``Gamma z = 0`` at every quadrature point and replaces ``Pi`` by ``R Pi``, ``R`` the projector that
annihilates them and keeps every polynomial motion of every group of parts (a rigid, affine or quadratic
motion of each solid keeps its coefficients, so its energy stays zero and its reproduction exact). The
deformation map at the quadrature points is unchanged (``Gamma R = Gamma`` there), and the removed motions
now lie in the kernel of ``Pi``, where the error term holds them. The test is on positions, what the mass
sees: a direction with no position but a gradient at the points (a quadrature artefact) has no kinetic
energy, and goes with its strain. A polynomial motion that no point sees either (a rule with two points along
a beam misses ``(x - a)(x - b)``) cannot be removed without losing that polynomial, and stays (as before).
Where no direction is blind (every study case and every scene of scenes/), the fit is returned as it is;
a lower bound of the quotients on a subset of the points (:mod:`.visibility_bound`) proves that first, cheaply,
and the full test below runs only where the bound does not clear the tolerance.
The pipeline applies it to the shared fits (``kinematics.fit`` ``shared`` and ``shared_local``); the paper's
per-part fits stay as published, its blended error term holding every surface motion by itself.

Cost of the full test: dense, one SVD of each group's block of ``Pi`` and a Gram of ``Gamma`` (about 2 s at
1,368 control points and 23,708 quadrature points on one core); the bound takes a Gram of at most about
16,000 points and the SVDs of ``Pi``'s small connected blocks.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..geometry import Samples
from .fitting import _QUADRATIC, Fit
from .visibility_bound import nothing_blind

#: a direction of range(Pi) is blind when its volume-weighted squared positions at the quadrature points are
#: below this fraction of its length-weighted squared own-polynomial values at the surface samples (a
#: dimensionless Rayleigh quotient, about 0.1 for a translation: the cancellations above measured 4e-17, the
#: smallest genuine quotient 3.5e-9 (the paper's fits on the two-box model) and 6.5e-8 (a box alone))
BLIND_TOLERANCE = 1e-12

#: singular values of a group's block of Pi below this fraction of the largest span no direction of its range
RANGE_TOLERANCE = 1e-10


def polynomial_coefficients(fit: Fit, parts: np.ndarray | None = None) -> np.ndarray:
    """(n_z, ng) coefficient columns in which every part's polynomial equals one polynomial ``g`` of X.

    ``g`` runs over ``1`` and the monomials of ``Y = (X - c) / L`` up to ``fit.order`` (ng = 4 or 10), with
    ``c``, ``L`` the centre and size of the origins' centres of ``parts`` (all parts by default; rows of the
    other parts and their origins are zero). Part ``p`` with origin ``o`` evaluates
    ``t_o + M((X - Xbar_o) / l_p) c_p``, so ``Y = Ybar_o + (l_p / L) xi``."""
    P, nm = fit.n_parts, fit.n_monomials
    sel = np.arange(P) if parts is None else np.asarray(parts, dtype=np.int64)
    origins = np.unique(fit.part_origin[sel])
    c = fit.centers[origins].mean(axis=0)
    L = float(max(np.ptp(fit.centers[origins], axis=0).max(), fit.lengths[sel].max()))
    Yo = (fit.centers - c) / L  # (O, 3)
    quads = list(_QUADRATIC) if fit.order >= 2 else []
    ng = 4 + len(quads)
    Z = np.zeros((fit.n_coefficients, ng))
    Z[P * nm + origins, 0] = 1.0
    for d in range(3):
        Z[P * nm + origins, 1 + d] = Yo[origins, d]
    for j, (a, b) in enumerate(quads):
        Z[P * nm + origins, 4 + j] = Yo[origins, a] * Yo[origins, b]
    for p in sel:
        r = fit.lengths[p] / L
        yb = Yo[fit.part_origin[p]]
        row = p * nm
        for d in range(3):
            Z[row + d, 1 + d] = r
        for j, (a, b) in enumerate(quads):
            col = 4 + j
            # (yb_a + r xi_a)(yb_b + r xi_b) = yb_a yb_b + r (yb_b xi_a + yb_a xi_b) + r^2 xi_a xi_b
            Z[row + a, col] += r * yb[b]
            Z[row + b, col] += r * yb[a]
            Z[row + 3 + j, col] = r * r
    return Z


def part_groups(fit: Fit, weights: sp.csr_matrix) -> np.ndarray:
    """(P,) label of each part's group: parts joined by a quadrature point where both have weight, or by a
    shared origin (the solids of a model, as the deformation map couples them). weights: (k, P) CSR."""
    W = sp.csr_matrix(weights)
    W = sp.csr_matrix((np.ones_like(W.data), W.indices, W.indptr), shape=W.shape)
    P = fit.n_parts
    O = sp.csr_matrix((np.ones(P), (np.arange(P), fit.part_origin)), shape=(P, fit.n_origins))
    adj = (W.T @ W) + (O @ O.T)
    return connected_components(adj, directed=False)[1]


def _group_rows(fit: Fit, parts: np.ndarray) -> np.ndarray:
    nm, P = fit.n_monomials, fit.n_parts
    rows = (parts[:, None] * nm + np.arange(nm)[None, :]).reshape(-1)
    return np.concatenate([rows, P * nm + np.unique(fit.part_origin[parts])])


def reduce_to_visible(fit: Fit, Gamma: sp.csr_matrix, volumes: np.ndarray, samples: list[Samples],
                      weights: sp.csr_matrix, offsets: np.ndarray, *,
                      tolerance: float = BLIND_TOLERANCE) -> tuple[Fit, dict]:
    """The fit without the motions the deformation map does not carry (see the module docs).

    Gamma (k, n_z) at the quadrature points, volumes (k,), samples[p] the rest samples of part p, weights
    (k, P) the blending weights there, offsets (P + 1,) the first control point of each part. Returns the fit
    (the same object where no direction is blind) and a report: the blind directions removed per group.
    """
    from .coupling import own_operator

    Own = sp.csr_matrix(own_operator(fit, samples))
    counts = [s.points.shape[0] for s in samples]
    sample_part = np.repeat(np.arange(len(counts)), counts)
    a = np.concatenate([s.weights for s in samples]) * fit.lengths[sample_part]
    B = sp.csr_matrix(Own.T @ sp.diags(a) @ Own)
    labels = part_groups(fit, weights)
    Pi = sp.csr_matrix(fit.Pi)
    groups = []
    for g in range(int(labels.max()) + 1 if labels.size else 0):
        parts = np.flatnonzero(labels == g)
        groups.append((parts, _group_rows(fit, parts),
                       np.concatenate([np.arange(offsets[p], offsets[p + 1]) for p in parts])))
    Gamma = sp.csr_matrix(Gamma)
    volumes = np.asarray(volumes, dtype=float)
    if nothing_blind(Pi, Gamma, volumes, B, [(rows, cols) for _, rows, cols in groups], tolerance=tolerance,
                     range_tolerance=RANGE_TOLERANCE, gram=_weighted_gram):
        return fit, {"blind_directions": 0, "blind_polynomial_directions": 0, "groups": []}
    H = _weighted_gram(Gamma, volumes)
    corrections = []
    removed = []
    for parts, rows, cols in groups:
        Pg = Pi[rows][:, cols].toarray()
        if not Pg.size:
            continue
        U, s, _ = np.linalg.svd(Pg, full_matrices=False)
        if not s.size or s[0] <= 0:
            continue
        Ur = U[:, s > RANGE_TOLERANCE * s[0]]
        Hr = Ur.T @ (H[np.ix_(rows, rows)] @ Ur)
        Br = Ur.T @ (B[rows][:, rows] @ Ur)
        Hr, Br = 0.5 * (Hr + Hr.T), 0.5 * (Br + Br.T)
        # Rayleigh quotients z^T H z / z^T B z on range(Pi): B is positive there (a fit reproduces its data)
        lam, vec = _generalized_eigh(Hr, Br)
        blind = lam < tolerance
        if not np.any(blind):
            continue
        Zb = Ur @ vec[:, blind]  # (|rows|, b)
        Q, _ = np.linalg.qr(polynomial_coefficients(fit, parts)[rows])
        Y = Zb - Q @ (Q.T @ Zb)
        # M = Zb^T (I - Q Q^T) Zb: a direction where it vanishes is a polynomial motion that no quadrature
        # point sees either (a rule with two points along a beam misses (x - a)(x - b)); it stays in the fit
        # as before, the rest go
        em, Vm = np.linalg.eigh(Y.T @ Zb)
        out = em > 1e-10 * max(float(np.linalg.eigvalsh(Zb.T @ Zb)[-1]), 1e-300)
        kept_poly = int(np.count_nonzero(~out))
        if not np.any(out):
            removed.append({"parts": parts.tolist(), "directions": 0, "polynomial_directions": kept_poly,
                            "quotients": []})
            continue
        Zb, Y, em = Zb @ Vm[:, out], Y @ Vm[:, out], em[out]
        # R = I - Zb diag(em)^-1 Y^T: R Zb = 0, and R z = z for every polynomial motion z (Y^T z = 0)
        corr = -Zb @ ((Y.T @ Pg) / em[:, None])
        rr, cc = np.nonzero(corr)
        corrections.append(sp.coo_matrix((corr[rr, cc], (rows[rr], cols[cc])), shape=Pi.shape))
        removed.append({"parts": parts.tolist(), "directions": int(out.sum()), "polynomial_directions": kept_poly,
                        "quotients": [float(x) for x in lam[blind]]})
    report = {"blind_directions": int(sum(r["directions"] for r in removed)),
              "blind_polynomial_directions": int(sum(r["polynomial_directions"] for r in removed)), "groups": removed}
    if not corrections:
        return fit, report
    Pi_r = sp.csr_matrix(Pi + sum(corrections))
    Pi_r.sum_duplicates()
    return replace(fit, Pi=Pi_r), report


def _weighted_gram(A: sp.csr_matrix, w: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Dense ``A^T diag(w) A`` (n, n) of a tall sparse A (k, n), accumulated over blocks of rows: with
    unthresholded weights A's rows are dense over a solid's parts, where a sparse product is slower."""
    from scipy.linalg.blas import dsyrk

    n = A.shape[1]
    out = np.zeros((n, n), order="F")
    sw = np.sqrt(w)
    for i in range(0, A.shape[0], chunk):
        D = np.asfortranarray(sw[i:i + chunk, None] * A[i:i + chunk].toarray())
        out = dsyrk(1.0, D, beta=1.0, c=out, trans=1, overwrite_c=1)  # upper triangle of out + D^T D
    return np.triu(out) + np.triu(out, 1).T


def _generalized_eigh(H: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenpairs of ``H x = lam B x`` (B symmetric positive definite on the space; a direction where B
    is not is treated as blind-free: its quotient is +inf). Ascending lam, B-orthonormal vectors."""
    eb, Vb = np.linalg.eigh(B)
    keep = eb > 1e-14 * (eb.max() if eb.size else 0.0)
    T = Vb[:, keep] / np.sqrt(eb[keep])
    lam, W = np.linalg.eigh(T.T @ H @ T)
    return lam, T @ W
