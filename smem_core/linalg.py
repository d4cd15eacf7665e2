"""Linear solves of the integrators: one factorisation per distinct matrix, reused while it is unchanged.

:func:`factorize_cheapest` factors a matrix both densely and sparsely, times
both, and keeps the cheaper (the integrators' ``factorization: measure``).
:func:`factorize` with ``method="auto"`` picks the method from the size and fill of the matrix:

- dense Cholesky (LAPACK through :func:`scipy.linalg.cho_factor`) when the
  matrix is small (at most :data:`DENSE_LIMIT` unknowns) or filled (more than
  :data:`DENSE_FILL` of its entries non-zero, where a sparse factorisation
  gains nothing) - the shape-matching stiffness is often 30-40 % full, since
  a point's deformation gradient depends on every part that shares its
  deformation origin;
- sparse Cholesky (CHOLMOD through scikit-sparse) when that package is
  installed, otherwise sparse LU (SuperLU, :func:`scipy.sparse.linalg.splu`).

A matrix that is not positive definite is factored by LU instead when
``spd="try"``; with ``spd=True`` a failed Cholesky is a
:class:`SingularMatrixError` (sparse LU, used without CHOLMOD, does not test
definiteness; it reports singular matrices only). :class:`CachedSolver` keeps the last
factorisation and reuses it while the matrix it is asked to solve with is
equal to the one it factored (an exact comparison of the entries, O(nnz),
much cheaper than a new factorisation); a linear material with a constant
time step so factors once per run.
"""
from __future__ import annotations

import importlib.util
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import SmemError
from .timing import stage

#: systems with at most this many unknowns are factored densely
DENSE_LIMIT = 6000
#: sparse systems whose fraction of non-zeros exceeds this are factored densely (up to DENSE_MAX)
DENSE_FILL = 0.08
#: never factor densely above this many unknowns (memory: 8 n^2 bytes per copy)
DENSE_MAX = 12000
#: :func:`factorize_cheapest` times a sparse factorisation only for matrices at most this full
SPARSE_TRIAL_FILL = 0.3

HAVE_CHOLMOD = importlib.util.find_spec("sksparse") is not None


class SingularMatrixError(SmemError):
    """A system matrix that cannot be factored (singular, or not positive definite where it must be)."""


def density(A) -> float:
    """Fraction of the entries of A that are stored (1.0 for a dense array)."""
    n, m = A.shape
    if n == 0 or m == 0:
        return 0.0
    return float(A.nnz) / (n * m) if sp.issparse(A) else 1.0


def choose_method(A) -> str:
    """``"dense"`` or ``"sparse"`` for matrix A (see the module docs)."""
    n = A.shape[0]
    if not sp.issparse(A):
        return "dense"
    if n <= DENSE_LIMIT or (n <= DENSE_MAX and density(A) > DENSE_FILL):
        return "dense"
    return "sparse"


@dataclass
class Factorization:
    """A factorised square matrix; :meth:`solve` solves ``A x = b`` for b (n,) or (n, m)."""

    n: int
    kind: str  #: "dense_cholesky", "dense_lu", "cholmod", "splu"
    _solve: object = field(repr=False, default=None)

    @stage("solve")
    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        if b.shape[0] != self.n:
            raise ValueError(f"right-hand side has {b.shape[0]} rows, the matrix {self.n}")
        if self.n == 0:
            return np.zeros_like(b)
        x = self._solve(b)
        return np.asarray(x, dtype=float).reshape(b.shape)


def _dense(A) -> np.ndarray:
    return A.toarray() if sp.issparse(A) else np.asarray(A, dtype=float)


