"""Conformance checks for plugin authors: ``check_material``, ``check_energy``, ``check_term``, ``check_integrator``.

Run them from a plugin's own tests::

    from smem_core.testing import check_material
    check_material(MyMaterial, youngs_modulus=1e6, poisson_ratio=0.3)

Each check evaluates through the same generic kernel the simulation uses and
compares against mathematics (finite differences, the linear-elastic limit,
frame indifference). A failure raises ``AssertionError`` listing every check
that failed, with the offending F (or direction) and the size of the error.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp

from .stages.material import COMMON_MATERIAL_PARAMS, Material

__all__ = ["check_material", "check_energy", "check_term", "check_integrator", "random_rotations", "random_deformation_gradients",
           "small_discretisation", "small_system", "make_stage"]

_EPS = np.finfo(float).eps


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3, 3) uniformly random rotations (det +1), from normalised quaternions."""
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def random_deformation_gradients(rng: np.random.Generator, n: int, *, min_det: float = 0.3,
                                 max_sigma: float = 2.5, spread: float = 0.35) -> np.ndarray:
    """(n, 3, 3) random well-conditioned F: a random rotation times ``I + spread * N(0, 1)``,
    kept when ``det F > min_det`` and the largest singular value is below ``max_sigma``."""
    kept = np.empty((0, 3, 3))
    while kept.shape[0] < n:
        A = np.eye(3) + spread * rng.standard_normal((2 * (n - kept.shape[0]) + 8, 3, 3))
        good = (np.linalg.det(A) > min_det) & (np.linalg.norm(A, 2, axis=(1, 2)) < max_sigma)
        kept = np.concatenate([kept, A[good]])
    return random_rotations(rng, n) @ kept[:n]


def _sym_basis() -> np.ndarray:
    """(9, 6) orthonormal basis of the row-major flattened symmetric 3x3 matrices."""
    cols = []
    for i in range(3):
        for j in range(i, 3):
            E = np.zeros((3, 3))
            E[i, j] = E[j, i] = 1.0
            cols.append(E.ravel() / np.linalg.norm(E))
    return np.array(cols).T


class _Report:
    """Collects failed checks; raises one AssertionError naming them all."""

    def __init__(self, title: str):
        self.title = title
        self.failures: list[str] = []

    def check(self, ok: bool, message: Callable[[], str] | str) -> bool:
        if not ok:
            self.failures.append(message() if callable(message) else message)
        return ok

    def raise_if_failed(self) -> None:
        if self.failures:
            body = "\n".join(f"  - {m}" for m in self.failures)
            raise AssertionError(f"{self.title}: {len(self.failures)} check(s) failed:\n{body}")


def _fmt(F: np.ndarray) -> str:
    return np.array2string(np.asarray(F), precision=6, separator=", ").replace("\n", "")


def _schema_checks(cls, rep: _Report) -> bool:
    if not rep.check(isinstance(cls, type) and issubclass(cls, Material),
                     f"{cls!r} is not a subclass of smem_core.stages.Material"):
        return False
    rep.check(isinstance(cls.type, str) and cls.type.isidentifier(),
              f"type = {cls.type!r} is not a valid stage name")
    rep.check(bool(cls.doc()), "the class has no docstring (its first line documents the scene type)")
    try:
        cls.schema()
    except Exception as exc:  # noqa: BLE001 - any failure to build the schema is reported
        rep.check(False, f"schema() failed: {exc!r}")
    missing = [name for name in COMMON_MATERIAL_PARAMS if name not in cls.params]
    rep.check(not missing, f"params lacks the common material parameters {missing} "
                           "(start from COMMON_MATERIAL_PARAMS)")
    undocumented = [name for name, p in cls.params.items() if not p.doc]
    rep.check(not undocumented, f"parameters without a doc string: {undocumented}")
    for name in ("psi", "stress", "tangent"):
        rep.check(callable(getattr(cls, name, None)),
                  f"no taichi function {name}(F, c) (define it as @staticmethod @ti.func)")
    names = cls.coefficient_names
    rep.check(isinstance(names, tuple) and len(names) > 0 and all(isinstance(n, str) for n in names),
              f"coefficient_names = {names!r} must be a non-empty tuple of names")
    return not rep.failures


