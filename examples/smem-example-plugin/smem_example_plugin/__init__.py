"""Example third-party smem plugin: the ``ellipsoid`` geometry source, the ``mooney_rivlin`` material
and the ``spring_to_point`` energy term."""
from smem_core import hookimpl

from .ellipsoid import EllipsoidSource
from .mooney_rivlin import MooneyRivlin
from .spring import SpringToPoint


@hookimpl
def smem_register(registry):
    registry.add_geometry(EllipsoidSource)
    registry.add_material(MooneyRivlin)
    registry.add_term(SpringToPoint)
