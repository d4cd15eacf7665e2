"""Sparse blending weights and the math shared by every weighting scheme (docs/design.md section 6).

Shapes: ``k`` points, ``P`` parts, ``h`` (point, part) pairs within reach of
each other (the pairs a weighting scheme looked at). Lengths are in model
units, so distance weights are dimensionless and their gradients are in
1/length.

A weighting scheme produces, per pair, a distance weight ``theta`` in [0, 1]
and its gradient; :func:`blend` turns these into blending weights
``w = theta / sum(theta)`` (the closed-form solution of the paper's QP),
drops small weights, renormalises, and handles the points where every
``theta`` vanishes (fallback to the nearest part).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class BlendingWeights:
    """Blending weights ``w_p(X_k)`` of ``k`` points and ``P`` parts, stored sparse.

    values:    (k, P) CSR with sorted column indices; every row sums to one, entries in (0, 1]
    gradients: (nnz, 3) ``grad w_p(X_k)`` [1/length] aligned with ``values.data``
               (entry ``values.data[i]`` has gradient ``gradients[i]``), or None when not computed
    cutoff:    the cutoff distance ``alpha`` the weights were computed with [length]
    fallback:  (k,) True where every distance weight vanished and the nearest part got weight one
    """

    values: sp.csr_matrix
    gradients: np.ndarray | None
    cutoff: float
    fallback: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def n_points(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_parts(self) -> int:
        return int(self.values.shape[1])

    def rows(self) -> np.ndarray:
        """(nnz,) point index of every stored entry."""
        return np.repeat(np.arange(self.n_points), np.diff(self.values.indptr))

    def gradient_matrix(self, axis: int) -> sp.csr_matrix:
        """(k, P) CSR of ``d w_p / d X_axis`` [1/length] (same pattern as :attr:`values`)."""
        if self.gradients is None:
            raise ValueError("these weights were computed without gradients")
        v = self.values
        return sp.csr_matrix((self.gradients[:, axis].copy(), v.indices.copy(), v.indptr.copy()), shape=v.shape)

    def dense(self) -> np.ndarray:
        """(k, P) dense weights (for small problems and tests)."""
        return self.values.toarray()

    def dense_gradients(self) -> np.ndarray:
        """(k, P, 3) dense weight gradients (for small problems and tests)."""
        return np.stack([self.gradient_matrix(a).toarray() for a in range(3)], axis=2)

    def nonzero_fraction(self) -> float:
        """nnz / (k P): the fraction of stored (non-zero) weights."""
        k, P = self.values.shape
        return float(self.values.nnz) / max(k * P, 1)

    def part_coverage(self) -> np.ndarray:
        """(P,) sum over points of each part's weight (zero: the part moves no point)."""
        return np.asarray(self.values.sum(axis=0)).reshape(-1)

    def report(self) -> dict:
        """JSON-ready summary: sparsity, fallback count, cutoff."""
        k, P = self.values.shape
        per_point = np.diff(self.values.indptr)
        out = {
            "points": int(k),
            "parts": int(P),
            "nonzeros": int(self.values.nnz),
            "nonzero_fraction": self.nonzero_fraction(),
            "parts_per_point_mean": float(per_point.mean()) if k else 0.0,
            "parts_per_point_max": int(per_point.max()) if k else 0,
            "fallback_points": int(np.count_nonzero(self.fallback)),
            "cutoff": float(self.cutoff),
        }
        out.update(self.info)
        return out


