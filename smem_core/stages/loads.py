"""External loads: gravity, point forces, tractions (docs/design.md section 10.4).

A load turns into a constant generalized force on the control points
(:meth:`Load.force`, newtons per DOF): gravity through the position operator
``Pi^T sum_k rho_k v_k Gamma_k^T g``, point forces and tractions through the
surface samples' ``J^T``. Loads are dead loads (fixed direction and size);
a quasi-static solve scales them by its load factor.
"""
from __future__ import annotations

import numpy as np

from ..dynamics.load_context import LoadContext
from .base import Stage

__all__ = ["Load", "LoadContext"]


class Load(Stage):
    """An external force on the model."""

    kind = "load"

    def force(self, ctx: LoadContext, where: str) -> np.ndarray:
        """(N, 3) generalized force on the control points [N]."""
        raise NotImplementedError(f'load "{self.type}" does not implement force')
