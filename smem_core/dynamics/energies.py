"""The energy terms of the mechanics on the scalar operators of a :class:`Discretisation`.

:class:`ElasticTerm` is ``V = sum_k v_k psi(F_k)`` with ``F = G Pi Q`` (k points,
N control points, G (3k, n_z) and Pi (n_z, N) scalar): the same energy as
:class:`smem_core.energies.ElasticEnergy`, which expands ``G Pi`` to
(9k, 3N), but computed on the (N, 3) control points through the two factors
(about half the non-zeros of their product, and a third of the index traffic
of the expanded form), with the stiffness assembled densely by
:class:`~smem_core.dynamics.assembly.StencilAssembler`. The sparse Hessian
for large models comes from ``ElasticEnergy`` itself.

:class:`QuadraticTerm` is ``1/2 q^T (H (x) I3) q`` for a constant scalar
(N, N) matrix H (the coupling energy ``gamma eps(q)``).

All terms use the flat DOF vector q (3N,) of :mod:`smem_core.energies.base`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..energies.base import Energy
from ..energies.elastic import ElasticEnergy, MaterialDomainError, project_psd
from ..kernels.materials import PointValues, allocate, evaluate
from ..timing import stage
from .assembly import StencilAssembler


def kron3(H) -> sp.csr_matrix:
    """``H (x) I3`` as CSR: the scalar matrix acting on each of x, y, z of interleaved DOFs."""
    return sp.kron(sp.csr_matrix(H), sp.identity(3, format="csr"), format="csr")


class ElasticTerm(Energy):
    """Hyperelastic energy of the quadrature points.

    G: (3k, n_z) scalar gradient operator on the coefficients (row ``d k + i`` is d/dX_d at
    point i); Pi: (n_z, N) fitting operator (None: G acts on the control points directly);
    volumes: (k,); assignments: ``[(material, point_indices)]`` covering every point once.
    q0 (N, 3), optional: the rest control points, where ``F = I`` in exact arithmetic (every fit reproduces
    the identity map). The state's F is then ``I + G Pi (q - q0)``: the same in exact arithmetic, but the
    rest state is exactly stress-free and the strain's round-off is relative to the displacement, not to
    the absolute positions (``G Pi q`` cancels the positions down to the strain).
    """

    def __init__(self, G: sp.csr_matrix, Pi: sp.csr_matrix | None, volumes: np.ndarray,
                 assignments: Sequence[tuple], q0: np.ndarray | None = None):
        self.G = sp.csr_matrix(G, dtype=float)
        self.GT = self.G.T.tocsr()
        self.Pi = sp.csr_matrix(sp.identity(self.G.shape[1]) if Pi is None else Pi, dtype=float)
        self.PiT = self.Pi.T.tocsr()
        self.volumes = np.asarray(volumes, dtype=float).reshape(-1)
        self.k = self.volumes.shape[0]
        self.N = self.Pi.shape[1]
        if self.G.shape[0] != 3 * self.k or self.G.shape[1] != self.Pi.shape[0]:
            raise ValueError(f"G has shape {self.G.shape}, Pi {self.Pi.shape}: G needs 3 rows per point "
                             f"({3 * self.k}) and as many columns as Pi has rows")
        self._Dq: sp.csr_matrix | None = None
        self.q0 = None if q0 is None else np.asarray(q0, dtype=float).reshape(-1).copy()
        if self.q0 is not None and self.q0.size != 3 * self.N:
            raise ValueError(f"q0 has {self.q0.size} entries for {self.N} control points")
        seen = np.zeros(self.k, dtype=np.int64)
        self.assignments = []
        for m, idx in assignments:
            idx = np.asarray(idx, dtype=np.int64).reshape(-1)
            np.add.at(seen, idx, 1)
            self.assignments.append((m, idx.astype(np.int32)))
        if np.any(seen != 1):
            raise ValueError(f"every point needs exactly one material: {int(np.sum(seen == 0))} unassigned, "
                             f"{int(np.sum(seen > 1))} assigned more than once")
        self._cache_q: np.ndarray | None = None
        self._cache_order = -1
        self._cache: PointValues | None = None
        self._assemblers: dict[bytes, StencilAssembler] = {}
        self._sparse: ElasticEnergy | None = None

    @property
    def n_dofs(self) -> int:
        return 3 * self.N

    @property
    def has_constant_hessian(self) -> bool:  # type: ignore[override]
        return all(type(m).constant_tangent for m, _ in self.assignments)

    # ------------------------------------------------------------------ per point
    @stage("kinematics")
    def deformation_gradients(self, q: np.ndarray) -> np.ndarray:
        """(k, 3, 3) ``G Pi q`` as ``F[i, c, d]`` for flat DOFs q (linear in q: also the change of F along a
        direction q)."""
        D = self.G @ (self.Pi @ np.asarray(q, dtype=float).reshape(-1, 3))  # (3k, 3): [d k + i, c]
        return np.ascontiguousarray(D.reshape(3, self.k, 3).transpose(1, 2, 0))

    def state_gradients(self, q: np.ndarray) -> np.ndarray:
        """(k, 3, 3) deformation gradients of the state q (flat DOFs): ``I + G Pi (q - q0)`` where the rest
        state is known, else ``G Pi q``."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if self.q0 is None:
            return self.deformation_gradients(q)
        return self.deformation_gradients(q - self.q0) + np.eye(3)

    def evaluate(self, q: np.ndarray, order: int = 2) -> PointValues:
        """psi, P and (order 2) dP/dF at every point, one kernel launch per material; cached for the last q."""
        q = np.asarray(q, dtype=float)
        if self._cache is not None and self._cache_order >= order and np.array_equal(q, self._cache_q):
            return self._cache
        F = self.state_gradients(q)
        out = allocate(self.k, order)
        for m, idx in self.assignments:
            evaluate(m, F, order=order, points=idx, out=out)
        self._cache_q, self._cache_order, self._cache = q.copy(), order, out
        return out

    def per_point(self, q: np.ndarray):
        """``(psi (k,), P (k, 3, 3), dPdF (k, 9, 9))`` at q (psi +inf where a material is undefined)."""
        r = self.evaluate(q, 2)
        return r.psi, r.P, r.dPdF

    @staticmethod
    def _require_valid(r: PointValues) -> None:
        if not r.valid.all():
            bad = np.flatnonzero(~r.valid)
            raise MaterialDomainError(
                f"{bad.size} of {r.valid.size} quadrature points are outside their material's domain "
                f"(e.g. det F <= 0, an inverted point; first points {bad[:5].tolist()})")

    @stage("hessian_assembly")
    def tangents(self, q: np.ndarray, project: bool = False) -> np.ndarray:
        """(k, 9, 9) ``v_k dP/dF_k`` (each block projected onto the PSD cone when ``project``)."""
        r = self.evaluate(q, 2)
        self._require_valid(r)
        D = project_psd(r.dPdF) if project else r.dPdF
        return self.volumes[:, None, None] * D

    # ------------------------------------------------------------------ Energy
    @stage("energy_values")
    def value(self, q: np.ndarray) -> float:
        r = self.evaluate(q, 0)
        if not r.valid.all():
            return float("inf")
        return float(self.volumes @ r.psi)

    @stage("gradient_assembly")
    def gradient(self, q: np.ndarray) -> np.ndarray:
        r = self.evaluate(q, 1)
        self._require_valid(r)
        return self.stress_to_forces(self.volumes[:, None, None] * r.P)

    @stage("gradient_assembly")
    def stress_to_forces(self, S: np.ndarray) -> np.ndarray:
        """Flat ``sum_k G_k^T vec(S_k)`` for per-point 3x3 tensors S (k, 3, 3) (the adjoint of F(q))."""
        Pm = np.asarray(S).transpose(2, 0, 1).reshape(3 * self.k, 3)  # [d k + i, c] = S[i, c, d]
        return np.asarray(self.PiT @ (self.GT @ Pm)).reshape(-1)

    @stage("hessian_products")
    def apply_hessian(self, q: np.ndarray, x: np.ndarray, project: bool = False,
                      tangents: np.ndarray | None = None) -> np.ndarray:
        """``K(q) x`` without assembling K (x flat (3N,) or (3N, m))."""
        A = self.tangents(q, project) if tangents is None else tangents
        x = np.asarray(x, dtype=float)
        if x.ndim == 2:
            return np.stack([self.apply_hessian(q, x[:, j], project, A) for j in range(x.shape[1])], axis=1)
        dF = self.deformation_gradients(x).reshape(self.k, 9)
        dP = np.einsum("kij,kj->ki", A, dF).reshape(self.k, 3, 3)
        return self.stress_to_forces(dP)

    @property
    def Dq(self) -> sp.csr_matrix:
        """(3k, N) ``G Pi``, formed on first use."""
        if self._Dq is None:
            self._Dq = sp.csr_matrix(self.G @ self.Pi)
        return self._Dq

    def assembler(self, free: np.ndarray) -> StencilAssembler:
        """The (cached) dense assembler over the control points ``free``: on the fits' coefficients (G, then
        Pi) unless the one on ``G Pi`` needs fewer products (:meth:`StencilAssembler.cheaper`)."""
        free = np.asarray(free, dtype=np.int64)
        key = free.tobytes()
        a = self._assemblers.get(key)
        if a is None:
            a = self._assemblers[key] = StencilAssembler.cheaper(self.G, self.Pi, free, lambda: self.Dq)
        return a

    @stage("hessian_assembly")
    def dense_hessian(self, q: np.ndarray, free: np.ndarray, project: bool = False) -> np.ndarray:
        """(3n, 3n) dense Hessian over the DOFs of the control points ``free`` (n of them)."""
        return self.assembler(free).assemble(self.tangents(q, project))

    @stage("hessian_assembly")
    def sparse_hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        """(3N, 3N) sparse Hessian (block products of :class:`~smem_core.energies.ElasticEnergy`)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if self._sparse is None:
            from ..kinematics.deformation import expand_gradient

            f0 = None if self.q0 is None else np.tile(np.eye(3).reshape(-1), self.k)  # F = I + G Pi (q - q0)
            self._sparse = ElasticEnergy(expand_gradient(self.Dq), self.volumes,
                                         [(m, idx) for m, idx in self.assignments], f0=f0)
        return self._sparse.hessian(q if self.q0 is None else q - self.q0, project)

    def sparse_free_hessian(self, q: np.ndarray, free: np.ndarray, project: bool = False) -> sp.csr_matrix:
        """(3n, 3n) CSR Hessian over the DOFs of the control points ``free``: the stencil assembler's
        blocks when n is at most :data:`~smem_core.dynamics.assembly.SPARSE_DENSE_BLOCK_LIMIT` (its
        scalar-gradient products are 9 times cheaper than the general block-sparse product), else
        :meth:`sparse_hessian` restricted."""
        from .assembly import SPARSE_DENSE_BLOCK_LIMIT

        free = np.asarray(free, dtype=np.int64)
        if free.size <= SPARSE_DENSE_BLOCK_LIMIT:
            return self.assembler(free).assemble_sparse(self.tangents(q, project))
        fd = (3 * free[:, None] + np.arange(3)).reshape(-1)
        return sp.csr_matrix(self.sparse_hessian(q, project)[fd][:, fd])

    def hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        from ..linalg import DENSE_LIMIT

        if 3 * self.N <= DENSE_LIMIT:
            return sp.csr_matrix(self.dense_hessian(q, np.arange(self.N), project))
        return self.sparse_hessian(q, project)


class QuadraticTerm(Energy):
    """``1/2 q^T (H (x) I3) q`` for a constant symmetric scalar matrix H (N, N).

    q0 (N, 3), optional: a state that H annihilates in exact arithmetic, ``H q0 = 0``: the rest control
    points for the coupling energy, whose error operators vanish on the identity map because every fit
    reproduces affine maps. Value and gradient are then evaluated on ``u = q - q0`` (``1/2 u^T H u``,
    ``H u``): the same in exact arithmetic, but ``H q`` of absolute positions is pure cancellation far from
    the coordinate origin (a 0.2 m box 1 km away: a spurious rest force of 10 N and energy noise of 1e-6 J,
    which stalls a line search), while ``H u`` is not.

    factor (m, N), optional: part of H given as its factor F, ``H = rest + F^T F`` (``rest`` given with it). Value
    and gradient then take that part as ``1/2 |F u|^2`` and ``F^T (F u)``: ``u^T F^T F u`` is a difference of
    numbers ``|u|^2 |F|^2`` large where u is large and F u small (a held end rotated by 160 degrees with
    kappa_held 1e4: energy noise of 1e-9 J against a line-search floor of 1e-10 J, and Newton stalled).
    """

    has_constant_hessian = True

    def __init__(self, H, q0: np.ndarray | None = None, factor=None, rest=None):
        self.H = sp.csr_matrix(H, dtype=float)
        self._full: sp.csr_matrix | None = None
        self.Q0 = None if q0 is None else np.asarray(q0, dtype=float).reshape(-1, 3).copy()
        if (factor is None) != (rest is None):
            raise ValueError("QuadraticTerm: give factor and rest together (H = rest + factor^T factor)")
        self.F = None if factor is None else sp.csr_matrix(factor, dtype=float)
        self.rest = None if rest is None else sp.csr_matrix(rest, dtype=float)

    def _u(self, q: np.ndarray) -> np.ndarray:
        Q = np.asarray(q, dtype=float).reshape(-1, 3)
        return Q if self.Q0 is None else Q - self.Q0

    @stage("coupling")
    def value(self, q: np.ndarray) -> float:
        U = self._u(q)
        if self.F is None:
            return 0.5 * float(np.sum(U * (self.H @ U)))
        FU = self.F @ U
        return 0.5 * float(np.sum(U * (self.rest @ U))) + 0.5 * float(np.sum(FU * FU))

    @stage("coupling")
    def gradient(self, q: np.ndarray) -> np.ndarray:
        U = self._u(q)
        if self.F is None:
            return np.asarray(self.H @ U).reshape(-1)
        return np.asarray(self.rest @ U + self.F.T @ (self.F @ U)).reshape(-1)

    def hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        if self._full is None:
            self._full = kron3(self.H)
        return self._full


def smallest_eigenvalue(A: sp.spmatrix) -> float:
    """Smallest eigenvalue of a symmetric sparse matrix (dense for small ones); for checks and tests."""
    if A.shape[0] <= 2000:
        return float(np.linalg.eigvalsh(A.toarray())[0])
    return float(spla.eigsh(A, k=1, sigma=0, which="LM", return_eigenvectors=False)[0])
