"""The FEM peer: the cantilever solved with tetrahedral finite elements (scikit-fem).

The beam of a :class:`~smem_core.bench.references.Cantilever` is meshed as a
structured grid of ``nx x ny x nz`` hexahedra, each split into six
tetrahedra (:meth:`skfem.MeshTet.init_tensor`); linear (``"P1"``) or
quadratic (``"P2"``) vector elements, linear isotropic elasticity, clamped at
x = 0 (every degree of freedom on that face), gravity along -y.

:func:`solve_cantilever` gives two answers, each timed by stage: the static tip deflection (the -y
displacement at the centre of the tip face, ``(L, 0, 0)``, and its mean over
the face) from one sparse LU factorisation of the stiffness, and the first
eigenfrequency from ``scipy.sparse.linalg.eigsh`` in shift-invert mode about
0 reusing that factorisation. These are measured in the same run as smem's
results and plotted on the same axes. :func:`solve_twist` gives the strain
energy of a small rigid twist of the free end (the twist suite's reference).

scikit-fem is the optional dependency ``smem[bench]``.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import SmemError
from .references import Cantilever

ELEMENTS = ("P1", "P2")


def _skfem():
    try:
        import skfem
    except ImportError:  # pragma: no cover - depends on the environment
        raise SmemError("the FEM peer needs scikit-fem: pip install 'smem[bench]'") from None
    return skfem


@dataclass
class FemResult:
    """One FEM solve of the cantilever.

    element: "P1" or "P2"; divisions: hexahedra (nx, ny, nz) before the split;
    tetrahedra, dofs (free + clamped scalar unknowns), free_dofs;
    tip_deflection: -u_y at (L, 0, 0) [m]; tip_deflection_mean: -u_y averaged over the tip face [m];
    first_frequency, second_frequency, third_frequency [Hz] (the three lowest; None when not asked);
    twist_energy [J] (:func:`solve_twist` only);
    seconds: per stage (mesh, assembly, factor, static_solve, eigen_solve) and the totals
    ``static`` (mesh + assembly + factor + static_solve) and ``modal`` (mesh + assembly + factor + eigen_solve).
    """

    element: str
    divisions: tuple[int, int, int]
    tetrahedra: int
    dofs: int
    free_dofs: int
    tip_deflection: float | None = None
    tip_deflection_mean: float | None = None
    first_frequency: float | None = None
    second_frequency: float | None = None
    third_frequency: float | None = None
    twist_energy: float | None = None
    seconds: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["divisions"] = list(self.divisions)
        return d


def beam_mesh(beam: Cantilever, divisions):
    """The structured tetrahedral mesh of ``[0, L] x [-w/2, w/2] x [-h/2, h/2]``: 6 nx ny nz tetrahedra."""
    skfem = _skfem()
    nx, ny, nz = (int(n) for n in divisions)
    if min(nx, ny, nz) < 1:
        raise SmemError(f"FEM peer: divisions must be three integers >= 1, got {list(divisions)!r}")
    return skfem.MeshTet.init_tensor(
        np.linspace(0.0, beam.length, nx + 1),
        np.linspace(-0.5 * beam.width, 0.5 * beam.width, ny + 1),
        np.linspace(-0.5 * beam.height, 0.5 * beam.height, nz + 1),
    )


def factor(Kf):
    """Sparse LU of the free stiffness (symmetric ordering, no pivoting: K is positive definite)."""
    import scipy.sparse.linalg as spla

    return spla.splu(Kf, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def frequencies(Kf, Mf, lu, count: int) -> list[float]:
    """The ``count`` lowest eigenfrequencies [Hz] of (Kf, Mf), ascending, by shift-invert Lanczos about 0 on the
    factor ``lu`` of Kf."""
    import scipy.sparse.linalg as spla

    op = spla.LinearOperator(Kf.shape, matvec=lu.solve, dtype=float)
    vals = spla.eigsh(Kf, k=int(count), M=Mf, sigma=0.0, which="LM", OPinv=op, return_eigenvectors=False)
    return [float(math.sqrt(float(v)) / (2.0 * math.pi)) for v in np.sort(vals)]


def solve_cantilever(beam: Cantilever, element: str = "P2", divisions=(20, 2, 2), *, static: bool = True,
                     modal: bool = True) -> FemResult:
    """Solve the cantilever on a structured tetrahedral mesh; see the module docstring."""
    skfem = _skfem()
    from skfem.helpers import dot
    from skfem.models.elasticity import lame_parameters, linear_elasticity

    if element not in ELEMENTS:
        raise SmemError(f"FEM peer: element must be one of {', '.join(ELEMENTS)}, got {element!r}")
    p = 1 if element == "P1" else 2
    sec: dict[str, float] = {}

    t0 = time.perf_counter()
    mesh = beam_mesh(beam, divisions)
    base = skfem.ElementTetP1() if p == 1 else skfem.ElementTetP2()
    vec = skfem.ElementVector(base)
    # exact integration: stiffness of degree 2 (p - 1), mass and load of degree 2 p
    kb = skfem.Basis(mesh, vec, intorder=max(2 * (p - 1), 1))
    mb = skfem.Basis(mesh, vec, intorder=2 * p)
    sec["mesh"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    K = skfem.asm(linear_elasticity(*lame_parameters(beam.youngs_modulus, beam.poisson_ratio)), kb)
    rho, g = beam.density, beam.gravity

    @skfem.LinearForm
    def weight(v, w):
        return -rho * g * v[1]

    f = skfem.asm(weight, mb)
    M = None
    if modal:
        @skfem.BilinearForm
        def mass(u, v, w):
            return rho * dot(u, v)

        M = skfem.asm(mass, mb)
    clamped = kb.get_dofs(lambda x: x[0] < 1e-12 * beam.length).all()
    free = kb.complement_dofs(clamped)
    Kf = K[free][:, free].tocsc()
    sec["assembly"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    lu = factor(Kf)
    sec["factor"] = time.perf_counter() - t0

    res = FemResult(element=element, divisions=tuple(int(n) for n in divisions), tetrahedra=int(mesh.t.shape[1]),
                    dofs=int(K.shape[0]), free_dofs=int(free.size))
    if static:
        t0 = time.perf_counter()
        u = np.zeros(K.shape[0])
        u[free] = lu.solve(f[free])
        sec["static_solve"] = time.perf_counter() - t0
        tip = kb.probes(np.array([[beam.length], [0.0], [0.0]]))
        res.tip_deflection = float(-(tip @ u)[1])
        res.tip_deflection_mean = _tip_face_mean(skfem, mesh, vec, u, beam)
    if modal:
        t0 = time.perf_counter()
        res.first_frequency, res.second_frequency, res.third_frequency = frequencies(Kf, M[free][:, free].tocsc(),
                                                                                    lu, 3)
        sec["eigen_solve"] = time.perf_counter() - t0
    common = sec["mesh"] + sec["assembly"] + sec["factor"]
    if static:
        sec["static"] = common + sec["static_solve"]
    if modal:
        sec["modal"] = common + sec["eigen_solve"]
    res.seconds = sec
    return res


def solve_twist(beam: Cantilever, element: str = "P2", divisions=(20, 2, 2), angle: float = 0.01) -> FemResult:
    """Strain energy of the beam clamped at x = 0 with its end x = L turned rigidly by a small ``angle``
    [rad] about the x axis (linearised: ``u = angle (0, -z, y)`` on the end face, warping restrained at
    both ends). Returns a :class:`FemResult` with ``twist_energy`` [J] and the stage seconds
    (``static`` = mesh + assembly + factor + solve)."""
    skfem = _skfem()
    from skfem.models.elasticity import lame_parameters, linear_elasticity

    if element not in ELEMENTS:
        raise SmemError(f"FEM peer: element must be one of {', '.join(ELEMENTS)}, got {element!r}")
    p = 1 if element == "P1" else 2
    sec: dict[str, float] = {}
    t0 = time.perf_counter()
    mesh = beam_mesh(beam, divisions)
    vec = skfem.ElementVector(skfem.ElementTetP1() if p == 1 else skfem.ElementTetP2())
    basis = skfem.Basis(mesh, vec, intorder=max(2 * (p - 1), 1))
    sec["mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    K = skfem.asm(linear_elasticity(*lame_parameters(beam.youngs_modulus, beam.poisson_ratio)), basis)
    tol = 1e-12 * beam.length
    start = basis.get_dofs(lambda x: x[0] < tol).all()
    end = basis.get_dofs(lambda x: x[0] > beam.length - tol)
    u = np.zeros(K.shape[0])
    # nodal (and edge-midpoint) DOFs of the end face: u = angle * (0, -z, y) there (u_x stays 0)
    coords = basis.doflocs
    uy, uz = end.all("u^2"), end.all("u^3")
    u[uy] = -angle * coords[2, uy]
    u[uz] = angle * coords[1, uz]
    fixed = np.union1d(start, end.all())
    free = basis.complement_dofs(fixed)
    K = K.tocsr()
    Kff = K[free][:, free].tocsc()
    rhs = -(K[free][:, fixed] @ u[fixed])
    sec["assembly"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    lu = factor(Kff)
    sec["factor"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    u[free] = lu.solve(rhs)
    sec["static_solve"] = time.perf_counter() - t0
    sec["static"] = sec["mesh"] + sec["assembly"] + sec["factor"] + sec["static_solve"]
    res = FemResult(element=element, divisions=tuple(int(n) for n in divisions), tetrahedra=int(mesh.t.shape[1]),
                    dofs=int(K.shape[0]), free_dofs=int(free.size), seconds=sec)
    res.twist_energy = float(0.5 * u @ (K @ u))
    return res


def _tip_face_mean(skfem, mesh, element, u: np.ndarray, beam: Cantilever) -> float:
    """-u_y averaged over the face x = L (a facet integral of the displacement over the face area)."""
    facets = mesh.facets_satisfying(lambda x: np.isclose(x[0], beam.length))
    fb = skfem.FacetBasis(mesh, element, facets=facets)

    @skfem.Functional
    def uy(w):
        return w["u"][1]

    @skfem.Functional
    def one(w):
        return 1.0 + 0.0 * w.x[0]

    return float(-uy.assemble(fb, u=fb.interpolate(u)) / one.assemble(fb))


def richardson(values: list[float], sizes: list[float]) -> dict:
    """Extrapolate the last three of a sequence of answers at mesh sizes ``h`` to ``h -> 0``.

    The observed order ``p`` solves ``(v2 - v1) / (v3 - v2) = (h1^p - h2^p) / (h2^p - h3^p)``;
    the limit is ``v3 + (v3 - v2) h3^p / (h2^p - h3^p)``. Returns ``{"value", "order"}``
    (None when fewer than three answers or the differences do not shrink monotonically).
    """
    if len(values) < 3:
        return {"value": None, "order": None}
    (v1, v2, v3), (h1, h2, h3) = values[-3:], sizes[-3:]
    d1, d2 = v2 - v1, v3 - v2
    if d1 == 0.0 or d2 == 0.0 or d1 * d2 < 0 or abs(d2) >= abs(d1):
        return {"value": None, "order": None}
    import scipy.optimize

    def gap(p):
        return (h1 ** p - h2 ** p) / (h2 ** p - h3 ** p) - d1 / d2

    try:
        order = scipy.optimize.brentq(gap, 0.05, 12.0)
    except ValueError:
        return {"value": None, "order": None}
    value = v3 + d2 * h3 ** order / (h2 ** order - h3 ** order)
    return {"value": float(value), "order": float(order)}
