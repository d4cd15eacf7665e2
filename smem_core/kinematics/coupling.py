"""Operators of the convergent error term (docs/convergence.md, section "The formulation").

The paper's error compares the blended map with the surface at every sample::

    eps_blend(q) = sum_s a_s |Gamma(X_s) Pi q - J_s q|^2,      gamma = kappa E / l   (one value)

The cantilever study found two things wrong with it: on the parts that are held
(every control point prescribed) it is the only thing that holds the deformation map,
and with gamma ~ E / l it holds it far too weakly (the clamp rotates: the tip error runs
with kappa from +230 % to -80 %); on the free parts it penalises the mismatch of the
neighbouring parts' polynomials, which locks. The convergent error term splits the two jobs:

* free parts: each sample against its *own* part's polynomial (the fit residual),
  ``eps_own = sum_s a_s |(M_p(xi_s) c_p + t_o(p)) - J_s q|^2``. It vanishes for every
  motion the fits reproduce, so it only controls the surface modes the fits do not see
  (the kernel of ``Pi``): the answer does not depend on kappa (measured: 0.02 % over
  kappa = 0.01 ... 100). Any kappa > 0 works; kappa = 1 is kept.
* held parts: the blended map against the prescribed surface, with a Dirichlet-penalty
  coefficient ``gamma_D = kappa_D E / l_p`` (l_p: the part's bounding-box diagonal),
  ``kappa_D = 1e4``: the deformation map is clamped, not only the control points. By default
  only the mismatch's moments up to the fit order are held (:func:`held_moment_matrix`);
  held at every sample (:func:`gamma_matrix`'s held term) it locks.

:func:`own_operator` gives ``Gamma_own(X_s)`` (S, n_z); :func:`held_parts` the parts whose
control points are all prescribed; :func:`held_moment_matrix` the held parts' term on the moments;
:func:`gamma_matrix` the scalar (N, N) matrix
``E_gamma = sum_s gamma_s a_s D_s^T D_s`` of both terms (the energy is ``tr(Q^T E_gamma Q)``,
its Hessian ``2 E_gamma`` on each of x, y, z: the layout of :mod:`smem_core.dynamics.system`).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .deformation import operators
from .weights import BlendingWeights

#: Dirichlet-penalty coefficient of the held parts (dimensionless; gamma_D = KAPPA_HELD E / l_p)
KAPPA_HELD = 1e4


def own_operator(fit, samples) -> sp.csr_matrix:
    """(S, n_z) each stacked sample evaluated with its own part's polynomial only (weight one):
    ``x_own(X_s) = own_operator @ Z`` with ``Z = Pi q``."""
    Xs = np.concatenate([s.points for s in samples])
    counts = [s.points.shape[0] for s in samples]
    part = np.repeat(np.arange(len(counts)), counts)
    S = Xs.shape[0]
    vals = sp.csr_matrix((np.ones(S), part.astype(np.int32), np.arange(S + 1)), shape=(S, len(counts)))
    w = BlendingWeights(values=vals, gradients=None, cutoff=0.0, fallback=np.zeros(S, bool))
    Gam, _ = operators(fit, w, Xs, gradient=False)
    return Gam


def held_parts(offsets: np.ndarray, prescribed: np.ndarray) -> np.ndarray:
    """(P,) True for the parts all of whose control points are prescribed.

    offsets: (P + 1,) first control point of each part; prescribed: (N,) bool or indices."""
    offsets = np.asarray(offsets, dtype=np.int64)
    N = int(offsets[-1])
    mask = np.zeros(N, dtype=bool)
    pres = np.asarray(prescribed)
    if pres.dtype == bool:
        mask[:] = pres
    else:
        mask[pres.astype(np.int64)] = True
    return np.array([bool(mask[offsets[p]:offsets[p + 1]].all()) and offsets[p + 1] > offsets[p]
                     for p in range(offsets.size - 1)])


def part_diagonals(q0: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(P,) bounding-box diagonal of each part's control points [length] (``l_p`` of ``gamma_D``; the
    control net bounds the surface)."""
    q0 = np.asarray(q0, dtype=float).reshape(-1, 3)
    offsets = np.asarray(offsets, dtype=np.int64)
    return np.array([float(np.linalg.norm(np.ptp(q0[offsets[p]:offsets[p + 1]], axis=0)))
                     for p in range(offsets.size - 1)])


