"""Generic per-point evaluation of a material, and 3x3 helpers for writing materials.

:func:`evaluate` launches ONE taichi kernel over the chosen points of a
deformation-gradient array. The kernel takes the material *class* as a
``ti.template()`` argument and calls its ``valid``, ``psi``, ``stress`` and
``tangent`` taichi functions, so adding a material never edits this module;
the material's scalar coefficients (``Material.coefficients()``) are a runtime
argument, so two instances of one class with different moduli share one
compiled kernel.

Conventions (shared with :mod:`smem_core.stages.material`):

- ``F`` is 3x3, ``F[i, j] = dx_i / dX_j``; flattened row-major, ``vec(F)[3 i + j] = F[i, j]``.
- ``P[i, j] = dpsi / dF[i, j]`` (first Piola-Kirchhoff stress, Pa when ``psi`` is in J/m^3).
- the tangent is 9x9 with ``D[3 i + j, 3 k + l] = dP[i, j] / dF[k, l]``.

A material whose three functions share expensive work (an SVD) may also
define ``fused(F, c, order: ti.template()) -> (psi, P, D)`` (P and D only
meaningful up to ``order``); the kernel then calls it once instead of the
three (compiling three inlined SVDs into one kernel takes several times
longer than one, and runs three times the work).

The helpers (:func:`svd3`, :func:`cofactor`, :func:`det_hessian`, :func:`outer9`,
:func:`vec9`, :func:`identity9`) are taichi functions for material authors.
"""
from dataclasses import dataclass

import numpy as np
import taichi as ti

from ..runtime import ensure_taichi
from ..timing import stage

f64 = ti.f64
mat9 = ti.types.matrix(9, 9, f64)
_F64_1 = ti.types.ndarray(dtype=f64, ndim=1)
_I32_1 = ti.types.ndarray(dtype=ti.i32, ndim=1)
_M3_1 = ti.types.ndarray(dtype=ti.math.mat3, ndim=1)
_M9_1 = ti.types.ndarray(dtype=mat9, ndim=1)

#: Jacobi sweeps at most in :func:`sym_eig3` (it stops earlier once converged)
_MAX_SWEEPS = 12


# ------------------------------------------------------------------ 3x3 helpers


@ti.func
def vec9(A):
    """Row-major flattening of a 3x3 matrix: ``v[3 i + j] = A[i, j]`` (9-vector)."""
    return ti.Vector([A[i, j] for i in ti.static(range(3)) for j in ti.static(range(3))], dt=f64)


@ti.func
def outer9(A, B):
    """9x9 ``M[3 i + j, 3 k + l] = A[i, j] * B[k, l]`` of two 3x3 matrices."""
    return vec9(A).outer_product(vec9(B))


@ti.func
def identity9():
    """The 9x9 identity: ``dF / dF``."""
    return ti.Matrix.identity(f64, 9)


#: (i, j, a, b, c, d): cof[i, j] = F[a, b] F[c, d] - F[a, d] F[c, b] (cyclic indices)
_COF_TERMS = tuple((i, j, (i + 1) % 3, (j + 1) % 3, (i + 2) % 3, (j + 2) % 3) for i in range(3) for j in range(3))


@ti.func
def cofactor(F):
    """Cofactor matrix ``dJ/dF = J F^-T`` of a 3x3 matrix, also defined where ``J = det F = 0``."""
    C = ti.Matrix.zero(f64, 3, 3)
    for i, j, a, b, c, d in ti.static(_COF_TERMS):
        C[i, j] = F[a, b] * F[c, d] - F[a, d] * F[c, b]
    return C


def _levi(a: int, b: int, c: int) -> int:
    return (a - b) * (b - c) * (c - a) // 2


#: per row r = 3 i + j: (col, sign, m, n) with d^2 J / dF_ij dF_kl = sign * F[m, n], col = 3 k + l
#: (zero unless i != k and j != l)
_DET_HESS_ROWS = tuple(
    tuple((3 * k + l, _levi(i, k, 3 - i - k) * _levi(j, l, 3 - j - l), 3 - i - k, 3 - j - l)
          for k in range(3) for l in range(3) if i != k and j != l)
    for i in range(3) for j in range(3)
)


