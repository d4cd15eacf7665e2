"""The elastic energy ``V(q) = sum_k v_k psi(F_k)`` over quadrature points (docs/design.md section 10.3).

The deformation gradients are linear in the DOFs: ``vec(F) = Fop q + f0``
with ``Fop`` (9k, n) sparse and ``f0`` (9k,), row ``9 p + 3 i + j`` giving
``F_p[i, j]`` (row-major). Then::

    V      = sum_p v_p psi(F_p)
    grad V = Fop^T (v_p vec(P_p))_p
    hess V = Fop^T blockdiag(v_p dP/dF_p) Fop

Each material evaluates all of its points in one kernel launch
(:func:`smem_core.kernels.materials.evaluate`). The block diagonal B is a
BSR matrix of 9x9 blocks, and ``Fop`` is kept as BSR with 9x3 blocks (a point
times a control point) when n is a multiple of 3, so ``Fop^T @ (B @ Fop)`` is
a product of block matrices, converted to CSR at the end; on 2e4 points with
45 DOFs each that is 2-2.5 times faster than the same products in CSR
(``benchmarks/bench_materials.py`` measures both).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.sparse as sp

from ..kernels.materials import PointValues, allocate, evaluate
from ..timing import stage
from .base import Energy


class MaterialDomainError(ValueError):
    """The DOFs put quadrature points where their material is not defined (e.g. ``det F <= 0``)."""


@stage("hessian_assembly")
def project_psd(A: np.ndarray) -> np.ndarray:
    """Nearest positive semi-definite matrices of symmetric blocks A (k, m, m), in the Frobenius norm.

    Vectorised ``numpy.linalg.eigh``, negative eigenvalues set to zero; blocks
    that are already PSD are returned unchanged (bit for bit).
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise ValueError(f"project_psd needs (k, m, m) blocks, got shape {A.shape}")
    out = A.copy()
    if A.shape[0] == 0:
        return out
    S = 0.5 * (A + A.transpose(0, 2, 1))
    w, V = np.linalg.eigh(S)
    neg = w[:, 0] < 0.0
    if neg.any():
        wn, Vn = np.maximum(w[neg], 0.0), V[neg]
        out[neg] = np.einsum("kij,kj,klj->kil", Vn, wn, Vn)
    return out


class ElasticEnergy(Energy):
    """Hyperelastic energy of k quadrature points whose deformation gradients are linear in q.

    Fop: (9k, n) sparse map from the DOFs to the row-major deformation gradients.
    volumes: (k,) rest volume of each point (quadrature weight) [length^3].
    assignments: ``[(material, point_indices), ...]``; every point in exactly one.
    f0: (9k,) constant part of vec(F) (default 0).
    """

    def __init__(self, Fop, volumes: np.ndarray, assignments: Sequence[tuple], f0: np.ndarray | None = None):
        self.volumes = np.asarray(volumes, dtype=float).reshape(-1)
        k = self.volumes.shape[0]
        Fop = sp.csr_matrix(Fop, dtype=float)
        if Fop.shape[0] != 9 * k:
            raise ValueError(f"Fop has {Fop.shape[0]} rows; 9 per point needs {9 * k} for {k} volumes")
        self.Fop = Fop
        self.FopT = Fop.T.tocsr()
        if Fop.shape[1] % 3 == 0:  # block form for the Hessian products
            self._Fb = sp.bsr_matrix(Fop, blocksize=(9, 3))
            self._FbT = self._Fb.T.tobsr(blocksize=(3, 9))
        else:
            self._Fb, self._FbT = Fop, self.FopT
        self.f0 = np.zeros(9 * k) if f0 is None else np.asarray(f0, dtype=float).reshape(-1)
        if self.f0.shape != (9 * k,):
            raise ValueError(f"f0 has shape {self.f0.shape}, expected ({9 * k},)")
        seen = np.zeros(k, dtype=np.int64)
        self.assignments = []
        for material, idx in assignments:
            idx = np.asarray(idx, dtype=np.int64).reshape(-1)
            if idx.size and (idx.min() < 0 or idx.max() >= k):
                raise ValueError(f"point indices of {material!r} out of range [0, {k})")
            np.add.at(seen, idx, 1)
            self.assignments.append((material, idx.astype(np.int32)))
        if np.any(seen != 1):
            none, many = np.flatnonzero(seen == 0), np.flatnonzero(seen > 1)
            raise ValueError(f"every point needs exactly one material: {none.size} unassigned "
                             f"(first {none[:5].tolist()}), {many.size} assigned twice (first {many[:5].tolist()})")
        self._cache_q: np.ndarray | None = None
        self._cache_order = -1
        self._cache: PointValues | None = None

    @property
    def n_points(self) -> int:
        return self.volumes.shape[0]

    @property
    def n_dofs(self) -> int:
        return self.Fop.shape[1]

    @property
    def has_constant_hessian(self) -> bool:  # type: ignore[override]
        """True when every material is quadratic in F (``constant_tangent``), e.g. all linear."""
        return all(type(m).constant_tangent for m, _ in self.assignments)

    # per point ---------------------------------------------------------------------
    def deformation_gradients(self, q: np.ndarray) -> np.ndarray:
        """(k, 3, 3) deformation gradients at q."""
        return (self.Fop @ np.asarray(q, dtype=float) + self.f0).reshape(-1, 3, 3)

    def _evaluate(self, q: np.ndarray, order: int) -> PointValues:
        q = np.asarray(q, dtype=float)
        if self._cache is not None and self._cache_order >= order and np.array_equal(q, self._cache_q):
            return self._cache
        F = self.deformation_gradients(q)
        out = allocate(self.n_points, order)
        for material, idx in self.assignments:
            evaluate(material, F, order=order, points=idx, out=out)
        self._cache_q, self._cache_order, self._cache = q.copy(), order, out
        return out

    def per_point(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(psi (k,), P (k, 3, 3), dPdF (k, 9, 9))`` at q; psi is +inf (P, dPdF zero) where invalid."""
        r = self._evaluate(q, 2)
        return r.psi, r.P, r.dPdF

    def _require_valid(self, r: PointValues) -> None:
        if not r.valid.all():
            bad = np.flatnonzero(~r.valid)
            raise MaterialDomainError(
                f"{bad.size} of {r.valid.size} quadrature points are outside their material's domain "
                f"(e.g. det F <= 0 for neo-Hookean; first points {bad[:5].tolist()}): the energy is +inf "
                "there and has no gradient")

    # Energy ------------------------------------------------------------------------
    def value(self, q: np.ndarray) -> float:
        r = self._evaluate(q, 0)
        if not r.valid.all():
            return float("inf")
        return float(self.volumes @ r.psi)

    def gradient(self, q: np.ndarray) -> np.ndarray:
        r = self._evaluate(q, 1)
        self._require_valid(r)
        return self.FopT @ (self.volumes[:, None] * r.P.reshape(-1, 9)).reshape(-1)

    def hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        """``Fop^T blockdiag(v dP/dF) Fop``; ``project=True`` projects each 9x9 ``dP/dF`` onto the
        PSD cone first (:func:`project_psd`), which makes the sum PSD since ``v > 0``."""
        r = self._evaluate(q, 2)
        self._require_valid(r)
        D = project_psd(r.dPdF) if project else r.dPdF
        k = self.n_points
        blocks = self.volumes[:, None, None] * D
        B = sp.bsr_matrix((blocks, np.arange(k), np.arange(k + 1)), shape=(9 * k, 9 * k))
        return sp.csr_matrix(self._FbT @ (B @ self._Fb))