def check_material(cls: type[Material], *, samples: int = 8, seed: int = 0, rtol: float = 1e-6,
                   **params) -> None:
    """Conformance suite for a material class; raises ``AssertionError`` listing failed checks.

    cls: the material class; params: its scene parameters (``youngs_modulus``
    defaults to 1e6 Pa; the config is validated against ``cls.schema()``).
    samples: number of random F (rotation times a stretch, ``det F > 0.3``).
    rtol: tolerance of the finite-difference checks relative to the stress scale.

    Checks: schema declared (common parameters, docs, taichi functions,
    coefficients); ``psi(I) = 0`` and ``P(I) = 0``; the tangent at ``I`` applied
    to a symmetric strain equals linear elasticity ``2 mu eps + lambda tr(eps) I``
    with ``(mu, lambda) = material.lame()``, is positive definite on symmetric
    strains and positive semi-definite overall; at the random F: finite values,
    P equals the central-difference gradient of psi, dP/dF equals the central
    difference of P, the tangent is symmetric; frame indifference
    ``psi(Q F) = psi(F)``, ``P(Q F) = Q P(F)`` for random rotations Q (for a
    material with ``rotation_invariant = False``, the infinitesimal version
    ``psi(F + W) = psi(F)`` for skew W); a ``constant_tangent`` material's
    tangent is the same at every F; an optional ``fused`` function agrees with
    the three separate ones.
    """
    import jsonschema

    from .kernels.materials import PSI, STRESS, TANGENT, allocate, evaluate, evaluate_outputs

    name = getattr(cls, "__name__", repr(cls))
    rep = _Report(f"check_material({name}, type={getattr(cls, 'type', '?')!r})")
    if not _schema_checks(cls, rep):
        rep.raise_if_failed()
    config = {"youngs_modulus": 1e6, **params}
    try:
        jsonschema.validate({"type": cls.type, **config}, cls.schema())
    except jsonschema.ValidationError as exc:
        raise AssertionError(f"{rep.title}: the parameters {config} do not validate: {exc.message}") from None
    mat = cls.from_config(config)
    coef = np.asarray(mat.coefficients(), dtype=float)
    rep.check(coef.shape == (len(cls.coefficient_names),) and bool(np.all(np.isfinite(coef))),
              f"coefficients() = {coef!r} must be {len(cls.coefficient_names)} finite numbers "
              f"({cls.coefficient_names})")
    mu, lam = mat.lame()
    rep.check(mu > 0 and np.isfinite(lam), f"lame() = {(mu, lam)} must give mu > 0 and a finite lambda")
    rep.raise_if_failed()

    rng = np.random.default_rng(seed)
    I = np.eye(3)
    Fs = random_deformation_gradients(rng, samples)
    Q = random_rotations(rng, samples)
    W = rng.standard_normal((samples, 3, 3)) * 0.3
    W = W - W.transpose(0, 2, 1)
    if cls.rotation_invariant:
        moved = Q @ Fs
    else:
        moved = Fs + W
    h = 1e-5
    E = np.eye(9).reshape(9, 3, 3)
    plus = Fs[:, None] + h * E[None]
    minus = Fs[:, None] - h * E[None]
    batch = np.concatenate([I[None], Fs, moved, plus.reshape(-1, 3, 3), minus.reshape(-1, 3, 3)])
    res = evaluate(mat, batch, order=2)
    s = 1 + samples
    psi, P, D, ok = res.psi, res.P, res.dPdF, res.valid
    scale = max(mu, abs(lam), float(np.abs(P[:s]).max()))
    atol = rtol * scale

    # rest state --------------------------------------------------------------------
    rep.check(bool(ok[0]), "the material reports itself undefined at F = I")
    rep.check(abs(psi[0]) <= 1e-9 * scale, lambda: f"psi(I) = {psi[0]:.6e}, expected 0")
    rep.check(np.abs(P[0]).max() <= 1e-9 * scale, lambda: f"P(I) = {_fmt(P[0])}, expected 0")
    D0 = D[0]
    rep.check(np.abs(D0 - D0.T).max() <= 1e-9 * scale, lambda: "tangent at I is not symmetric")
    eps = rng.standard_normal((6, 3, 3))
    eps = np.concatenate([0.5 * (eps + eps.transpose(0, 2, 1)), np.eye(3)[None]])
    for e in eps:
        expect = 2 * mu * e + lam * np.trace(e) * I
        got = (D0 @ e.ravel()).reshape(3, 3)
        err = np.abs(got - expect).max()
        if not rep.check(err <= rtol * scale * max(1.0, np.abs(e).max()),
                         lambda: f"small-strain limit: dP/dF(I) : eps = {_fmt(got)} differs from "
                                 f"2 mu eps + lambda tr(eps) I = {_fmt(expect)} (mu = {mu:g}, lambda = {lam:g}; "
                                 f"error {err:.3e}) for eps = {_fmt(e)}"):
            break
    S = _sym_basis()
    w_sym = np.linalg.eigvalsh(S.T @ (0.5 * (D0 + D0.T)) @ S)
    rep.check(w_sym.min() > 1e-9 * scale,
              lambda: f"tangent at I is not positive definite on symmetric strains: eigenvalues {w_sym}")
    w_all = np.linalg.eigvalsh(0.5 * (D0 + D0.T))
    rep.check(w_all.min() >= -1e-9 * scale,
              lambda: f"tangent at I is not positive semi-definite: eigenvalues {w_all}")

    # random F -------------------------------------------------------------------------
    sel = slice(1, s)
    bad = ~ok[sel]
    rep.check(not bad.any(), lambda: f"undefined (valid false) at well-conditioned F = {_fmt(Fs[bad][0])}")
    finite = np.isfinite(psi[:s]).all() and np.isfinite(P[:s]).all() and np.isfinite(D[:s]).all()
    rep.check(bool(finite), "non-finite psi, P or tangent at a well-conditioned F")
    if bad.any() or not finite:
        rep.raise_if_failed()  # the finite-difference checks below would be meaningless
    n_fd = samples * 9
    psi_p = psi[2 * s - 1:2 * s - 1 + n_fd].reshape(samples, 9)
    psi_m = psi[2 * s - 1 + n_fd:].reshape(samples, 9)
    P_p = P[2 * s - 1:2 * s - 1 + n_fd].reshape(samples, 9, 9)
    P_m = P[2 * s - 1 + n_fd:].reshape(samples, 9, 9)
    for a in range(samples):
        F, Pa = Fs[a], P[1 + a]
        g_fd = (psi_p[a] - psi_m[a]) / (2 * h)
        tol_g = atol + 8 * _EPS * abs(psi[1 + a]) / h
        err = np.abs(g_fd - Pa.ravel())
        if not rep.check(err.max() <= tol_g,
                         lambda: f"P is not the gradient of psi at F = {_fmt(F)}: max error {err.max():.3e} "
                                 f"(tolerance {tol_g:.3e}) at P{divmod(int(err.argmax()), 3)}: "
                                 f"analytic {Pa.ravel()[err.argmax()]:.9e}, finite difference "
                                 f"{g_fd[err.argmax()]:.9e}"):
            break
    for a in range(samples):
        F, Da = Fs[a], D[1 + a]
        H_fd = ((P_p[a] - P_m[a]) / (2 * h)).T  # column 3k+l: dP/dF_kl
        tol_h = atol + 8 * _EPS * np.abs(P[1 + a]).max() / h
        err = np.abs(H_fd - Da)
        if not rep.check(err.max() <= tol_h,
                         lambda: f"dP/dF is not the derivative of P at F = {_fmt(F)}: max error "
                                 f"{err.max():.3e} (tolerance {tol_h:.3e}) at "
                                 f"[{', '.join(str(int(x)) for x in np.unravel_index(err.argmax(), err.shape))}]: analytic "
                                 f"{Da.ravel()[err.argmax()]:.9e}, finite difference {H_fd.ravel()[err.argmax()]:.9e}"):
            break
    asym = np.abs(D[sel] - D[sel].transpose(0, 2, 1)).max()
    rep.check(asym <= 1e-9 * scale, lambda: f"tangent is not symmetric at random F (max |D - D^T| = {asym:.3e})")

    # frame indifference -----------------------------------------------------------------
    psi_r, P_r = psi[s:2 * s - 1], P[s:2 * s - 1]
    tol_inv = 1e-9 * scale
    if cls.rotation_invariant:
        expect_P = Q @ P[sel]
        what = "psi(Q F) = psi(F) and P(Q F) = Q P(F) for rotations Q"
    else:
        expect_P = P[sel]
        what = "psi(F + W) = psi(F) and P(F + W) = P(F) for skew W (infinitesimal rotations)"
    e_psi = np.abs(psi_r - psi[sel]).max()
    e_P = np.abs(P_r - expect_P).max()
    rep.check(e_psi <= tol_inv and e_P <= tol_inv,
              lambda: f"not frame indifferent: {what} fails by {e_psi:.3e} (psi), {e_P:.3e} (P)")
    if callable(getattr(cls, "fused", None)):
        sep = allocate(s, 2)
        for bit in (PSI, STRESS, TANGENT):  # one output per launch, as a plain material is evaluated
            evaluate_outputs(mat, batch[:s], want=bit, out=sep, fused=False)
        e = max(np.abs(sep.psi - psi[:s]).max(), np.abs(sep.P - P[:s]).max(), np.abs(sep.dPdF - D[:s]).max())
        rep.check(e <= 1e-9 * scale, lambda: f"fused() disagrees with psi/stress/tangent by {e:.3e}")
    if cls.constant_tangent:
        e_D = np.abs(D[sel] - D0[None]).max()
        rep.check(e_D <= 1e-9 * scale, lambda: f"constant_tangent is True but the tangent varies by {e_D:.3e}")
    rep.raise_if_failed()


