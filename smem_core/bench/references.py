"""Reference values that benchmark results are compared against.

Analytic references:

- a cantilever (:class:`Cantilever`) under its own weight: the Euler-Bernoulli
  static tip deflection ``w = q L^4 / (8 E I)`` with ``q = rho g A``, the same
  with the Timoshenko shear term ``q L^2 / (2 kappa G A)`` (Cowper's shear
  coefficient for a rectangle), the Euler-Bernoulli first bending frequency
  ``f1 = 1.87510407^2 / (2 pi L^2) sqrt(E I / (rho A))`` and the Timoshenko
  first frequency (shear and rotary inertia), the root of the clamped-free
  characteristic determinant; the Saint-Venant torsion constant of the
  rectangular section;
- exact volumes, centroids and inertia tensors of the generated solids
  (:func:`exact_solid`): sphere, torus, torus arc, cylinder, tube, box;
- the kinematic patch test (:func:`affine_patch_error`): an affine motion of
  the control points must be reproduced exactly by ``x(X)`` and ``F``.

Units are SI where a quantity has units (lengths in metres unless the model
says otherwise); inertia tensors are per unit density, about the centroid.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.optimize

#: first root of ``cos(x) cosh(x) = -1`` (clamped-free beam)
BETA1_L = 1.8751040687119611

#: 3-D linear-elastic tip deflection of the reference cantilever (docs/design.md section 13) at E = 1e8 Pa
#: (quadratic tetrahedra, refined and extrapolated) [m]
DESIGN_TIP_DEFLECTION = 0.014722
#: its first bending frequency [Hz]
DESIGN_FIRST_FREQUENCY = 5.0912


@dataclass(frozen=True)
class Cantilever:
    """A straight beam along x from 0 to ``length``, clamped at x = 0, loaded by gravity along -y.

    width: section size along y (the bending direction) [m]; height: along z [m];
    youngs_modulus [Pa], poisson_ratio, density [kg/m^3], gravity: |g| [m/s^2].
    Defaults: the reference beam of docs/design.md section 13 (E = 1e8 Pa).
    """

    length: float = 1.0
    width: float = 0.1
    height: float = 0.1
    youngs_modulus: float = 1e8
    poisson_ratio: float = 0.3
    density: float = 1000.0
    gravity: float = 9.8

    # ------------------------------------------------------------ section
    @property
    def area(self) -> float:
        """Section area A [m^2]."""
        return self.width * self.height

    @property
    def second_moment(self) -> float:
        """Second moment of area for bending in y, ``I = height width^3 / 12`` [m^4]."""
        return self.height * self.width ** 3 / 12.0

    @property
    def shear_modulus(self) -> float:
        """``G = E / (2 (1 + nu))`` [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def shear_coefficient(self) -> float:
        """Cowper's shear coefficient of a rectangle, ``kappa = 10 (1 + nu) / (12 + 11 nu)``."""
        nu = self.poisson_ratio
        return 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu)

    @property
    def line_load(self) -> float:
        """Self-weight per unit length ``q = rho g A`` [N/m]."""
        return self.density * self.gravity * self.area

    # ------------------------------------------------------------ static
    def euler_bernoulli_tip_deflection(self) -> float:
        """``q L^4 / (8 E I)`` [m] (downwards; returned positive)."""
        return self.line_load * self.length ** 4 / (8.0 * self.youngs_modulus * self.second_moment)

    def timoshenko_tip_deflection(self) -> float:
        """Euler-Bernoulli plus the shear deflection ``q L^2 / (2 kappa G A)`` [m]."""
        shear = self.line_load * self.length ** 2 / (2.0 * self.shear_coefficient * self.shear_modulus * self.area)
        return self.euler_bernoulli_tip_deflection() + shear

    # ------------------------------------------------------------ modal
    def euler_bernoulli_frequency(self) -> float:
        """First bending frequency ``(beta1 L)^2 / (2 pi L^2) sqrt(E I / (rho A))`` [Hz]."""
        EI = self.youngs_modulus * self.second_moment
        return BETA1_L ** 2 / (2.0 * math.pi * self.length ** 2) * math.sqrt(EI / (self.density * self.area))

    def _timoshenko_determinant(self, omega: float) -> float:
        """Boundary determinant of the clamped-free Timoshenko beam at angular frequency omega.

        With ``a = rho omega^2 / (kappa G)``, ``b = rho omega^2 / E``, ``s = kappa G A / (E I)``, free
        vibration ``w'' = phi' - a w``, ``phi'' = -s (w' - phi) - b phi`` has the wave numbers
        ``lambda^2 = mu``, ``mu^2 + (a + b) mu + a (b - s) = 0``: ``mu = alpha^2 > 0`` and
        ``mu = -beta^2 < 0`` below the cut-off ``b < s``. Then
        ``w = C1 ch + C2 sh + C3 cos + C4 sin`` and
        ``phi = k1 (C1 sh + C2 ch) + k2 (C3 sin - C4 cos)``, ``k1 = (alpha^2 + a) / alpha``,
        ``k2 = (a - beta^2) / beta``, with the hyperbolic functions divided by ``cosh(alpha L)`` so
        every entry stays bounded. Rows: ``w(0) = 0``, ``phi(0) = 0``, ``phi'(L) = 0``,
        ``w'(L) - phi(L) = 0``.
        """
        E, rho, A, I = self.youngs_modulus, self.density, self.area, self.second_moment
        kG = self.shear_coefficient * self.shear_modulus
        L = self.length
        a, b, s = rho * omega ** 2 / kG, rho * omega ** 2 / E, kG * A / (E * I)
        disc = math.sqrt((a + b) ** 2 - 4.0 * a * (b - s))
        alpha = math.sqrt(0.5 * (-(a + b) + disc))
        beta = math.sqrt(0.5 * ((a + b) + disc))
        k1 = (alpha ** 2 + a) / alpha
        k2 = (a - beta ** 2) / beta
        sech = 1.0 / math.cosh(alpha * L)
        t = math.tanh(alpha * L)
        c, sn = math.cos(beta * L), math.sin(beta * L)
        D = np.array([
            [sech, 0.0, 1.0, 0.0],
            [0.0, k1 * sech, 0.0, -k2],
            [k1 * alpha, k1 * alpha * t, k2 * beta * c, k2 * beta * sn],
            [(alpha - k1) * t, alpha - k1, -(beta + k2) * sn, (beta + k2) * c],
        ])
        return float(np.linalg.det(D))

    def timoshenko_frequency(self) -> float:
        """First bending frequency of the Timoshenko beam (shear and rotary inertia) [Hz].

        The lowest root of the clamped-free determinant, bracketed below the
        Euler-Bernoulli frequency (shear and rotary inertia only lower it).
        """
        w_eb = 2.0 * math.pi * self.euler_bernoulli_frequency()
        grid = np.linspace(0.3 * w_eb, 1.001 * w_eb, 300)
        vals = [self._timoshenko_determinant(w) for w in grid]
        for lo, hi, flo, fhi in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]):
            if flo == 0.0:
                return lo / (2.0 * math.pi)
            if flo * fhi < 0.0:
                return scipy.optimize.brentq(self._timoshenko_determinant, lo, hi, xtol=1e-13) / (2.0 * math.pi)
        raise RuntimeError("no Timoshenko root below the Euler-Bernoulli frequency")

    def euler_bernoulli_period(self) -> float:
        """``1 / f1`` [s]."""
        return 1.0 / self.euler_bernoulli_frequency()

    # ------------------------------------------------------------ torsion
    def torsion_constant(self) -> float:
        """Saint-Venant torsion constant J of the rectangular section [m^4] (series solution,
        Timoshenko & Goodier): ``J = a b^3 [1/3 - (64 / pi^5) (b/a) sum_n tanh(n pi a / 2b) / n^5]``,
        n odd, a >= b the sides."""
        a, b = max(self.width, self.height), min(self.width, self.height)
        n = np.arange(1, 400, 2, dtype=float)
        s = np.sum(np.tanh(n * math.pi * a / (2.0 * b)) / n ** 5)
        return a * b ** 3 * (1.0 / 3.0 - 64.0 / math.pi ** 5 * (b / a) * s)

    def torsion_energy(self, angle: float) -> float:
        """Strain energy ``G J angle^2 / (2 L)`` of a free-warping twist by ``angle`` [rad] of the end [J]."""
        return self.shear_modulus * self.torsion_constant() * angle ** 2 / (2.0 * self.length)

    # ------------------------------------------------------------ summary
    def summary(self) -> dict:
        """JSON-ready parameters and analytic references."""
        return {
            "parameters": asdict(self),
            "euler_bernoulli_tip_deflection": self.euler_bernoulli_tip_deflection(),
            "timoshenko_tip_deflection": self.timoshenko_tip_deflection(),
            "euler_bernoulli_frequency": self.euler_bernoulli_frequency(),
            "timoshenko_frequency": self.timoshenko_frequency(),
            "torsion_constant": self.torsion_constant(),
        }

    def is_design_beam(self) -> bool:
        """True for the reference beam of docs/design.md section 13 at E = 1e8 Pa (whose 3-D converged values are known)."""
        ref = Cantilever()
        return all(math.isclose(getattr(self, k), getattr(ref, k), rel_tol=1e-12) for k in asdict(ref))

    @classmethod
    def from_scene(cls, data: dict) -> "Cantilever":
        """The beam a scene describes: a ``slab_beam`` (or ``box`` from x = 0) geometry along x, the first
        material, and the gravity load (|g|). ``data``: a scene dict, raw or loaded; the keys it leaves out
        take their stages' declared defaults, and a scene without a material or a gravity load takes the
        class's (the design beam's) Young's modulus, Poisson's ratio, density and gravity."""
        from ..params import fill_defaults
        from ..plugin_host import get_registry

        registry = get_registry()

        def filled(kind: str, cfg: dict) -> dict:
            return fill_defaults(registry.get(kind, cfg["type"]).params, cfg)

        geo = data["geometry"]
        if geo["type"] in ("slab_beam", "box"):
            geo = filled("geometry", geo)
        if geo["type"] == "slab_beam":
            if geo["axis"] != "x":
                raise ValueError("the cantilever reference expects a beam along x")
            length, width, height = geo["length"], geo["width"], geo["height"]
        elif geo["type"] == "box":
            lo, hi = np.asarray(geo["lower"], float), np.asarray(geo["upper"], float)
            if abs(lo[0]) > 0 or not (np.isclose(lo[1], -hi[1]) and np.isclose(lo[2], -hi[2])):
                raise ValueError("the cantilever reference expects a box from x = 0 centred on the x axis")
            length, width, height = hi - lo
        else:
            raise ValueError(f"the cantilever reference cannot read a {geo['type']!r} geometry; use slab_beam or box")
        mats = data.get("materials") or []
        m = filled("material", mats[0]) if mats else {}
        g = cls.gravity
        for load in data.get("loads") or []:
            if load.get("type") == "gravity":
                g = float(np.linalg.norm(filled("load", load)["acceleration"]))
        return cls(length=float(length), width=float(width), height=float(height),
                   youngs_modulus=float(m.get("youngs_modulus", cls.youngs_modulus)),
                   poisson_ratio=float(m.get("poisson_ratio", cls.poisson_ratio)),
                   density=float(m.get("density", cls.density)), gravity=g)


