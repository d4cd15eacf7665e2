"""External loads: gravity, point forces, tractions (docs/design.md section 10.4).

A load turns into a constant generalized force on the control points
(:meth:`Load.force`, newtons per DOF): gravity through the position operator
``Pi^T sum_k rho_k v_k Gamma_k^T g``, point forces and tractions through the
surface samples' ``J^T``. Loads are dead loads (fixed direction and size);
a quasi-static solve scales them by its load factor.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .base import Stage

if TYPE_CHECKING:
    from ..dynamics.discretisation import Discretisation


@dataclass(frozen=True)
class LoadContext:
    """What a load may use: the discretisation in metres, the model-unit one (for selections
    given in model units) and the mass density of every quadrature point [kg/m^3]."""

    disc: "Discretisation"
    disc_model: "Discretisation"
    densities: np.ndarray


class Load(Stage):
    """An external force on the model."""

    kind = "load"

    def force(self, ctx: LoadContext, where: str) -> np.ndarray:
        """(N, 3) generalized force on the control points [N]."""
        raise NotImplementedError(f'load "{self.type}" does not implement force')