def check_energy(energy, q: np.ndarray, *, directions: int = 4, seed: int = 0, h: float | None = None,
                 rtol: float = 1e-5) -> None:
    """Finite-difference conformance of an :class:`~smem_core.energies.Energy` at DOFs q (n,).

    Checks: ``value`` is finite; ``gradient`` has shape (n,) and its projection
    on random directions d matches ``(V(q + h d) - V(q - h d)) / 2h``; ``hessian``
    is an (n, n) sparse matrix, symmetric, and ``H d`` matches the central
    difference of the gradient; ``hessian(q, project=True)`` is symmetric and
    positive semi-definite (``d^T H d >= 0`` on random d, and the smallest
    eigenvalue when n <= 1500); ``has_constant_hessian`` means the Hessian is the
    same at a perturbed q. h defaults to ``1e-6 * max(1, |q|_inf)`` (q's units).
    Raises ``AssertionError`` listing every failed check.
    """
    q = np.asarray(q, dtype=float)
    rep = _Report(f"check_energy({type(energy).__name__})")
    n = q.shape[0]
    rng = np.random.default_rng(seed)
    step = h if h is not None else 1e-6 * max(1.0, float(np.abs(q).max()))
    V = float(energy.value(q))
    rep.check(np.isfinite(V), f"value(q) = {V} is not finite")
    g = np.asarray(energy.gradient(q))
    rep.check(g.shape == (n,), f"gradient shape {g.shape}, expected ({n},)")
    H = energy.hessian(q)
    rep.check(sp.issparse(H) and H.shape == (n, n), f"hessian must be a sparse ({n}, {n}) matrix, got {type(H)}")
    rep.raise_if_failed()
    H = sp.csr_matrix(H)
    hmax = float(abs(H).max()) if H.nnz else 0.0
    asym = float(abs(H - H.T).max()) if H.nnz else 0.0
    rep.check(asym <= 1e-10 * max(hmax, 1e-300), f"hessian is not symmetric: max |H - H^T| = {asym:.3e} (max |H| {hmax:.3e})")
    D = rng.standard_normal((directions, n))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    for d in D:
        vp, vm = energy.value(q + step * d), energy.value(q - step * d)
        fd = (vp - vm) / (2 * step)
        an = float(g @ d)
        tol = rtol * np.linalg.norm(g) + 8 * _EPS * max(abs(vp), abs(vm)) / step
        if not rep.check(abs(fd - an) <= tol,
                         f"gradient . d = {an:.9e} but the finite difference of value gives {fd:.9e} "
                         f"(error {abs(fd - an):.3e}, tolerance {tol:.3e})"):
            break
    for d in D:
        gp, gm = energy.gradient(q + step * d), energy.gradient(q - step * d)
        fd = (gp - gm) / (2 * step)
        an = H @ d
        tol = rtol * max(np.abs(an).max(), hmax * 1e-3) + 8 * _EPS * max(np.abs(gp).max(), np.abs(gm).max()) / step
        err = np.abs(fd - an).max()
        if not rep.check(err <= tol, f"hessian @ d differs from the finite difference of the gradient by "
                                     f"{err:.3e} (tolerance {tol:.3e})"):
            break
    Hp = sp.csr_matrix(energy.hessian(q, project=True))
    pmax = float(abs(Hp).max()) if Hp.nnz else 0.0
    pasym = float(abs(Hp - Hp.T).max()) if Hp.nnz else 0.0
    rep.check(pasym <= 1e-10 * max(pmax, 1e-300), f"projected hessian is not symmetric ({pasym:.3e})")
    quad = np.einsum("ij,ij->i", D, (Hp @ D.T).T)
    rep.check(quad.min() >= -1e-10 * max(pmax, 1e-300), f"projected hessian has d^T H d = {quad.min():.3e} < 0")
    if n <= 1500 and Hp.nnz:
        wmin = np.linalg.eigvalsh(0.5 * (Hp + Hp.T).toarray()).min()
        rep.check(wmin >= -1e-10 * pmax * n, f"projected hessian is not positive semi-definite: smallest eigenvalue {wmin:.3e}")
    if getattr(energy, "has_constant_hessian", False):
        q2 = q + 1e-2 * max(1.0, float(np.abs(q).max())) * rng.standard_normal(n)
        H2 = sp.csr_matrix(energy.hessian(q2))
        diff = float(abs(H2 - H).max()) if (H2 - H).nnz else 0.0
        rep.check(diff <= 1e-10 * max(hmax, 1e-300), f"has_constant_hessian is True but the hessian changes by {diff:.3e}")
    rep.raise_if_failed()


