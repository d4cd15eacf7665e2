"""B-spline basis functions and their derivatives, vectorised over parameters.

Piegl & Tiller, *The NURBS Book* (2nd ed.), algorithms A2.1 (FindSpan) and
A2.3 (DersBasisFuns), with every scalar of the book replaced by an array over
``m`` parameters. Knot vectors are clamped (open); ``n_ctrl`` is the number of
control points, so ``len(knots) == n_ctrl + degree + 1``.
"""
from __future__ import annotations

import numpy as np


def find_spans(knots: np.ndarray, degree: int, n_ctrl: int, u: np.ndarray) -> np.ndarray:
    """(m,) knot span index ``i`` with ``knots[i] <= u < knots[i+1]`` for each parameter.

    The span index lies in ``[degree, n_ctrl - 1]``; parameters outside the
    domain are taken to the first / last span, and the parameter at the end of
    the domain belongs to the last non-empty span (A2.1).
    """
    knots = np.asarray(knots, dtype=float)
    u = np.asarray(u, dtype=float)
    n = n_ctrl - 1
    spans = np.searchsorted(knots, u, side="right") - 1
    spans = np.clip(spans, degree, n)
    # u == knots[n+1] (end of domain) and beyond: last span whose start is below the end
    last = int(np.searchsorted(knots, knots[n + 1], side="left")) - 1
    return np.where(u >= knots[n + 1], last, spans).astype(np.int64)


def basis_derivatives(knots: np.ndarray, degree: int, spans: np.ndarray, u: np.ndarray, n_deriv: int) -> np.ndarray:
    """(m, n_deriv + 1, degree + 1) non-zero basis functions and their derivatives.

    ``out[s, k, r]`` is the ``k``-th derivative of ``N_{spans[s] - degree + r, degree}``
    at ``u[s]`` (A2.3). Derivatives of order above ``degree`` are zero.
    """
    knots = np.asarray(knots, dtype=float)
    u = np.asarray(u, dtype=float)
    spans = np.asarray(spans, dtype=np.int64)
    p = int(degree)
    m = u.shape[0]
    # the parameter axis last: every step of the book works on contiguous (m,) rows
    ndu = np.zeros((p + 1, p + 1, m))
    ndu[0, 0] = 1.0
    left = np.zeros((p + 1, m))
    right = np.zeros((p + 1, m))
    for j in range(1, p + 1):
        left[j] = u - knots[spans + 1 - j]
        right[j] = knots[spans + j] - u
        saved = np.zeros(m)
        for r in range(j):
            ndu[j, r] = right[r + 1] + left[j - r]  # knot differences (lower triangle)
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp  # basis functions (upper triangle)
            saved = left[j - r] * temp
        ndu[j, j] = saved

    ders = np.zeros((n_deriv + 1, p + 1, m))
    ders[0] = ndu[:, p]
    nd = min(n_deriv, p)
    for r in range(p + 1):
        a = np.zeros((2, p + 1, m))
        a[0, 0] = 1.0
        s1, s2 = 0, 1
        for k in range(1, nd + 1):
            d = np.zeros(m)
            rk, pk = r - k, p - k
            if r >= k:
                a[s2, 0] = a[s1, 0] / ndu[pk + 1, rk]
                d += a[s2, 0] * ndu[rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = k - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2, j] = (a[s1, j] - a[s1, j - 1]) / ndu[pk + 1, rk + j]
                d += a[s2, j] * ndu[rk + j, pk]
            if r <= pk:
                a[s2, k] = -a[s1, k - 1] / ndu[pk + 1, r]
                d += a[s2, k] * ndu[r, pk]
            ders[k, r] = d
            s1, s2 = s2, s1
    factor = float(p)
    for k in range(1, nd + 1):
        ders[k] *= factor
        factor *= p - k
    return ders.transpose(2, 0, 1)  # (m, n_deriv + 1, p + 1), a view


def distinct_spans(knots: np.ndarray) -> np.ndarray:
    """(s, 2) the non-empty knot intervals ``[knots[i], knots[i+1]]`` in increasing order."""
    uniq = np.unique(np.asarray(knots, dtype=float))
    return np.stack([uniq[:-1], uniq[1:]], axis=1)
