"""Mechanics of shape-matching elements: mass, error term, elasticity, loads and constraints.

- :class:`Discretisation`: the preprocessed operators (cacheable on disk)
- :class:`MechanicalSystem`: mass matrix, energies, loads and constraints of a scene
- :class:`ElasticTerm`, :class:`QuadraticTerm`: the energy terms
- :func:`assign_materials`: which material each quadrature point is made of
"""
from .discretisation import Discretisation
from .energies import ElasticTerm, QuadraticTerm
from .materials import assign_materials
from .system import KAPPA, KAPPA_MASS, KAPPA_MASS_KERNEL, MechanicalSystem, default_kappa_mass

__all__ = ["Discretisation", "MechanicalSystem", "ElasticTerm", "QuadraticTerm", "assign_materials", "KAPPA",
           "KAPPA_MASS", "KAPPA_MASS_KERNEL", "default_kappa_mass"]