# ---------------------------------------------------------------------- exact solids
@dataclass(frozen=True)
class ExactSolid:
    """Volume [L^3], centroid (3,) [L] and inertia tensor per unit density about the centroid (3, 3) [L^5]."""

    name: str
    volume: float
    centroid: np.ndarray
    inertia: np.ndarray

    def errors(self, volume: float, centroid: np.ndarray, inertia: np.ndarray) -> dict:
        """Relative volume error, centroid distance over ``volume^(1/3)``, and relative Frobenius
        inertia error (all dimensionless, >= 0)."""
        scale = self.volume ** (1.0 / 3.0)
        return {
            "volume": abs(volume - self.volume) / self.volume,
            "centroid": float(np.linalg.norm(np.asarray(centroid) - self.centroid)) / scale,
            "inertia": float(np.linalg.norm(np.asarray(inertia) - self.inertia) / np.linalg.norm(self.inertia)),
        }


def _diag_inertia(volume: float, center, ixx: float, iyy: float, izz: float, name: str) -> ExactSolid:
    return ExactSolid(name, float(volume), np.asarray(center, dtype=float), volume * np.diag([ixx, iyy, izz]))


def sphere(radius: float = 1.0, center=(0.0, 0.0, 0.0)) -> ExactSolid:
    """``V = 4/3 pi R^3``, ``I = 2/5 V R^2`` about every axis."""
    V = 4.0 / 3.0 * math.pi * radius ** 3
    i = 0.4 * radius ** 2
    return _diag_inertia(V, center, i, i, i, "sphere")