def _stage_class_checks(cls, base: type, rep: _Report) -> None:
    """What every stage class needs: a subclass of ``base`` (raises at once if not), a valid ``type`` name, a
    docstring and a doc string for every parameter."""
    if not rep.check(isinstance(cls, type) and issubclass(cls, base),
                     f"{cls!r} is not a subclass of smem_core.stages.{base.__name__}"):
        rep.raise_if_failed()
    rep.check(isinstance(cls.type, str) and cls.type.isidentifier(), f"type = {cls.type!r} is not a valid stage name")
    rep.check(bool(cls.doc()), "the class has no docstring (its first line documents the scene type)")
    undocumented = [name for name, p in cls.params.items() if not p.doc]
    rep.check(not undocumented, f"parameters without a doc string: {undocumented}")


# ---------------------------------------------------------------------- energy terms
class _TermAsEnergy:
    """A bound term seen as an :class:`~smem_core.energies.Energy` (for :func:`check_energy`)."""

    def __init__(self, term):
        self.term = term
        self.has_constant_hessian = bool(type(term).constant_hessian)

    def value(self, q):
        return self.term.value(q)

    def gradient(self, q):
        return np.asarray(self.term.gradient(q), dtype=float).reshape(-1)

    def hessian(self, q, project=False):
        return self.term.hessian(q, project)