@ti.func
def det_hessian(F):
    """9x9 second derivative of ``J = det F``: ``H[3i+j, 3k+l] = sum_mn e_ikm e_jln F[m, n]``."""
    H = ti.Matrix.zero(f64, 9, 9)
    for r in ti.static(range(9)):
        for col, sg, m, n in ti.static(_DET_HESS_ROWS[r]):
            H[r, col] = sg * F[m, n]
    return H


@ti.func
def _jacobi_pair(B, V, p: ti.template(), q: ti.template()):
    """One exact Jacobi rotation zeroing ``B[p, q]`` of the symmetric B; V accumulates it
    (Numerical Recipes' update, touching only rows/columns p and q)."""
    r = 3 - p - q
    apq = B[p, q]
    if apq != 0.0:
        tau = (B[q, q] - B[p, p]) / (2.0 * apq)
        t = 0.0
        if ti.abs(tau) > 1e15:
            t = 0.5 / tau
        else:
            sg = ti.select(tau >= 0.0, 1.0, -1.0)
            t = sg / (ti.abs(tau) + ti.sqrt(1.0 + tau * tau))
        c = 1.0 / ti.sqrt(1.0 + t * t)
        s = t * c
        brp, brq = B[r, p], B[r, q]
        B[p, p] -= t * apq
        B[q, q] += t * apq
        B[p, q] = 0.0
        B[q, p] = 0.0
        B[r, p] = c * brp - s * brq
        B[p, r] = B[r, p]
        B[r, q] = s * brp + c * brq
        B[q, r] = B[r, q]
        for m in ti.static(range(3)):
            vp, vq = V[m, p], V[m, q]
            V[m, p] = c * vp - s * vq
            V[m, q] = s * vp + c * vq
    return B, V


@ti.func
def sym_eig3(A):
    """Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi (f64, converged).

    Returns ``(w, V)``: eigenvalues w (3-vector, descending) and a rotation V
    (``det V = +1``) with ``A = V diag(w) V^T``.
    """
    B = A
    V = ti.Matrix.identity(f64, 3)
    scale2 = A.norm_sqr()
    sweep = 0
    while sweep < _MAX_SWEEPS:
        off = B[0, 1] * B[0, 1] + B[0, 2] * B[0, 2] + B[1, 2] * B[1, 2]
        if off <= 1e-36 * scale2:
            break
        B, V = _jacobi_pair(B, V, 0, 1)
        B, V = _jacobi_pair(B, V, 0, 2)
        B, V = _jacobi_pair(B, V, 1, 2)
        sweep += 1
    w = ti.Vector([B[0, 0], B[1, 1], B[2, 2]], dt=f64)
    for a, b in ti.static(((0, 1), (0, 2), (1, 2))):
        if w[a] < w[b]:
            w[a], w[b] = w[b], w[a]
            for m in ti.static(range(3)):
                V[m, a], V[m, b] = V[m, b], V[m, a]
    if V.determinant() < 0.0:
        for m in ti.static(range(3)):
            V[m, 2] = -V[m, 2]
    return w, V


@ti.func
def _givens_rows(A, Q, r0: ti.template(), r1: ti.template(), col: ti.template()):
    """Rotate rows r0, r1 of A to zero ``A[r1, col]`` (``A[r0, col] >= 0`` after); Q^T accumulates."""
    a = A[r0, col]
    b = A[r1, col]
    r = ti.sqrt(a * a + b * b)
    c = 1.0
    s = 0.0
    if r > 1e-300:
        c = a / r
        s = b / r
    for m in ti.static(range(3)):
        x, y = A[r0, m], A[r1, m]
        A[r0, m] = c * x + s * y
        A[r1, m] = c * y - s * x
        x, y = Q[r0, m], Q[r1, m]
        Q[r0, m] = c * x + s * y
        Q[r1, m] = c * y - s * x
    return A, Q