def gamma_matrix(So: sp.csr_matrix, Sq: sp.csr_matrix, J: sp.csr_matrix, areas: np.ndarray,
                 sample_parts: np.ndarray, gamma_free: np.ndarray, gamma_held: np.ndarray,
                 held: np.ndarray) -> sp.csr_matrix:
    """Scalar (N, N) ``E_gamma = sum_s gamma_s a_s D_s^T D_s`` of the convergent error term, so that the
    energy is ``tr(Q^T E_gamma Q)`` (the layout of ``E_gamma`` in :mod:`smem_core.dynamics.system`).

    So = own_operator @ Pi, Sq = Gamma(X_s) Pi and J: (S, N) operators at the samples; areas (S,);
    sample_parts (S,) part of each sample; gamma_free (P,) of the free parts (kappa E / l);
    gamma_held (P,) of the held ones (KAPPA_HELD E / l_p); held (P,) bool (:func:`held_parts`).
    Free parts: ``D = So - J`` (own polynomial); held parts: ``D = Sq - J`` (blended map).
    """
    held = np.asarray(held, dtype=bool)
    g_own = np.where(held, 0.0, gamma_free)[sample_parts] * areas
    g_held = np.where(held, gamma_held, 0.0)[sample_parts] * areas
    D_own = sp.csr_matrix(So - J)
    out = sp.csr_matrix(D_own.T @ sp.diags(g_own) @ D_own)
    if np.any(g_held > 0):
        D_blend = sp.csr_matrix(Sq - J)
        out = out + sp.csr_matrix(D_blend.T @ sp.diags(g_held) @ D_blend)
    return sp.csr_matrix(out)


def polynomial_basis(points: np.ndarray, degree: int, weights: np.ndarray | None = None,
                     tolerance: float = 1e-9) -> np.ndarray:
    """(S, m) orthonormal basis of the polynomials of total degree at most ``degree`` in 3-D, restricted to
    ``points`` (S, 3), in the inner product ``sum_s w_s f(X_s) g(X_s)``: the columns ``U`` are orthonormal in
    the plain sum, and ``U / sqrt(w)`` are the polynomials (``weights`` (S,) > 0, None: all ones). Monomials of
    the centred and scaled coordinates, orthonormalised by one SVD that drops the directions they do not span
    there (on a flat part the normal coordinate and its powers: 6 of the 10 quadratics are left). Scaled and
    centred, so the basis is the same for the part moved, turned or scaled."""
    X = np.asarray(points, dtype=float)
    X = X - X.mean(axis=0)
    scale = float(np.abs(X).max())
    X = X / (scale if scale > 0 else 1.0)
    cols = [np.ones(X.shape[0])]
    for d in range(1, int(degree) + 1):
        for i in range(d + 1):
            for j in range(d - i + 1):
                cols.append(X[:, 0] ** (d - i - j) * X[:, 1] ** i * X[:, 2] ** j)
    V = np.stack(cols, axis=1)
    if weights is not None:
        V = np.sqrt(np.asarray(weights, dtype=float))[:, None] * V
    U, s, _ = np.linalg.svd(V, full_matrices=False)
    return U[:, s > tolerance * s[0]]


def held_moment_matrix(Sq: sp.csr_matrix, J: sp.csr_matrix, areas: np.ndarray, sample_points: np.ndarray,
                       sample_parts: np.ndarray, gamma_held: np.ndarray, held: np.ndarray,
                       degree: int) -> sp.csr_matrix:
    """Scalar (N, N) held parts' term on the moments of the mismatch: ``sum_p gamma_p |P_p D_p q|^2_a`` with
    ``D = Sq - J`` (the blended map against the prescribed surface at the part's samples) and ``P_p`` the
    area-weighted L2 projection onto the polynomials of total degree ``degree`` (the fit order) on the part.

    Every sample's mismatch (:func:`gamma_matrix`'s held term) asks each part that blends at a held face to
    follow the prescribed motion over its whole support, which locks as the penalty grows: on a ball bonded to
    two plates (35 % of its surface held) the force moved from +5.6 % to +15 % over kappa_held = 1e2 ... 1e6.
    Held on the moments up to the fit order (what one part's polynomial can express), the clamp is saturated
    from kappa_held = 1e4 on (0.02 % to 1e6) and no longer locks (+1.8 % at 882 DOFs); degree 1 is too weak
    (-6.3 %), degree 3 stiffer (+2.6 %), docs/convergence.md.

    Sq, J: (S, N); areas (S,); sample_points (S, 3) [unit]; sample_parts (S,); gamma_held (P,); held (P,) bool.
    """
    L = held_moment_factor(Sq, J, areas, sample_points, sample_parts, gamma_held, held, degree)
    return sp.csr_matrix(L.T @ L)


def held_moment_factor(Sq: sp.csr_matrix, J: sp.csr_matrix, areas: np.ndarray, sample_points: np.ndarray,
                       sample_parts: np.ndarray, gamma_held: np.ndarray, held: np.ndarray,
                       degree: int) -> sp.csr_matrix:
    """L (m, N) CSR with :func:`held_moment_matrix` ``= L^T L``: the held parts' moments of the mismatch, each
    row scaled by sqrt(gamma_p). The energy ``|L u|^2`` evaluated through L keeps its digits where the held
    parts have moved far (a rotated end: ``u^T (L^T L) u`` is then a difference of numbers |u|^2 |L|^2 large)."""
    held = np.asarray(held, dtype=bool)
    N = J.shape[1]
    D = sp.csr_matrix(Sq - J)
    rows = []
    for p in np.flatnonzero(held & (np.asarray(gamma_held) > 0)):
        idx = np.flatnonzero(sample_parts == p)
        if idx.size == 0:
            continue
        U = polynomial_basis(sample_points[idx], degree, weights=areas[idx])  # orthonormal in the area metric
        R = sp.csr_matrix(U.T) @ sp.diags(np.sqrt(areas[idx])) @ D[idx]  # (m, N): the moments
        rows.append(sp.csr_matrix(np.sqrt(float(gamma_held[p])) * R))
    return sp.csr_matrix(sp.vstack(rows, format="csr")) if rows else sp.csr_matrix((0, N))