def check_term(cls, config: dict | None = None, *, states: Callable | None = None, model: str = "box",
               seed: int = 0, rtol: float = 1e-5, h: float | None = None) -> None:
    """Conformance of an energy term class (:class:`smem_core.stages.Term`) on a small model.

    The term is built from ``config`` (its scene object without ``type``; defaults filled) and bound to
    :func:`small_system` of ``model``. ``states(system) -> [q (3N,) [m], ...]`` gives the states it is
    checked at (default: the rest state and two random perturbations of 1 % of the model length); a
    term that acts only near contact should pass states where it is active. An entry may be a pair
    ``(q_start, q)``: the step then starts at q_start (``begin_step``, dt = 0.01 s) and the term is checked
    at q (a lagged term, e.g. friction, away from the state it was lagged at). At each state: the term is
    valid and finite there; gradient and Hessian pass :func:`check_energy` (finite differences,
    symmetry, the projected Hessian PSD, ``constant_hessian`` honest); ``max_step`` along random
    directions is in (0, 1] (exactly 1 unless ``bounds_steps``) and every sampled point of the step it
    allows is valid. Raises ``AssertionError`` listing every failed check.
    """
    from .stages.term import Term

    rep = _Report(f"check_term({getattr(cls, '__name__', cls)!r})")
    _stage_class_checks(cls, Term, rep)
    rep.raise_if_failed()
    term = cls.from_config(dict(config or {}))
    system = small_system(model=model, terms=[term])
    rng = np.random.default_rng(seed)
    q0 = system.q0.reshape(-1)
    qs = list(states(system)) if states is not None else \
        [q0.copy()] + [q0 + 1e-2 * system.length * rng.standard_normal(q0.size) / np.sqrt(q0.size / 3)
                       for _ in range(2)]
    rep.check(len(qs) > 0, "states() gave no state")
    for i, q in enumerate(qs):
        start, q = (q if isinstance(q, tuple) else (q, q))
        q = np.asarray(q, dtype=float).reshape(-1)
        start = np.asarray(start, dtype=float).reshape(-1)
        term.begin_step(start, np.zeros_like(start), 0.0, 1e-2)
        if not rep.check(bool(term.valid(q)) and np.isfinite(term.value(q)),
                         f"state {i}: the term is not valid (or not finite) there"):
            continue
        try:
            check_energy(_TermAsEnergy(term), q, seed=seed + i, rtol=rtol, h=h)
        except AssertionError as exc:
            rep.check(False, f"state {i}: {exc}")
        for _ in range(3):
            d = 0.05 * system.length * rng.standard_normal(q.size) / np.sqrt(q.size / 3)
            a = float(term.max_step(q, d))
            if not rep.check(0.0 < a <= 1.0, f"state {i}: max_step = {a!r}, not in (0, 1]"):
                break
            if not type(term).bounds_steps:
                rep.check(a == 1.0, f"state {i}: max_step = {a!r} but bounds_steps is False (must be 1)")
            bad = [s for s in np.linspace(0.0, a, 9) if not term.valid(q + s * d)]
            rep.check(not bad, f"state {i}: max_step allowed {a:.3g} of a step, but the term is invalid at "
                               f"{bad[:3]} of it")
    rep.raise_if_failed()


