"""Deformation-origin strategies: the final paper's min-cost flow, single, per part, per component, box cells, grouped."""
from .strategies import (
    ORIGIN_STRATEGIES,
    ComponentOrigins,
    FlowOrigins,
    PerPartOrigins,
    SingleOrigin,
)
from .cells import BoxCellOrigins
from .grouped import GroupedOrigins

__all__ = ["ORIGIN_STRATEGIES", "BoxCellOrigins", "GroupedOrigins", "ComponentOrigins", "FlowOrigins", "PerPartOrigins", "SingleOrigin"]


from smem_core import hookimpl  # noqa: E402


@hookimpl
def smem_register(registry):
    for cls in ORIGIN_STRATEGIES + (BoxCellOrigins, GroupedOrigins):
        registry.add_origins(cls)
