"""One triangle mesh of a whole model, deformed by a sparse map of its control points (defined in the core:
the writers and the contact terms share it)."""
from smem_core.geometry import ModelMesh

__all__ = ["ModelMesh"]