#: a kernel direction of Pi is one whose singular value is below this fraction of the largest
KERNEL_TOLERANCE = 1e-10


def kernel_basis(Pi: sp.csr_matrix, fixed: np.ndarray | None = None) -> np.ndarray:
    """(N, k) orthonormal basis of the kernel of the scalar fitting operator ``Pi`` (n_z, N): the control-point
    motions that no part's polynomial sees. The error term holds these alone, so every other motion
    must move the deformation map at some quadrature point: for the shared fits the pipeline removes the fit
    motions that blend to zero there (:func:`~smem_core.kinematics.visibility.reduce_to_visible`), which puts
    them in this kernel.

    fixed: (N,) bool or indices of prescribed control points, or None. Given, the basis spans the kernel
    motions that leave them still (zero rows there): the surface modes a solve can actually use. Without it,
    a kernel motion that needs a pinned point (a clamped rim row) counts as free, and
    :func:`kernel_complement` is then not zero at the best surface the solve can reach: the answer moves
    with kappa (the refined cylinder, with weights rule "distance": 3.6 % at 8 segments over kappa = 0.01 ... 100;
    5e-12 with ``fixed``).

    One dense SVD per connected block of Pi (coefficients and control points linked by Pi's non-zeros): the
    kernel of a block-diagonal matrix is the sum of its blocks' kernels, and its singular values are theirs,
    so the tolerance is the same as with one SVD of the whole (on the 72-part creature, 60 blocks of at most
    73 rows and columns instead of one SVD of 708 x 1280: 7.6 s). A column that Pi does not read is a block of
    its own, in the kernel."""
    M = sp.csr_matrix(Pi, dtype=float)
    n_z, N = M.shape
    mask = np.zeros(N, dtype=bool)
    if fixed is not None:
        fx = np.asarray(fixed)
        if fx.dtype == bool:
            mask[:] = fx
        else:
            mask[fx.astype(np.int64)] = True
    free = np.flatnonzero(~mask)
    if free.size == 0:
        return np.zeros((N, 0))
    F = sp.csr_matrix(M[:, free])
    graph = sp.bmat([[None, F], [F.T, None]], format="csr")  # rows, then free columns, as one graph's nodes
    n_blocks, label = connected_components(graph, directed=False)
    row_label, col_label = label[:n_z], label[n_z:]
    blocks, largest = [], 0.0
    for b in range(n_blocks):
        rows, cols = np.flatnonzero(row_label == b), np.flatnonzero(col_label == b)
        if cols.size == 0:
            continue
        if rows.size == 0:
            blocks.append((cols, np.zeros(0), np.eye(cols.size)))
            continue
        _, sv, Vt = np.linalg.svd(F[rows][:, cols].toarray(), full_matrices=True)
        blocks.append((cols, sv, Vt))
        largest = max(largest, float(sv[0]))
    tol = KERNEL_TOLERANCE * (largest if largest > 0 else 1.0)
    parts = []
    for cols, sv, Vt in blocks:
        r = int(np.count_nonzero(sv > tol))
        Kb = np.zeros((N, cols.size - r))
        Kb[free[cols]] = Vt[r:].T
        parts.append(Kb)
    return np.concatenate(parts, axis=1) if parts else np.zeros((N, 0))


def kernel_complement(A: sp.csr_matrix, Pi: sp.csr_matrix | None = None, K: np.ndarray | None = None) -> np.ndarray:
    """Dense scalar (N, N) ``A K (K^T A K)^+ K^T A``: the part of the error form ``q^T A q`` that motions in the
    kernel ``K`` of ``Pi`` can remove.

    For control points q with coefficients ``z = Pi q`` the own error ``q^T A q`` splits into what the best
    surface for z still leaves (the NURBS cannot follow every polynomial motion exactly: a quadratic motion of a
    rational circle is not a rational quadratic with the same weights) and what a surface mode adds on top.
    The first part depends on z alone, so penalising it stiffens the fits by kappa (measured on a refined
    cylinder: the tip moved 1.9 points over kappa = 1 ... 100). This form is the second part only: it is zero for
    the best surface of every z, so it exerts no force on the fits, and it is positive on every surface mode
    that the own error sees (``K^T A K`` positive definite). K: the kernel basis, when already computed
    (:func:`kernel_basis` of ``Pi``).
    """
    if K is None:
        K = kernel_basis(Pi)
    if K.shape[1] == 0:
        return np.zeros(A.shape)
    AK = np.asarray(A @ K)
    S = K.T @ AK
    return AK @ np.linalg.pinv(0.5 * (S + S.T), rcond=1e-12, hermitian=True) @ AK.T