@stage("factorisation")
def factorize(A, *, spd: bool | str = True, method: str = "auto", what: str = "the system matrix") -> Factorization:
    """Factor the square matrix A (dense array or scipy sparse).

    spd: True: A must be symmetric positive definite (Cholesky; otherwise
    :class:`SingularMatrixError`); ``"try"``: Cholesky, falling back to LU when A
    is not positive definite; False: LU. method: ``"auto"`` (see
    :func:`choose_method`), ``"dense"`` or ``"sparse"``. ``what`` names the matrix
    in error messages.
    """
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"{what} is not square: shape {A.shape}")
    if n == 0:
        return Factorization(0, "empty", None)
    if method == "auto":
        method = choose_method(A)
    if method == "dense":
        M = _dense(A)
        if not np.all(np.isfinite(M)):
            raise SingularMatrixError(f"{what} has non-finite entries (NaN or infinity)")
        if spd:
            try:
                c = sla.cho_factor(M, lower=True, check_finite=False, overwrite_a=M is not A)
                return Factorization(n, "dense_cholesky", lambda b, c=c: sla.cho_solve(c, b, check_finite=False))
            except np.linalg.LinAlgError:
                if spd is True:
                    raise SingularMatrixError(f"{what} is not positive definite (Cholesky failed)") from None
                M = _dense(A)
        with warnings.catch_warnings():
            warnings.simplefilter("error", sla.LinAlgWarning)
            try:
                lu = sla.lu_factor(M, check_finite=False)
            except (sla.LinAlgWarning, np.linalg.LinAlgError, ValueError):
                raise SingularMatrixError(f"{what} is singular (LU found a zero pivot)") from None
        if np.min(np.abs(np.diag(lu[0]))) <= 1e-14 * np.max(np.abs(np.diag(lu[0]))):
            raise SingularMatrixError(f"{what} is singular to working precision (LU pivot ratio below 1e-14)")
        return Factorization(n, "dense_lu", lambda b, lu=lu: sla.lu_solve(lu, b, check_finite=False))
    if method != "sparse":
        raise ValueError(f"method must be 'auto', 'dense' or 'sparse', got {method!r}")
    S = sp.csc_matrix(A, dtype=float)
    if not np.all(np.isfinite(S.data)):
        raise SingularMatrixError(f"{what} has non-finite entries (NaN or infinity)")
    if spd and HAVE_CHOLMOD:
        from sksparse.cholmod import CholmodNotPositiveDefiniteError, cholesky  # type: ignore

        try:
            f = cholesky(S)
            return Factorization(n, "cholmod", f)
        except CholmodNotPositiveDefiniteError:
            if spd is True:
                raise SingularMatrixError(f"{what} is not positive definite (CHOLMOD failed)") from None
    try:
        # diagonal pivots first: an SPD matrix keeps the symmetric fill-reducing ordering
        lu = spla.splu(S, permc_spec="MMD_AT_PLUS_A" if spd else "COLAMD",
                       diag_pivot_thresh=0.0 if spd else 1.0)
    except RuntimeError as exc:
        raise SingularMatrixError(f"{what} is singular (SuperLU: {exc})") from None
    d = np.abs(lu.U.diagonal())
    if d.size and d.min() <= 1e-14 * d.max():
        raise SingularMatrixError(f"{what} is singular to working precision (LU pivot ratio below 1e-14)")
    return Factorization(n, "splu", lu.solve)


def factorize_cheapest(assemble, b: np.ndarray | None = None, *, solves_per_factorization: float, spd: bool | str = True,
                       what: str = "the system matrix") -> tuple[Factorization, dict]:
    """Factor a matrix densely and sparsely, time both, and keep the cheaper one.

    assemble(fmt) -> the matrix, assembled for ``fmt`` ``"dense"`` (an array) or ``"sparse"`` (CSR); b (n,):
    a right-hand side to time one solve with (None: ones). The cost of a method is its assembly and factorisation time
    plus ``solves_per_factorization`` times its solve time [s]: what a factorisation costs over its life.
    Dense is tried up to :data:`DENSE_MAX` unknowns; sparse where at most :data:`SPARSE_TRIAL_FILL` of the
    matrix is stored (a fuller one fills its factor almost completely: measured here, a 3,447-unknown
    stiffness 40 % full took SuperLU 2.7 s against LAPACK's 0.5 s, and solved 1.8 times slower). Where only
    one is tried it is kept untimed against the other. With b given and at most :data:`DENSE_MAX` unknowns the
    dense matrix is assembled first and the fill is its count of non-zeros, so a matrix too full for the
    sparse trial is assembled once. Returns ``(factorisation, record)``; the record
    (for the integrators' info) names the ``chosen`` format and per format its times or why it was skipped.
    """
    record: dict = {"solves_per_factorization": float(solves_per_factorization)}
    trials: dict = {}
    built: dict = {}  # fmt -> (matrix, assembly seconds)

    def build(fmt):
        t0 = time.perf_counter()
        A = assemble(fmt)
        built[fmt] = (A, time.perf_counter() - t0)
        return A

    n = None if b is None else np.asarray(b).shape[0]
    if n is not None and n <= DENSE_MAX:
        # the dense matrix first: its fill is a count of its non-zeros, and one too full for the sparse trial
        # is never assembled sparsely (a 72-part model's stiffness, 71 % full, took a minute per assembly)
        fill = float(np.count_nonzero(build("dense"))) / n ** 2 if n else 0.0
        if fill <= SPARSE_TRIAL_FILL:
            fill = density(build("sparse"))
    else:
        n = build("sparse").shape[0]
        fill = density(built["sparse"][0])
    b = np.ones(n) if b is None else np.asarray(b, dtype=float)
    if fill > SPARSE_TRIAL_FILL:  # (an array from assemble("sparse") has fill 1)
        record["sparse"] = {"skipped": f"{100 * fill:.1f} % of the matrix stored (at most "
                                      f"{100 * SPARSE_TRIAL_FILL:.0f} % is tried)", "fill": fill}
    if n > DENSE_MAX:
        record["dense"] = {"skipped": f"{n} unknowns (at most {DENSE_MAX} are factored densely)"}
    candidates = [fmt for fmt in ("sparse", "dense") if fmt not in record]
    if not candidates:
        candidates = ["sparse"]
    for fmt in candidates:
        if fmt not in built:
            build(fmt)
        A, t_asm = built.pop(fmt)
        t0 = time.perf_counter()
        f = factorize(A, spd=spd, method=fmt, what=what)
        t_fac = time.perf_counter() - t0
        t0 = time.perf_counter()
        f.solve(b)
        t_sol = time.perf_counter() - t0
        entry = {"kind": f.kind, "assembly_s": t_asm, "factor_s": t_fac, "solve_s": t_sol,
                 "cost_s": t_asm + t_fac + float(solves_per_factorization) * t_sol}
        if fmt == "sparse":
            entry["fill"] = fill
        record[fmt] = entry
        trials[fmt] = f
        del A
    chosen = min(trials, key=lambda fmt: record[fmt]["cost_s"])
    record["chosen"] = chosen
    return trials[chosen], record