@ti.func
def svd3(F):
    """Rotation-variant SVD of a 3x3 matrix: ``F = U diag(sigma) V^T``.

    U and V are rotations (det +1); ``sigma[0] >= sigma[1] >= |sigma[2]|`` and
    ``sigma[2] < 0`` exactly when ``det F < 0`` (the sign of an inversion is
    carried by the smallest singular value, as in Irving et al. 2004 and
    McAdams et al. 2011). V comes from a converged Jacobi eigen-decomposition
    of ``F^T F``, U from a Givens QR of ``F V`` (robust for singular F).
    Accurate to round-off in f64 (unlike ``ti.svd``, whose fixed-iteration
    approximate rotations stop near 1e-10). Returns ``(U, sigma, V)``.
    """
    _, V = sym_eig3(F.transpose() @ F)
    A = F @ V
    Q = ti.Matrix.identity(f64, 3)
    A, Q = _givens_rows(A, Q, 0, 1, 0)
    A, Q = _givens_rows(A, Q, 0, 2, 0)
    A, Q = _givens_rows(A, Q, 1, 2, 1)
    sigma = ti.Vector([A[0, 0], A[1, 1], A[2, 2]], dt=f64)
    return Q.transpose(), sigma, V


# ------------------------------------------------------------------ the generic kernel


#: output bits of the generic kernel
PSI, STRESS, TANGENT = 1, 2, 4


@ti.kernel
def _evaluate_kernel(
    mat: ti.template(),
    want: ti.template(),
    order: ti.template(),
    fused: ti.template(),
    coef: _F64_1,
    F: _M3_1,
    points: _I32_1,
    psi: _F64_1,
    P: _M3_1,
    D: _M9_1,
    ok: _I32_1,
):
    for t in points:
        i = points[t]
        c = ti.Vector([coef[a] for a in ti.static(range(len(mat.coefficient_names)))], dt=f64)
        Fi = F[i]
        good = mat.valid(Fi, c)
        ok[i] = ti.cast(good, ti.i32)
        if good:
            if ti.static(fused):
                e, s, d = mat.fused(Fi, c, order)
                if ti.static(want & PSI):
                    psi[i] = e
                if ti.static(want & STRESS):
                    P[i] = s
                if ti.static(want & TANGENT):
                    D[i] = d
            else:
                if ti.static(want & PSI):
                    psi[i] = mat.psi(Fi, c)
                if ti.static(want & STRESS):
                    P[i] = mat.stress(Fi, c)
                if ti.static(want & TANGENT):
                    D[i] = mat.tangent(Fi, c)
        else:
            if ti.static(want & PSI):
                psi[i] = 0.0
            if ti.static(want & STRESS):
                P[i] = ti.Matrix.zero(f64, 3, 3)
            if ti.static(want & TANGENT):
                D[i] = ti.Matrix.zero(f64, 9, 9)


@dataclass
class PointValues:
    """Per-point results of a material evaluation at k deformation gradients.

    psi: (k,) energy density [J/m^3 = Pa]; ``+inf`` where the material is not
    defined (``valid`` false, e.g. ``det F <= 0`` for neo-Hookean).
    P: (k, 3, 3) first Piola-Kirchhoff stress [Pa], or None (order < 1); zero where invalid.
    dPdF: (k, 9, 9) tangent [Pa], or None (order < 2); zero where invalid.
    valid: (k,) bool.
    """

    psi: np.ndarray
    P: np.ndarray | None
    dPdF: np.ndarray | None
    valid: np.ndarray


def allocate(k: int, order: int = 2) -> PointValues:
    """Output arrays for :func:`evaluate` over k points (P / dPdF only up to ``order``)."""
    return PointValues(
        psi=np.zeros(k),
        P=np.zeros((k, 3, 3)) if order >= 1 else None,
        dPdF=np.zeros((k, 9, 9)) if order >= 2 else None,
        valid=np.ones(k, dtype=bool),
    )