def torus(major: float = 1.0, minor: float = 0.25, center=(0.0, 0.0, 0.0)) -> ExactSolid:
    """Ring torus about z: ``V = 2 pi^2 R a^2``, ``I_zz = V (R^2 + 3/4 a^2)``, ``I_xx = V (R^2/2 + 5/8 a^2)``."""
    R, a = major, minor
    V = 2.0 * math.pi ** 2 * R * a ** 2
    ixx = 0.5 * R ** 2 + 0.625 * a ** 2
    return _diag_inertia(V, center, ixx, ixx, R ** 2 + 0.75 * a ** 2, "torus")


def cylinder(radius: float = 0.5, height: float = 1.0, center=(0.0, 0.0, 0.0)) -> ExactSolid:
    """Cylinder along z: ``V = pi r^2 h``, ``I_zz = V r^2 / 2``, ``I_xx = V (3 r^2 + h^2) / 12``."""
    V = math.pi * radius ** 2 * height
    ixx = (3.0 * radius ** 2 + height ** 2) / 12.0
    return _diag_inertia(V, center, ixx, ixx, 0.5 * radius ** 2, "cylinder")


def tube(inner: float = 0.4, outer: float = 0.5, height: float = 1.0, center=(0.0, 0.0, 0.0)) -> ExactSolid:
    """Hollow tube along z (radii a < b): ``V = pi (b^2 - a^2) h``, ``I_zz = V (a^2 + b^2) / 2``,
    ``I_xx = V (3 (a^2 + b^2) + h^2) / 12``."""
    a, b = inner, outer
    V = math.pi * (b ** 2 - a ** 2) * height
    ixx = (3.0 * (a ** 2 + b ** 2) + height ** 2) / 12.0
    return _diag_inertia(V, center, ixx, ixx, 0.5 * (a ** 2 + b ** 2), "tube")


