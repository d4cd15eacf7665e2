"""What a load may use when it computes its force (:meth:`smem_core.stages.loads.Load.force`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .discretisation import Discretisation


@dataclass(frozen=True)
class LoadContext:
    """What a load may use: the discretisation in metres, the model-unit one (for selections
    given in model units) and the mass density of every quadrature point [kg/m^3] (k,)."""

    disc: Discretisation
    disc_model: Discretisation
    densities: np.ndarray
