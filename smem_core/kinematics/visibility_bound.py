"""A cheap proof that :func:`~.visibility.reduce_to_visible` has nothing to remove.

The blind test of :mod:`.visibility` takes the smallest Rayleigh quotient ``z^T H z / z^T B z`` over the range
of each group's block of ``Pi``, with ``H = Gamma^T diag(v) Gamma`` summed over every quadrature point: a dense
Gram of ``Gamma`` (k, n_z) and a dense SVD of the block, most of the preprocessing's operators stage on large
models. Two facts make a lower bound cheap:

* ``H_S = Gamma_S^T diag(v_S) Gamma_S`` over a subset S of the points satisfies ``H_S <= H`` (the points left
  out add positive semidefinite terms), so every quotient with ``H_S`` is at most the one with ``H``
  (Courant-Fischer, the same ``B``);
* ``Pi`` is block diagonal over its connected blocks (a part's fit sees its own control points), so the range
  of a group's block is the direct sum of the blocks' ranges: small SVDs give it, the same subspace as the
  group's SVD wherever the singular values have a clear gap at the range tolerance.

When the bound clears the tolerance by :data:`MARGIN` in every group the full test cannot find a blind
direction, and the fit is returned unchanged without it; otherwise the full test runs as before.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

#: the bound must exceed the blind tolerance by this factor (room for the rounding of both computations)
MARGIN = 1e3

#: a singular value within this factor of the range threshold (either side) leaves the range ambiguous
GAP = 1e3

#: the subset S: every ``stride``-th point, the stride chosen to keep about this many points
SUBSET_POINTS = 16384


def block_range_basis(Pg: sp.csr_matrix, range_tolerance: float) -> np.ndarray | None:
    """(m, r) orthonormal basis of the range of Pg (m, n), from the SVDs of its connected blocks, keeping the
    singular values above ``range_tolerance`` times the largest; None when one lies within :data:`GAP` of
    that threshold (the range is not clear-cut) or Pg is zero."""
    Pg = sp.csr_matrix(Pg)
    m, n = Pg.shape
    pattern = sp.csr_matrix((np.ones(Pg.nnz), Pg.indices, Pg.indptr), shape=(m, n))
    _, labels = connected_components(sp.bmat([[None, pattern], [pattern.T, None]]), directed=False)
    row_label, col_label = labels[:m], labels[m:]
    pieces = []
    for b in np.unique(row_label):
        rows = np.flatnonzero(row_label == b)
        cols = np.flatnonzero(col_label == b)
        U, s, _ = np.linalg.svd(Pg[rows][:, cols].toarray(), full_matrices=False)
        pieces.append((rows, U, s))
    s0 = max((float(s[0]) for _, _, s in pieces if s.size), default=0.0)
    if s0 <= 0:
        return None
    threshold = range_tolerance * s0
    columns = []
    for rows, U, s in pieces:
        if np.any((s > threshold / GAP) & (s < threshold * GAP)):
            return None
        keep = s > threshold
        block = np.zeros((m, int(keep.sum())))
        block[rows] = U[:, keep]
        columns.append(block)
    return np.hstack(columns) if columns else np.zeros((m, 0))


def smallest_quotient(H: np.ndarray, B: np.ndarray) -> float:
    """Smallest eigenvalue of ``H x = lam B x`` (r, r) on the space where B is positive, as
    :func:`~.visibility._generalized_eigh` takes it (+inf when that space is empty)."""
    eb, Vb = np.linalg.eigh(B)
    keep = eb > 1e-14 * (eb.max() if eb.size else 0.0)
    if not np.any(keep):
        return float("inf")
    T = Vb[:, keep] / np.sqrt(eb[keep])
    return float(np.linalg.eigvalsh(T.T @ H @ T)[0])


def nothing_blind(Pi: sp.csr_matrix, Gamma: sp.csr_matrix, volumes: np.ndarray, B: sp.csr_matrix,
                  groups: list[tuple[np.ndarray, np.ndarray]], *, tolerance: float, range_tolerance: float,
                  gram) -> bool:
    """True when no group has a direction of range(Pi) with quotient below ``tolerance`` (proved with the
    bound of the module docs). Pi (n_z, n), Gamma (k, n_z), volumes (k,), B (n_z, n_z); groups: (rows, cols)
    of each group's block of Pi; gram(A, w) the dense ``A^T diag(w) A`` of :mod:`.visibility`."""
    k = Gamma.shape[0]
    stride = max(1, -(-k // SUBSET_POINTS))
    H = None
    for rows, cols in groups:
        Pg = Pi[rows][:, cols]
        if Pg.shape[0] == 0 or Pg.shape[1] == 0 or Pg.nnz == 0:
            continue
        Ur = block_range_basis(Pg, range_tolerance)
        if Ur is None:
            return False
        if Ur.shape[1] == 0:
            continue
        if H is None:
            H = gram(sp.csr_matrix(Gamma[::stride]), np.asarray(volumes, dtype=float)[::stride])
        Hr = Ur.T @ (H[np.ix_(rows, rows)] @ Ur)
        Br = Ur.T @ (B[rows][:, rows] @ Ur)
        if smallest_quotient(0.5 * (Hr + Hr.T), 0.5 * (Br + Br.T)) < MARGIN * tolerance:
            return False
    return True