def truncated_sphere(radius: float = 0.5, half_height: float = 0.3, center=(0.0, 0.0, 0.0)) -> ExactSolid:
    """The sphere between ``z = +-h`` (disks of radius ``r(z)^2 = R^2 - z^2``, integrated over z):
    ``V = pi (2 h R^2 - 2 h^3 / 3)``, ``int (x^2 + y^2) = pi/2 (2 h R^4 - 4/3 R^2 h^3 + 2/5 h^5)``,
    ``int z^2 = pi (2/3 R^2 h^3 - 2/5 h^5)``; ``I_xx = int (x^2 + y^2) / 2 + int z^2``."""
    R, h = float(radius), float(half_height)
    V = math.pi * (2.0 * h * R ** 2 - 2.0 * h ** 3 / 3.0)
    izz = 0.5 * math.pi * (2.0 * h * R ** 4 - 4.0 / 3.0 * R ** 2 * h ** 3 + 0.4 * h ** 5)
    ixx = 0.5 * izz + math.pi * (2.0 / 3.0 * R ** 2 * h ** 3 - 0.4 * h ** 5)
    return _diag_inertia(V, center, ixx / V, ixx / V, izz / V, "truncated_sphere")


def torus_arc(major: float = 1.0, minor: float = 0.05, angle: float = 90.0, center=(0.0, 0.0, 0.0)) -> ExactSolid:
    """The ring-torus arc about z from azimuth 0 to ``angle`` [degrees] (tube radius a, centre-line radius R):
    ``V = pi a^2 R t``; with ``D = int r^2 dA = pi a^2 (R^2 + a^2/4)`` and ``D3 = int r^3 dA =
    pi a^2 R (R^2 + 3 a^2 / 4)`` over the section (r the distance from z), the centroid is
    ``D (sin t, 1 - cos t, 0) / V`` and the second moments about the axis' origin are
    ``int x^2 = D3 (t/2 + sin 2t / 4)``, ``int y^2 = D3 (t/2 - sin 2t / 4)``, ``int x y = D3 sin^2 t / 2``,
    ``int z^2 = t R pi a^4 / 4`` (Pappus-Guldin, polar coordinates)."""
    R, a, t = float(major), float(minor), math.radians(float(angle))
    V = math.pi * a * a * R * t
    D = math.pi * a * a * (R * R + 0.25 * a * a)
    D3 = math.pi * a * a * R * (R * R + 0.75 * a * a)
    c = np.array([D * math.sin(t) / V, D * (1.0 - math.cos(t)) / V, 0.0])
    sxy = D3 * math.sin(t) ** 2 / 2.0
    S = np.array([[D3 * (t / 2 + math.sin(2 * t) / 4), sxy, 0.0],
                  [sxy, D3 * (t / 2 - math.sin(2 * t) / 4), 0.0],
                  [0.0, 0.0, t * R * math.pi * a ** 4 / 4.0]])
    S -= V * np.outer(c, c)  # about the centroid
    return ExactSolid("torus_arc", V, c + np.asarray(center, dtype=float), np.trace(S) * np.eye(3) - S)


