"""The deformation map ``x(X) = Gamma(X) Z`` and its gradient ``F(X) = G(X) Z`` (docs/design.md section 9).

With blending weights ``w_p`` and the fits of :mod:`.fitting`::

    x(X) = sum_p w_p(X) [M_p(xi_p) c_p + t_o(p)],           xi_p = (X - Xbar_o(p)) / l_p
    F(X) = sum_p [w_p dM_p/dX c_p + (M_p c_p + t_o(p)) (x) grad w_p]

The coordinates decouple, so both operators are scalar sparse matrices acting
on the coefficient rows ``Z`` (n_z, 3) of :class:`~.fitting.Fit`:

* ``Gamma`` (k, n_z): ``x = Gamma @ Z`` (k, 3)
* ``G`` (3k, n_z), derivative-major: row ``d k + i`` is ``d/dX_d`` at point ``i``, so
  ``(G @ Z)[d k + i, c] = d x_c / d X_d`` and ``F = (G @ Z).reshape(3, k, 3).transpose(1, 2, 0)``.
  The three blocks ``G[d k:(d + 1) k]`` share ``Gamma``'s sparsity pattern.

:func:`expand_gamma` and :func:`expand_gradient` give the same operators on flattened
vectors (``q.reshape(-1)``, row-major x, y, z) for code that wants them:
``Gamma_full`` (3k, 3 n_z) and ``G_full`` (9k, 3 n_z) with ``F.reshape(-1) = G_full @ Z.reshape(-1)``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .fitting import Fit, monomial_derivative, monomials
from .weights import BlendingWeights


class _Pattern:
    """The CSR pattern shared by ``Gamma`` and each block ``d/dX_d`` of ``G`` (one row per point).

    Row i holds, for each of its (point, part) pairs in part order, the ``nm``
    coefficient columns of the part, then one column per distinct origin of
    those parts (origin columns follow every coefficient column, so rows are sorted).
    """

    def __init__(self, fit: Fit, weights: BlendingWeights):
        W = weights.values
        k = W.shape[0]
        nm = fit.n_monomials
        self.k, self.nm = k, nm
        self.rows = weights.rows()
        self.part = W.indices.astype(np.int64)
        h = self.part.shape[0]
        origin = fit.part_origin[self.part]
        pairs_row = np.diff(W.indptr)
        # distinct (row, origin) entries
        key = self.rows * max(fit.n_origins, 1) + origin
        ukey, self.inverse = np.unique(key, return_inverse=True)
        self.inverse = self.inverse.reshape(-1)
        urow = ukey // max(fit.n_origins, 1)
        uorig = ukey % max(fit.n_origins, 1)
        n_orig_row = np.bincount(urow, minlength=k)
        n_coef_row = nm * pairs_row
        nnz_row = n_coef_row + n_orig_row
        self.nnz_row = nnz_row
        indptr = np.zeros(k + 1, dtype=np.int64)
        np.cumsum(nnz_row, out=indptr[1:])
        self.indptr = indptr
        rank_pair = np.arange(h) - W.indptr[:-1][self.rows]
        coef_pos = (indptr[self.rows] + nm * rank_pair)[:, None] + np.arange(nm)  # (h, nm) local positions
        first_u = np.searchsorted(urow, np.arange(k))
        orig_pos = indptr[urow] + n_coef_row[urow] + (np.arange(ukey.size) - first_u[urow])
        self.coef_pos = coef_pos.reshape(-1)
        self.orig_pos = orig_pos
        indices = np.empty(int(indptr[-1]), dtype=np.int32)
        indices[self.coef_pos] = (self.part[:, None] * nm + np.arange(nm)).reshape(-1)
        indices[orig_pos] = fit.n_parts * nm + uorig
        self.indices = indices
        self.n_cols = fit.n_coefficients
        self.n_unique = ukey.size

    def data(self, coef: np.ndarray, orig: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(nnz,) values in this pattern from per-pair coefficient values (h, nm) and origin values (h,)
        (summed over the parts that share an origin); written into ``out`` (nnz,) when given."""
        data = np.empty(self.indices.shape[0]) if out is None else out
        data[self.coef_pos] = coef.reshape(-1)
        data[self.orig_pos] = np.bincount(self.inverse, weights=orig, minlength=self.n_unique)
        return data

    def matrix(self, coef: np.ndarray, orig: np.ndarray) -> sp.csr_matrix:
        """(k, n_z) with this pattern (see :meth:`data`)."""
        return sp.csr_matrix((self.data(coef, orig), self.indices, self.indptr), shape=(self.k, self.n_cols))

    def stacked(self, data: np.ndarray, n: int) -> sp.csr_matrix:
        """(n k, n_z): the pattern repeated n times, with the values data (n nnz,) of the blocks one after
        the other (each as :meth:`data` writes it)."""
        nnz = self.indices.shape[0]
        indptr = np.concatenate([self.indptr[:-1] + b * nnz for b in range(n)] + [[n * nnz]])
        return sp.csr_matrix((data, np.tile(self.indices, n), indptr), shape=(n * self.k, self.n_cols))