#: the shift of :func:`solve_at_rounding_floor`, relative to the matrix's largest diagonal entry: a few
#: hundred times the double-precision epsilon, the level at which a symmetric factorisation of a matrix of a
#: few thousand unknowns stops telling a zero eigenvalue from round-off
FLOOR_SHIFT = 1e-13
#: the largest relative residual ``|A x - b| / |b|`` :func:`solve_at_rounding_floor` accepts
FLOOR_RESIDUAL = 1e-8


@stage("factorisation")
def solve_at_rounding_floor(A, b: np.ndarray, *, what: str = "the system matrix") -> np.ndarray:
    """Solve ``A x = b`` for a symmetric positive semidefinite A whose smallest eigenvalues lie at its rounding
    floor (Cholesky of A itself failed on round-off): x solves ``(A + delta I) x = b`` with ``delta`` =
    :data:`FLOOR_SHIFT` times A's largest diagonal entry, and is accepted only where it solves the system
    itself, ``|A x - b| <= FLOOR_RESIDUAL |b|``. That holds where b has no part along the floor's directions;
    their components of x then stay small (of the order of A's round-off over the shift, eps / FLOOR_SHIFT =
    2e-3 of |x|): the motions the matrix cannot tell from rest are nearly left at rest. A load along a truly
    free motion (an unpinned body under gravity) gives x ~ b / delta and a residual of the size of that load,
    and :class:`SingularMatrixError` as before. Dense only (at most :data:`DENSE_MAX` unknowns).
    A: (n, n), b: (n,)."""
    n = A.shape[0]
    if n > DENSE_MAX:
        raise SingularMatrixError(f"{what} is not positive definite (Cholesky failed) and too large "
                                  f"({n} unknowns) for the dense solve at its rounding floor")
    b = np.asarray(b, dtype=float)
    shifted = np.array(_dense(A), dtype=float, copy=True)  # A itself stays as it is, for the residual
    diagonal = np.diag_indices(n)
    shifted[diagonal] += FLOOR_SHIFT * float(np.max(np.abs(shifted[diagonal]))) if n else 0.0
    try:
        c = sla.cho_factor(shifted, lower=True, overwrite_a=True, check_finite=False)
    except np.linalg.LinAlgError:
        raise SingularMatrixError(f"{what} is not positive definite (Cholesky failed, also with a shift of "
                                  f"{FLOOR_SHIFT:g} of its diagonal: it is indefinite)") from None
    x = sla.cho_solve(c, b, check_finite=False)
    residual = float(np.linalg.norm(A @ x - b))
    if not residual <= FLOOR_RESIDUAL * float(np.linalg.norm(b)):
        raise SingularMatrixError(f"{what} is singular: the right-hand side drives a motion it does not resist "
                                  f"(relative residual {residual / max(float(np.linalg.norm(b)), 1e-300):.2g} "
                                  "at the rounding floor)")
    return x


