"""Stage kinds: one base class per scene slot."""
from .base import Stage
from .conditions import BoundaryCondition
from .geometry import GeometrySource, ModelFileSource
from .integrator import Integrator
from .loads import Load
from .material import Material
from .origins import OriginStrategy
from .quadrature import QuadratureRule
from .term import Term
from .weighting import WeightingScheme
from .writer import Writer

#: kind name -> base class, in pipeline order
KINDS: dict[str, type[Stage]] = {
    "geometry": GeometrySource,
    "origins": OriginStrategy,
    "weighting": WeightingScheme,
    "quadrature": QuadratureRule,
    "material": Material,
    "integrator": Integrator,
    "boundary_condition": BoundaryCondition,
    "load": Load,
    "term": Term,
    "writer": Writer,
}

__all__ = ["KINDS", "Stage", *[c.__name__ for c in KINDS.values()], "ModelFileSource"]