# ---------------------------------------------------------------------- integrators
#: small models for checks: geometry and quadrature of a scene (fast to preprocess)
SMALL_MODELS = {
    "box": {"geometry": {"type": "box", "lower": [0.0, 0.0, 0.0], "upper": [0.2, 0.1, 0.1], "degree": 2},
            "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6}},
    "beam": {"geometry": {"type": "slab_beam", "length": 0.4, "width": 0.1, "height": 0.1, "slabs": 2, "degree": 2},
             "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 8}},
}
_SMALL_CACHE: dict = {}


def quadratic_displacement(X: np.ndarray) -> np.ndarray:
    """A fixed quadratic displacement field u(X) (k, 3) of positions X (k, 3) [length], small (1e-2 scale):
    every monomial of degree <= 2 appears in some component, for reproduction tests."""
    x, y, z = np.asarray(X, dtype=float).T
    return 1e-2 * np.stack([0.3 * x * y - 0.2 * z * z + 0.1 * x, x * x + 0.5 * y * z - 0.4 * y,
                            -0.7 * x * z + 0.2 * y * y + 0.3 * z], axis=1)


def control_points_for(km, u: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Control points (N, 3) whose surfaces pass through ``X + u(X)`` at every sample of the kinematic
    model ``km`` (least squares; asserts that the samples are matched to 1e-13, i.e. that the surfaces can
    carry the motion: true for any polynomial u of degree <= 2 on biquadratic or finer patches)."""
    J = km.sample_basis().toarray()
    Xs = km.sample_points()
    q = np.linalg.lstsq(J, Xs + u(Xs), rcond=None)[0]
    if not np.allclose(J @ q, Xs + u(Xs), atol=1e-13):
        raise AssertionError("the surfaces cannot carry the displacement exactly at the samples")
    return q


def small_discretisation(model: str = "box", order: int = 2):
    """A :class:`~smem_core.dynamics.Discretisation` of a small model (``"box"``: 6 biquadratic faces,
    162 DOFs; ``"beam"``: two unjoined slabs, 270 DOFs) with the paper's formulation, preprocessed once per
    process."""
    key = (model, int(order))
    if key not in _SMALL_CACHE:
        from .dynamics.discretisation import Discretisation
        from .pipeline import build

        # the paper's formulation: what these small systems check (integrators, materials, energies) does not
        # depend on it, and its error term couples the two unjoined slabs of "beam" by a blended map
        scene = {**SMALL_MODELS[model], "kinematics": {"order": int(order), "formulation": "paper"}}
        _SMALL_CACHE[key] = Discretisation.from_kinematic_model(build(scene))
    return _SMALL_CACHE[key]


def make_stage(kind: str, config: dict):
    """A registered stage from its kind and scene object, defaults filled:
    ``make_stage("load", {"type": "gravity"})``."""
    from .plugin_host import get_registry

    cls = get_registry().get(kind, config["type"])
    return cls.from_config(config)


def small_system(material: dict | None = None, *, model: str = "box", order: int = 2, loads=(), conditions=(),
                 kappa: float = 1.0, kappa_mass: float | None = None, terms=()):
    """A :class:`~smem_core.dynamics.MechanicalSystem` on :func:`small_discretisation`.

    material: a material scene object (default neo-Hookean, E = 1e5 Pa, nu = 0.3,
    rho = 1000); loads / conditions / terms: scene objects (dicts) or stage instances. Terms that
    need the model's surfaces get the small model's geometry.
    """
    from .dynamics.system import MechanicalSystem

    mat = make_stage("material", material or {"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3})
    ld = [x if not isinstance(x, dict) else make_stage("load", x) for x in loads]
    bc = [x if not isinstance(x, dict) else make_stage("boundary_condition", x) for x in conditions]
    tm = [x if not isinstance(x, dict) else make_stage("term", x) for x in terms]
    return MechanicalSystem.build(small_discretisation(model, order), [mat], ld, bc, kappa=kappa,
                                  kappa_mass=kappa_mass, terms=tm,
                                  load_model=lambda: make_stage("geometry", SMALL_MODELS[model]["geometry"]).load())


def check_integrator(cls, *, steps: int = 8, seed: int = 0, **params) -> None:
    """Conformance suite for an integrator class; raises ``AssertionError`` listing failed checks.

    params: its scene parameters (validated against ``cls.schema()``). On the
    small box of :func:`small_system` (neo-Hookean) it checks that: the class
    declares a schema, a docstring and documented parameters; ``step`` returns a
    new :class:`~smem_core.stages.integrator.State` one step and one
    ``time_step`` later without changing its argument; the rest state stays at
    rest (every coordinate within 1e-12 of the model size, velocities within
    1e-12 model sizes per step); and, for a dynamic integrator, that linear
    momentum is conserved in free flight (a translation plus a deformation
    velocity, no loads: relative change at most 1e-10) and that the total
    energy ``1/2 v^T M v + V(q)`` of a deformed, unforced, unconstrained box
    never grows (backward Euler dissipates). A static integrator must instead
    refuse an unconstrained model with an :class:`~smem_core.errors.SmemError`
    and balance a pinned, loaded one (residual below 1e-8 of the load).
    """
    from .linalg import blas_threads

    with blas_threads(1):  # see smem_core.linalg.blas_threads: one BLAS thread is faster on small systems
        _check_integrator(cls, steps=steps, seed=seed, **params)


def _check_integrator(cls, *, steps: int, seed: int, **params) -> None:
    import jsonschema

    from .dynamics.time_loop import run_steps
    from .errors import SmemError
    from .stages.integrator import Integrator, State

    name = getattr(cls, "__name__", repr(cls))
    rep = _Report(f"check_integrator({name}, type={getattr(cls, 'type', '?')!r})")
    _stage_class_checks(cls, Integrator, rep)
    try:
        jsonschema.validate({"type": cls.type, **params}, cls.schema())
    except jsonschema.ValidationError as exc:
        raise AssertionError(f"{rep.title}: the parameters {params} do not validate: {exc.message}") from None
    rep.raise_if_failed()

    def fresh():
        return cls.from_config(dict(params))

    rng = np.random.default_rng(seed)
    pin = {"type": "pin", "region": {"box": [[-1e-9, -1.0, -1.0], [1e-9, 1.0, 1.0]]}}
    # rest stays at rest ---------------------------------------------------------------
    system = small_system(conditions=[pin] if cls.static else [])
    size = system.length
    integ = fresh()
    integ.setup(system, steps)
    state = integ.initial_state(system)
    h = integ.time_step(steps)
    q_in, v_in = state.q.copy(), state.v.copy()

    def failed_at_rest(_state, exc):  # any failure at rest is a conformance failure
        raise AssertionError(f"{rep.title}: step() at rest raised {exc!r}") from None

    new = run_steps(integ, system, state, state.step + 1, failed=failed_at_rest).state
    rep.check(isinstance(new, State), f"step() returned {type(new).__name__}, not a State")
    rep.check(np.array_equal(state.q, q_in) and np.array_equal(state.v, v_in), "step() changed its input state")
    rep.check(new.step == state.step + 1, f"step() returned step {new.step}, expected {state.step + 1}")
    rep.check(abs(new.t - (state.t + h)) <= 1e-12 * max(1.0, abs(h)),
              f"step() advanced the time by {new.t - state.t}, time_step() is {h}")
    new = run_steps(integ, system, new, new.step + steps - 1).state
    dq = float(np.abs(new.q - system.q0).max())
    dv = float(np.abs(new.v).max())
    rep.check(dq <= 1e-12 * size, f"the rest state moved by {dq:.3e} m in {steps} steps (model size {size:.3g} m)")
    rep.check(dv * h <= 1e-12 * size, f"the rest state gained a velocity of {dv:.3e} m/s")
    if cls.static:
        free = small_system()
        try:
            fresh().setup(free, steps)
            refused = False
        except SmemError:
            refused = True
        rep.check(refused, "setup() accepted an unconstrained model for a static solve (it must raise SmemError)")
        loaded = small_system(loads=[{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}], conditions=[pin])
        integ = fresh()
        integ.setup(loaded, 1)
        st = run_steps(integ, loaded, integ.initial_state(loaded), 1).state
        g = loaded.potential_gradient(st.q.reshape(-1), st.t)[loaded.free_dofs]
        f = np.linalg.norm(loaded.external_force(st.t)[loaded.free_dofs])
        rep.check(np.linalg.norm(g) <= 1e-8 * f,
                  f"the static solution is not in equilibrium: residual {np.linalg.norm(g):.3e} N, load {f:.3e} N")
        rep.raise_if_failed()
        return
    # free flight conserves linear momentum ----------------------------------------------
    integ = fresh()
    integ.setup(system, steps)
    st0 = integ.initial_state(system)
    u = np.array([0.3, -0.2, 0.1])
    v0 = np.broadcast_to(u, system.q0.shape) + 0.05 * rng.standard_normal(system.q0.shape)
    st = State(q=st0.q, v=v0, t=0.0, step=0)
    p0 = system.momentum(st.v)
    drifts = [0.0]
    run_steps(integ, system, st, st.step + steps,
              after=lambda done: drifts.append(float(np.linalg.norm(system.momentum(done.state.v) - p0))))
    rel = max(drifts) / float(np.linalg.norm(p0))
    rep.check(rel <= 1e-10, f"linear momentum changed by {rel:.3e} (relative) in free flight over {steps} steps")
    # energy does not grow ---------------------------------------------------------------
    integ = fresh()
    integ.setup(system, steps)
    q1 = system.q0 + 0.02 * size * rng.standard_normal(system.q0.shape)
    st = State(q=q1, v=np.zeros_like(q1), t=0.0, step=0)

    def energy(s):
        return system.kinetic_energy(s.v) + system.potential(s.q.reshape(-1))

    H0 = energy(st)
    rep.check(np.isfinite(H0), "the deformed test state has a non-finite energy")
    Hs = [H0]
    run_steps(integ, system, st, st.step + steps, after=lambda done: Hs.append(energy(done.state)))
    growth = max(b - a for a, b in zip(Hs[:-1], Hs[1:]))
    rep.check(growth <= 1e-9 * H0, f"the energy grew by {growth:.3e} J in one step (energies {Hs})")
    rep.raise_if_failed()
