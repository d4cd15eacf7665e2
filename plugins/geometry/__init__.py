"""Geometry: NURBS surfaces, triangle meshes, model file readers and writers, generators."""
from smem_core import hookimpl


def file_sources() -> tuple:
    """The built-in model file sources (readers, and writers where they write), for registration."""
    from .iges import IgesSource
    from .mesh import MeshSource
    from .rhino import Rhino3dmSource
    from .smem_json import SmemJsonSource
    from .step import StepSource

    return (IgesSource, Rhino3dmSource, SmemJsonSource, MeshSource, StepSource)


@hookimpl
def smem_register(registry):
    from .generators import GENERATOR_SOURCES

    for cls in file_sources() + tuple(GENERATOR_SOURCES):
        registry.add_geometry(cls)