def box(lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0)) -> ExactSolid:
    """Box with sides (a, b, c): ``V = a b c``, ``I_xx = V (b^2 + c^2) / 12`` etc."""
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    a, b, c = hi - lo
    V = a * b * c
    return _diag_inertia(V, 0.5 * (lo + hi), (b * b + c * c) / 12.0, (a * a + c * c) / 12.0, (a * a + b * b) / 12.0,
                         "box")


def slab_beam(length: float = 1.0, width: float = 0.1, height: float = 0.1, axis: str = "x", **_ignored) -> ExactSolid:
    """The box a slab beam fills (along ``axis``, section centred on it)."""
    k = "xyz".index(axis)
    lo = np.zeros(3)
    hi = np.zeros(3)
    hi[k] = length
    lo[(k + 1) % 3], hi[(k + 1) % 3] = -0.5 * width, 0.5 * width
    lo[(k + 2) % 3], hi[(k + 2) % 3] = -0.5 * height, 0.5 * height
    s = box(lo, hi)
    return ExactSolid("slab_beam", s.volume, s.centroid, s.inertia)


_SOLIDS = {"sphere": sphere, "torus": torus, "cylinder": cylinder, "tube": tube, "torus_arc": torus_arc,
           "truncated_sphere": truncated_sphere, "box": box,
           "slab_beam": slab_beam}


def exact_solid(geometry: dict) -> ExactSolid:
    """The exact solid of a generator geometry config (``{"type": "sphere", "radius": ...}``)."""
    kind = geometry.get("type")
    if kind not in _SOLIDS:
        raise ValueError(f"no exact solid for geometry type {kind!r}; known: {', '.join(_SOLIDS)}")
    from ..stages.geometry import SHARED_PARAMS

    # placement and refinement leave the exact solid of an unplaced generator as it is only at their defaults
    moved = [k for k in SHARED_PARAMS if geometry.get(k) not in (None, SHARED_PARAMS[k].default)]
    if moved:
        raise ValueError(f"no exact solid for a {kind} with {', '.join(moved)} set")
    params = {k: v for k, v in geometry.items()
              if k not in ("type", "divisions", "degree", "slabs", *SHARED_PARAMS)}
    return _SOLIDS[kind](**params)


# ---------------------------------------------------------------------- patch test
def affine_patch_error(kin, A: np.ndarray | None = None, t: np.ndarray | None = None) -> dict:
    """Errors of the kinematics ``kin`` (a :class:`~smem_core.pipeline.KinematicModel`) on the affine
    motion ``q = q0 A^T + t``: exact answers ``x(X) = A X + t`` and ``F = A`` at the quadrature points.

    Returns the largest position error over the model size and the largest ``|F - A|`` (both
    dimensionless; round-off level for a correct method).
    """
    if A is None:
        A = np.array([[1.10, 0.20, -0.05], [0.03, 0.90, 0.15], [-0.10, 0.07, 1.05]])
    if t is None:
        t = np.array([0.3, -0.2, 0.1])
    q = kin.q0 @ A.T + t
    X = kin.quadrature_points
    size = float(np.linalg.norm(np.ptp(kin.q0, axis=0)))
    x = kin.deform(q)
    F = kin.deformation_gradient(q)
    return {
        "position": float(np.max(np.abs(x - (X @ A.T + t)))) / size,
        "gradient": float(np.max(np.abs(F - A[None]))),
    }