_DUMMY3 = np.zeros((1, 3, 3))
_DUMMY9 = np.zeros((1, 9, 9))


@stage("material")
def evaluate(material, F: np.ndarray, *, order: int = 2, points: np.ndarray | None = None,
             out: PointValues | None = None, fused: bool = True) -> PointValues:
    """Energy density, stress and tangent of ``material`` at deformation gradients, in one kernel launch.

    material: a :class:`~smem_core.stages.Material` instance.
    F: (k, 3, 3) deformation gradients (dimensionless).
    order: 0 (psi only), 1 (psi and P) or 2 (psi, P and dPdF).
    points: indices (m,) into F to evaluate (default: all); the results land at
    those rows of ``out`` (other rows untouched), so several materials can fill
    one set of arrays.
    out: arrays from :func:`allocate` (k rows) to write into; allocated if None.
    fused: call the material's optional ``fused`` function when it has one
    (False: its separate ``psi``/``stress``/``tangent``).
    """
    if order not in (0, 1, 2):
        raise ValueError(f"order must be 0, 1 or 2, not {order!r}")
    want = (PSI, PSI | STRESS, PSI | STRESS | TANGENT)[order]
    return evaluate_outputs(material, F, want=want, points=points, out=out, fused=fused)


def evaluate_outputs(material, F: np.ndarray, *, want: int, points: np.ndarray | None = None,
                     out: PointValues | None = None, fused: bool = True) -> PointValues:
    """Like :func:`evaluate` with the outputs chosen by the bit mask ``want`` (PSI | STRESS | TANGENT).

    Rows of outputs not wanted are left untouched (psi is +inf where invalid only if PSI is wanted).
    """
    ensure_taichi()
    F = np.ascontiguousarray(F, dtype=np.float64).reshape(-1, 3, 3)
    k = F.shape[0]
    order = 2 if want & TANGENT else (1 if want & STRESS else 0)
    if out is None:
        out = allocate(k, order)
    if out.psi.shape != (k,):
        raise ValueError(f"out has {out.psi.shape[0]} rows, F has {k}")
    idx = np.arange(k, dtype=np.int32) if points is None else np.ascontiguousarray(points, dtype=np.int32)
    if idx.size == 0:
        return out
    cls = type(material)
    coef = np.ascontiguousarray(material.coefficients(), dtype=np.float64)
    if coef.shape != (len(cls.coefficient_names),):
        raise ValueError(f"{cls.__name__}.coefficients() gave shape {coef.shape}, "
                         f"coefficient_names has {len(cls.coefficient_names)}")
    ok = np.ones(k, dtype=np.int32)
    P = out.P if want & STRESS else _DUMMY3
    D = out.dPdF if want & TANGENT else _DUMMY9
    use_fused = bool(fused and callable(getattr(cls, "fused", None)))
    _evaluate_kernel(cls, int(want), order, use_fused, coef, F, idx, out.psi, P, D, ok)
    bad = ok[idx] == 0
    out.valid[idx] = ~bad
    if bad.any() and want & PSI:
        out.psi[idx[bad]] = np.inf
    return out


@ti.kernel
def _svd_kernel(F: _M3_1, U: _M3_1, S: ti.types.ndarray(dtype=ti.math.vec3, ndim=1), V: _M3_1):
    for i in F:
        u, s, v = svd3(F[i])
        U[i] = u
        S[i] = s
        V[i] = v


def svd(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation-variant SVD (:func:`svd3`) of matrices F (k, 3, 3), one kernel launch.

    Returns ``U (k, 3, 3)``, ``sigma (k, 3)``, ``V (k, 3, 3)`` with
    ``F = U diag(sigma) V^T``, U and V rotations, the inversion sign on ``sigma[:, 2]``.
    """
    ensure_taichi()
    F = np.ascontiguousarray(F, dtype=np.float64).reshape(-1, 3, 3)
    U, S, V = np.empty_like(F), np.empty((F.shape[0], 3)), np.empty_like(F)
    if F.shape[0]:
        _svd_kernel(F, U, S, V)
    return U, S, V
