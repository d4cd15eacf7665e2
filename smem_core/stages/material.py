"""Constitutive models: energy density, stress and tangent of a deformation gradient.

A material is small: its parameters, the scalars derived
from them (:meth:`Material.coefficients`) and four taichi functions, written
as ``@staticmethod`` + ``@ti.func`` and taking ``(F, c)``: F the 3x3
deformation gradient, c the coefficient vector (one entry per
``coefficient_names``, in their units):

- ``valid(F, c)``: whether the material is defined at F (default: everywhere);
  where it is not, the evaluation reports ``psi = +inf`` and zero P and dP/dF.
- ``psi(F, c)``: energy density per unit rest volume [J/m^3].
- ``stress(F, c)``: first Piola-Kirchhoff stress ``P[i, j] = dpsi/dF[i, j]`` (3x3) [Pa].
- ``tangent(F, c)``: ``D[3 i + j, 3 k + l] = dP[i, j]/dF[k, l]`` (9x9) [Pa].

Optionally ``fused(F, c, order: ti.template()) -> (psi, P, D)`` computes all
three at once (P, D meaningful up to ``order``) for a material whose functions
share expensive work, such as an SVD; the kernel then calls it instead.

Write the taichi functions in a module without ``from __future__ import
annotations`` (taichi reads ``ti.template()`` annotations at definition).
The quadrature loop that calls them is generic
(:func:`smem_core.kernels.materials.evaluate`, taking the class as a
``ti.template()``, so coefficients are runtime values and instances of one
class share a compiled kernel); ``smem_core.testing.check_material`` is the
conformance suite.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import taichi as ti

from ..params import Param
from .base import Stage

#: parameters every material has
COMMON_MATERIAL_PARAMS = {
    "youngs_modulus": Param("number", "Young's modulus", unit="Pa", exclusive_minimum=0),
    "poisson_ratio": Param("number", "Poisson's ratio", default=0.3, minimum=0, exclusive_maximum=0.5),
    "density": Param("number", "mass density", default=1000.0, unit="kg/m^3", exclusive_minimum=0),
    "parts": Param(
        "json",
        'the parts made of this material: "all", or a list of part indices or names',
        default="all",
        schema={"oneOf": [{"const": "all"}, {"type": "array", "items": {"type": ["integer", "string"]}, "minItems": 1}]},
    ),
}


def lame_parameters(youngs_modulus: float, poisson_ratio: float) -> tuple[float, float]:
    """Lame ``(mu, lambda)`` [Pa] from Young's modulus E [Pa] and Poisson's ratio nu.

    ``mu = E / (2 (1 + nu))``, ``lambda = E nu / ((1 + nu)(1 - 2 nu))``.
    """
    E, nu = float(youngs_modulus), float(poisson_ratio)
    return E / (2.0 * (1.0 + nu)), E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))


class Material(Stage):
    """An elastic material: ``psi(F)``, ``P = dpsi/dF`` and ``dP/dF``."""

    kind = "material"
    params = COMMON_MATERIAL_PARAMS
    #: names of the entries of the coefficient vector ``c`` the taichi functions receive
    coefficient_names: ClassVar[tuple[str, ...]] = ("mu", "lam")
    #: True when psi is quadratic in F, so dP/dF does not depend on F (an integrator may factor once)
    constant_tangent: ClassVar[bool] = False
    #: True when ``psi(R F) = psi(F)`` for every rotation R (frame indifference); False only for
    #: a small-strain model, which is invariant under infinitesimal rotations only
    rotation_invariant: ClassVar[bool] = True

    # parameters ----------------------------------------------------------------
    def param(self, name: str) -> Any:
        """The configured value of parameter ``name``, or its declared default."""
        if name in self.config:
            return self.config[name]
        p = self.params.get(name)
        if p is None:
            raise KeyError(f"{type(self).__name__} has no parameter {name!r}")
        if p.required:
            raise ValueError(f'material "{self.type}": parameter {name!r} is required')
        return p.default

    @property
    def youngs_modulus(self) -> float:
        """E [Pa]."""
        return float(self.param("youngs_modulus"))

    @property
    def poisson_ratio(self) -> float:
        """nu (dimensionless)."""
        return float(self.param("poisson_ratio"))

    @property
    def density(self) -> float:
        """rho [kg/m^3]."""
        return float(self.param("density"))

    def lame(self) -> tuple[float, float]:
        """Small-strain Lame parameters ``(mu, lambda)`` [Pa]: the linear elasticity this material
        reduces to at ``F = I`` (``check_material`` verifies the tangent against them)."""
        return lame_parameters(self.youngs_modulus, self.poisson_ratio)

    def coefficients(self) -> np.ndarray:
        """The vector ``c`` passed to the taichi functions, ordered as ``coefficient_names``."""
        return np.array(self.lame(), dtype=np.float64)

    # taichi functions (subclasses define psi, stress and tangent) -----------------
    @staticmethod
    @ti.func
    def valid(F, c):
        """1 where the material is defined at F (default: everywhere)."""
        return 1