class CachedSolver:
    """Solves with a sequence of matrices, factoring only when the matrix changes.

    ``solve(A, b)`` factors A (see :func:`factorize`) unless it equals the matrix
    of the kept factorisation entry for entry. ``factorizations`` and ``reuses``
    count what happened (reported in a run's summary).
    """

    def __init__(self, *, spd: bool | str = True, method: str = "auto", what: str = "the system matrix"):
        self.spd = spd
        self.method = method
        self.what = what
        self.factorizations = 0
        self.reuses = 0
        self._key: tuple | None = None
        self._factor: Factorization | None = None

    @staticmethod
    @stage("factorisation")
    def _fingerprint(A) -> tuple:
        if sp.issparse(A):
            A = sp.csr_matrix(A)
            return ("csr", A.shape, A.indptr.copy(), A.indices.copy(), A.data.copy())
        return ("dense", A.shape, np.array(A, dtype=float, copy=True))

    @staticmethod
    @stage("factorisation")
    def _same(key: tuple | None, A) -> bool:
        if key is None:
            return False
        if sp.issparse(A):
            if key[0] != "csr":
                return False
            A = sp.csr_matrix(A)
            return (key[1] == A.shape and np.array_equal(key[2], A.indptr) and np.array_equal(key[3], A.indices)
                    and np.array_equal(key[4], A.data))
        return key[0] == "dense" and key[1] == A.shape and np.array_equal(key[2], A)

    @property
    def kind(self) -> str | None:
        """The kind of the kept factorisation (None before the first solve)."""
        return None if self._factor is None else self._factor.kind

    @property
    def current(self) -> Factorization | None:
        """The kept factorisation (None before the first solve); counted as a reuse."""
        if self._factor is not None:
            self.reuses += 1
        return self._factor

    def factor(self, A) -> Factorization:
        """The factorisation of A: the kept one if A is unchanged, else a new one (then kept)."""
        if self._same(self._key, A):
            self.reuses += 1
            return self._factor  # type: ignore[return-value]
        key = self._fingerprint(A)
        f = factorize(A, spd=self.spd, method=self.method, what=self.what)
        self._key, self._factor = key, f
        self.factorizations += 1
        return f

    def solve(self, A, b: np.ndarray) -> np.ndarray:
        """``x`` with ``A x = b``."""
        return self.factor(A).solve(b)

    def forget(self) -> None:
        """Drop the kept factorisation."""
        self._key, self._factor = None, None


class LaggedSolver:
    """Solves with a sequence of slowly changing SPD matrices by conjugate gradients, preconditioned
    with the factorisation of an earlier matrix of the sequence.

    ``solve(apply, b, assemble)``: ``apply(x)`` is the product with the current
    matrix, ``assemble()`` builds it. CG (:func:`scipy.sparse.linalg.cg`, started
    from the preconditioned right-hand side) runs to the relative residual
    ``rtol``. The current matrix is assembled and factored instead (and the
    system solved directly) when there is no factorisation yet, when CG does not
    converge in ``max_iterations``, or when the time CG has spent beyond its
    first iteration since the last factorisation exceeds what that factorisation
    took (so refactoring pays for itself; the rule of renting versus buying). A
    preconditioner that is the exact inverse of the current matrix solves in one
    iteration, so a run whose matrix changes little costs products with the
    matrix instead of factorisations.

    ``method``: ``"auto"`` (:func:`choose_method`; ``assemble()`` takes no argument), ``"dense"`` or
    ``"sparse"`` (``assemble(fmt)`` is asked for that format), or ``"measure"``: the first factorisation is
    made both ways by :func:`factorize_cheapest` (a factorisation's life counted as ``max_iterations``
    solves) and the cheaper format is kept for the run (:attr:`choice` records the times).

    The solutions agree with direct solves to ``rtol``; which steps refactor
    depends on measured times, so two runs agree to that tolerance, not bit for bit.
    """

    def __init__(self, *, max_iterations: int = 30, rtol: float = 1e-10, spd: bool | str = "try",
                 method: str = "auto", what: str = "the system matrix"):
        if method not in ("auto", "dense", "sparse", "measure"):
            raise ValueError(f"method must be 'auto', 'dense', 'sparse' or 'measure', got {method!r}")
        self.max_iterations = int(max_iterations)
        self.rtol = float(rtol)
        self.spd = spd
        self.method = method
        self.what = what
        self.factor: Factorization | None = None
        self.choice: dict | None = None
        self.factorizations = 0
        self.iterations = 0
        self.last_iterations = 0
        self.last_refactored = False
        self.refactor_seconds = 0.0
        self.excess_seconds = 0.0

    def refactor(self, assemble, b: np.ndarray | None = None) -> Factorization:
        t0 = time.perf_counter()
        if self.method == "measure" and self.choice is None:
            self.factor, self.choice = factorize_cheapest(
                assemble, b,
                solves_per_factorization=self.max_iterations, spd=self.spd, what=self.what)
            chosen = self.choice[self.choice["chosen"]]
            self.refactor_seconds = chosen["assembly_s"] + chosen["factor_s"]
            self.excess_seconds = 0.0
            self.factorizations += 1
            return self.factor
        if self.method == "auto":
            A, method = assemble(), "auto"
        else:
            method = self.choice["chosen"] if self.method == "measure" else self.method
            A = assemble(method)
        self.factor = factorize(A, spd=self.spd, method=method, what=self.what)
        self.refactor_seconds = time.perf_counter() - t0
        self.excess_seconds = 0.0
        self.factorizations += 1
        return self.factor

    @stage("solve")
    def solve(self, apply, b: np.ndarray, assemble) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        n = b.shape[0]
        self.last_refactored = False
        self.last_iterations = 0
        fresh = self.factor is None or self.factor.n != n or self.excess_seconds > self.refactor_seconds
        if not fresh:
            P = self.factor
            count = [0]

            def cb(_x):
                count[0] += 1

            op = spla.LinearOperator((n, n), matvec=apply, dtype=float)
            pre = spla.LinearOperator((n, n), matvec=P.solve, dtype=float)
            t0 = time.perf_counter()
            x, info = spla.cg(op, b, x0=P.solve(b), rtol=self.rtol, atol=0.0, maxiter=self.max_iterations, M=pre,
                              callback=cb)
            dt = time.perf_counter() - t0
            its = count[0]
            self.last_iterations = its
            self.iterations += its
            self.excess_seconds += dt * max(its - 1, 0) / max(its, 1)
            if info == 0 and np.all(np.isfinite(x)):
                return x
        F = self.refactor(assemble, b)
        self.last_refactored = True
        return F.solve(b)

    def forget(self) -> None:
        self.factor = None


