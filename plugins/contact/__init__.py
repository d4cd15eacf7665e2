"""Built-in contact terms: ``ipc`` (IPC Toolkit's barrier with continuous collision detection; never
penetrates) and ``penalty_planes`` (springs against planes like the paper's; penetrates a little)."""
from smem_core import hookimpl

from .ipc import IpcContact
from .penalty import PenaltyPlanes

TERMS = (IpcContact, PenaltyPlanes)


@hookimpl
def smem_register(registry):
    for cls in TERMS:
        registry.add_term(cls)