# --------------------------------------------------------------------------- ramps
def smooth_min(a: np.ndarray, b: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """C1 smooth minimum of ``a`` (array, may be +inf) and the scalar ``b``, and its derivative in ``a``.

    Polynomial blend over the band ``|a - b| < width``:
    ``m = min(a, b) - (width - |a - b|)^2 / (4 width)``; outside the band ``m = min(a, b)``.
    ``dm/da = (width - (a - b)) / (2 width)`` inside, 1 or 0 outside. ``m >= min(a, b) - width / 4``.
    """
    a = np.asarray(a, dtype=float)
    if width <= 0:
        return np.minimum(a, b), (a < b).astype(float)
    delta = a - b  # +inf where a is inf
    band = np.abs(delta) < width
    dl = np.where(band, delta, 0.0)
    m = np.where(band, np.minimum(a, b) - (width - np.abs(dl)) ** 2 / (4.0 * width), np.minimum(a, b))
    dm = np.where(band, (width - dl) / (2.0 * width), (delta < 0).astype(float))
    return m, dm


def ramp_linear(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's ramp ``theta = clamp(1 - t, 0, 1)`` of ``t = d / min(h, alpha) >= 0``, and ``dtheta/dt``."""
    inside = t < 1.0
    return np.where(inside, 1.0 - t, 0.0), np.where(inside, -1.0, 0.0)


def ramp_smoothstep(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``theta = 1 - smoothstep(t) = (1 - t)^2 (1 + 2 t)`` on [0, 1], 0 beyond; C1 at ``t = 1``."""
    inside = t < 1.0
    tc = np.where(inside, t, 1.0)
    return np.where(inside, (1.0 - tc) ** 2 * (1.0 + 2.0 * tc), 0.0), np.where(inside, -6.0 * tc * (1.0 - tc), 0.0)


RAMPS = {"linear": ramp_linear, "smoothstep": ramp_smoothstep}


def distance_weights(
    d: np.ndarray,
    grad_d: np.ndarray,
    h: np.ndarray,
    grad_h: np.ndarray,
    alpha: float,
    *,
    ramp: str = "linear",
    smooth_width: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Distance weights ``theta = ramp(d / m)``, ``m = min(h, alpha)`` (or its smooth minimum), per pair.

    d: (h,) distances to the closest point [length]; grad_d (h, 3).
    h: (h,) distances along the ray to the first other part [length], +inf where none; grad_h (h, 3)
       (ignored where h is inf).
    alpha: cutoff [length]. smooth_width: band of the smooth minimum as a fraction of alpha
    (0: the plain ``min``). Returns theta (h,) and grad theta (h, 3) [1/length].
    """
    m, dm_dh = smooth_min(h, float(alpha), float(smooth_width) * float(alpha))
    finite = np.isfinite(h)
    dm_dh = np.where(finite, dm_dh, 0.0)
    grad_m = dm_dh[:, None] * np.where(finite[:, None], grad_h, 0.0)
    m_safe = np.where(m > 0, m, np.inf)
    t = np.where(m > 0, d / m_safe, np.inf)
    theta, dtheta_dt = RAMPS[ramp](t)
    grad_t = grad_d / m_safe[:, None] - (d / m_safe**2)[:, None] * grad_m
    grad_theta = dtheta_dt[:, None] * np.where(np.isfinite(t)[:, None], grad_t, 0.0)
    return theta, grad_theta


# --------------------------------------------------------------------------- blending
def _pair_order(point: np.ndarray, part: np.ndarray) -> np.ndarray:
    return np.lexsort((part, point))


def _csr(k: int, P: int, point: np.ndarray, part: np.ndarray, data: np.ndarray) -> sp.csr_matrix:
    """CSR from pairs already sorted by (point, part) without duplicates."""
    indptr = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(np.bincount(point, minlength=k), out=indptr[1:])
    return sp.csr_matrix((data, part.astype(np.int32), indptr), shape=(k, P))


def normalise_closed_form(
    k: int, point: np.ndarray, theta: np.ndarray, grad_theta: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """``w = theta / S`` with ``S = sum_p theta_p`` per point, and ``grad w = (grad theta - w grad S) / S``.

    point: (h,) point index of each pair. Returns w (h,), grad w (h, 3) or None, and S (k,).
    Pairs of points with ``S = 0`` get ``w = 0``.
    """
    S = np.bincount(point, weights=theta, minlength=k)
    Sp = S[point]
    safe = np.where(Sp > 0, Sp, 1.0)
    w = np.where(Sp > 0, theta / safe, 0.0)
    if grad_theta is None:
        return w, None, S
    gS = np.stack([np.bincount(point, weights=grad_theta[:, a], minlength=k) for a in range(3)], axis=1)
    gw = (grad_theta - w[:, None] * gS[point]) / safe[:, None]
    gw[Sp <= 0] = 0.0
    return w, gw, S


def drop_small(
    k: int, point: np.ndarray, w: np.ndarray, grad_w: np.ndarray | None, threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Drop weights below ``threshold`` and renormalise the rest of each point to sum one.

    Returns ``keep`` (h,) mask, renormalised weights (h,) and gradients (the
    quotient rule of ``w / sum_kept w``), both zero on dropped pairs.
    """
    keep = w >= threshold
    kept = np.where(keep, w, 0.0)
    S = np.bincount(point, weights=kept, minlength=k)
    Sp = S[point]
    safe = np.where(Sp > 0, Sp, 1.0)
    out = np.where(keep & (Sp > 0), kept / safe, 0.0)
    if grad_w is None:
        return keep & (Sp > 0), out, None
    g = np.where(keep[:, None], grad_w, 0.0)
    gS = np.stack([np.bincount(point, weights=g[:, a], minlength=k) for a in range(3)], axis=1)
    gout = (g - out[:, None] * gS[point]) / safe[:, None]
    gout[~keep | (Sp <= 0)] = 0.0
    return keep & (Sp > 0), out, gout


def blend(
    n_points: int,
    n_parts: int,
    point: np.ndarray,
    part: np.ndarray,
    w: np.ndarray,
    grad_w: np.ndarray | None,
    nearest_part,
    *,
    threshold: float,
    cutoff: float,
    info: dict | None = None,
) -> BlendingWeights:
    """Assemble :class:`BlendingWeights` from normalised pair weights.

    point, part: (h,) pair indices (any order, no duplicate pair); w (h,) weights that
    sum to one per point or are all zero on a point (those points fall back
    to their nearest part with weight one and zero gradient); grad_w (h, 3) or None.
    nearest_part: (k,) the nearest part of every point, or a function of an index array
    (f,) returning the nearest parts (f,) of those points (called only for fallback points).
    ``threshold``: weights below it are dropped and the rest renormalised.
    """
    k, P = int(n_points), int(n_parts)
    point = np.asarray(point, dtype=np.int64)
    part = np.asarray(part, dtype=np.int64)
    keep, w, grad_w = drop_small(k, point, w, grad_w, threshold)
    has = np.bincount(point[keep], minlength=k) > 0
    fallback = ~has
    fb = np.flatnonzero(fallback)
    pt = np.concatenate([point[keep], fb])
    if callable(nearest_part):
        fb_parts = np.asarray(nearest_part(fb), dtype=np.int64).reshape(-1) if fb.size else np.zeros(0, np.int64)
    else:
        fb_parts = np.asarray(nearest_part, dtype=np.int64)[fb]
    pa = np.concatenate([part[keep], fb_parts])
    val = np.concatenate([w[keep], np.ones(fb.size)])
    order = _pair_order(pt, pa)
    pt, pa, val = pt[order], pa[order], val[order]
    values = _csr(k, P, pt, pa, val)
    grads = None
    if grad_w is not None:
        grads = np.concatenate([grad_w[keep], np.zeros((fb.size, 3))])[order]
    return BlendingWeights(values=values, gradients=grads, cutoff=float(cutoff), fallback=fallback,
                           info=dict(info or {}))


def nonzero_fraction_after(n_points: int, n_parts: int, point: np.ndarray, w: np.ndarray, threshold: float) -> float:
    """nnz / (k P) of the weights :func:`blend` would store (each fallback point stores one)."""
    keep, _, _ = drop_small(n_points, point, w, None, threshold)
    has = np.bincount(point[keep], minlength=n_points) > 0
    return (np.count_nonzero(keep) + np.count_nonzero(~has)) / max(n_points * n_parts, 1)