def operators(fit: Fit, weights: BlendingWeights, X: np.ndarray, *, gradient: bool = True,
              weight_gradients: bool = True) -> tuple[sp.csr_matrix, sp.csr_matrix | None]:
    """``(Gamma (k, n_z), G (3k, n_z) or None)`` at rest points X (k, 3) with weights there.

    weight_gradients: include the ``(M c + t) (x) grad w`` terms of F (needs
    ``weights.gradients``); False drops them, as the paper does.
    """
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    pat = _Pattern(fit, weights)
    w = weights.values.data
    xi = fit.local_coordinates(pat.part, X[pat.rows])
    M = monomials(xi, fit.order)  # (h, nm)
    Gam = pat.matrix(w[:, None] * M, w)
    if not gradient:
        return Gam, None
    gw = None
    if weight_gradients:
        if weights.gradients is None:
            raise ValueError("weight_gradients=True needs weights computed with gradients")
        gw = weights.gradients
    inv_l = 1.0 / fit.lengths[pat.part]
    nnz = pat.indices.shape[0]
    data = np.empty(3 * nnz)  # the three blocks d/dX_d, written in place (no concatenation)
    for d in range(3):
        vals = (w * inv_l)[:, None] * monomial_derivative(xi, fit.order, d)
        if gw is not None:
            vals += M * gw[:, d][:, None]
        pat.data(vals, gw[:, d] if gw is not None else np.zeros(w.shape[0]), out=data[d * nnz:(d + 1) * nnz])
    return Gam, pat.stacked(data, 3)


def gamma_matrix(fit: Fit, weights: BlendingWeights, X: np.ndarray) -> sp.csr_matrix:
    """(k, n_z) CSR ``Gamma`` at rest points X (k, 3): ``x = Gamma @ (Pi @ q)``."""
    return operators(fit, weights, X, gradient=False)[0]


def gradient_matrix(fit: Fit, weights: BlendingWeights, X: np.ndarray, *, weight_gradients: bool = True) -> sp.csr_matrix:
    """(3k, n_z) CSR ``G`` at rest points X (k, 3): row ``d k + i`` gives ``d x / d X_d`` at point i.

    weight_gradients: include the ``(M c + t) (x) grad w`` terms (needs ``weights.gradients``);
    False drops them, as the paper does.
    """
    return operators(fit, weights, X, weight_gradients=weight_gradients)[1]


def positions(Gamma: sp.csr_matrix, Z: np.ndarray) -> np.ndarray:
    """(k, 3) deformed positions from ``Gamma`` (k, n_z) and coefficients Z (n_z, 3)."""
    return np.asarray(Gamma @ Z)


def gradients(G: sp.csr_matrix, Z: np.ndarray) -> np.ndarray:
    """(k, 3, 3) deformation gradients ``F[i, c, d] = d x_c / d X_d`` from ``G`` (3k, n_z) and Z (n_z, 3)."""
    k = G.shape[0] // 3
    return np.ascontiguousarray(np.asarray(G @ Z).reshape(3, k, 3).transpose(1, 2, 0))


def expand_gamma(Gamma: sp.csr_matrix) -> sp.csr_matrix:
    """(3k, 3 n_z) ``Gamma (x) I3``: ``x.reshape(-1) = Gamma_full @ Z.reshape(-1)``."""
    return sp.kron(Gamma, sp.identity(3, format="csr"), format="csr")


def expand_gradient(G: sp.csr_matrix) -> sp.csr_matrix:
    """(9k, 3 n_z) operator with ``F.reshape(-1) = G_full @ Z.reshape(-1)`` (F row-major (k, 3, 3)).

    Entry ``G_full[9 i + 3 c + d, 3 r + c] = G[d k + i, r]``.
    """
    k = G.shape[0] // 3
    Gc = G.tocoo()
    d, i = np.divmod(Gc.row, k)
    rows, cols, vals = [], [], []
    for c in range(3):
        rows.append(9 * i + 3 * c + d)
        cols.append(3 * Gc.col + c)
        vals.append(Gc.data)
    return sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(3 * G.shape[0], 3 * G.shape[1]),
    ).tocsr()