# ---------------------------------------------------------------------- BLAS threads
_SETTERS = ("openblas_set_num_threads", "scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads")
_GETTERS = ("openblas_get_num_threads", "scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads")


def _openblas_libraries() -> list:
    """ctypes handles of the OpenBLAS copies numpy and scipy loaded (each wheel bundles its own)."""
    import ctypes
    import glob
    import os

    out = []
    for mod in ("numpy", "scipy"):
        spec = importlib.util.find_spec(mod)
        if spec is None or not spec.origin:
            continue
        libs = os.path.join(os.path.dirname(os.path.dirname(spec.origin)), f"{mod}.libs")
        for path in sorted(glob.glob(os.path.join(libs, "*openblas*.so*"))):
            try:
                lib = ctypes.CDLL(path, mode=getattr(ctypes, "RTLD_NOLOAD", 4) | ctypes.RTLD_GLOBAL)
            except OSError:
                continue
            setter = next((getattr(lib, s) for s in _SETTERS if hasattr(lib, s)), None)
            getter = next((getattr(lib, g) for g in _GETTERS if hasattr(lib, g)), None)
            if setter is not None and getter is not None:
                out.append((setter, getter))
    return out


class blas_threads:
    """Context manager: limit the BLAS libraries numpy and scipy use to ``n`` threads (None: leave them).

    Uses threadpoolctl when it is installed, else OpenBLAS's own setter in the
    libraries bundled with the numpy and scipy wheels (a no-op where there are
    none). Why: on a 2-core machine that also runs other work, OpenBLAS's
    spinning worker threads made an 855-unknown dense Cholesky take 20-900 ms
    instead of 6 ms on one thread (measured here); the integrators' dense
    products and factorisations are then faster on one thread.
    """

    def __init__(self, n: int | None):
        self.n = n
        self._restore: list = []
        self._ctl = None

    def __enter__(self):
        if self.n is None:
            return self
        if importlib.util.find_spec("threadpoolctl") is not None:
            from threadpoolctl import threadpool_limits  # type: ignore

            self._ctl = threadpool_limits(limits=int(self.n), user_api="blas")
            return self
        for setter, getter in _openblas_libraries():
            try:
                old = int(getter())
                setter(int(self.n))
                self._restore.append((setter, old))
            except Exception:  # noqa: BLE001 - a library without a working setter is left alone
                continue
        return self

    def __exit__(self, *exc):
        if self._ctl is not None:
            self._ctl.restore_original_limits()
            self._ctl = None
        for setter, old in self._restore:
            setter(old)
        self._restore = []
        return False
