"""Dirichlet boundary conditions: pinned or prescribed control points.

A condition selects control points of the rest shape (:func:`select_region`)
and prescribes their positions as a function of time
(:meth:`BoundaryCondition.prescribe`). The integrators eliminate those DOFs
from their systems (docs/design.md section 10.5): only the free control points are
unknowns, and the prescribed ones enter through their known positions and
velocities.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..errors import SmemError
from ..params import Param
from .base import Stage

if TYPE_CHECKING:
    from ..dynamics.discretisation import Discretisation

#: a selection of control points on the rest shape
REGION_PARAM = Param(
    "json",
    'control points selected by rest position and/or part: {"box": [[x0,y0,z0],[x1,y1,z1]]} and/or '
    '{"parts": [index or name, ...]} (both: the points of those parts inside the box); model length units',
    schema={
        "type": "object",
        "additionalProperties": False,
        "minProperties": 1,
        "properties": {
            "box": {
                "type": "array",
                "minItems": 2,
                "maxItems": 2,
                "items": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
            },
            "parts": {"type": "array", "items": {"type": ["integer", "string"]}, "minItems": 1},
        },
    },
)

#: points within this fraction of the model size outside a box still count as inside (rounding)
BOX_TOLERANCE = 1e-9


def select_region(region: dict, disc: "Discretisation", where: str) -> np.ndarray:
    """Sorted indices of the control points in ``region`` (rest positions in model units).

    ``disc`` is the model-unit discretisation; the box is in scene coordinates (``disc.origin`` is
    subtracted); an empty selection is an error that names ``where`` and the model's extent.
    """
    from ..dynamics.materials import resolve_parts

    q0 = disc.q0
    keep = np.ones(q0.shape[0], dtype=bool)
    if "parts" in region:
        parts = resolve_parts(disc, region["parts"], f"{where}.parts")
        keep &= np.isin(disc.part_of_control_points(), parts)
    if "box" in region:
        lo, hi = (np.asarray(c, dtype=float) for c in region["box"])
        if np.any(hi < lo):
            raise SmemError(f"{where}.box: the second corner {hi.tolist()} must not be below the first "
                            f"{lo.tolist()} in any coordinate")
        tol = BOX_TOLERANCE * max(disc.length, 1e-300)
        lo, hi = disc.local(lo), disc.local(hi)
        keep &= np.all((q0 >= lo - tol) & (q0 <= hi + tol), axis=1)
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        box = np.stack([q0.min(axis=0), q0.max(axis=0)]) + disc.origin
        raise SmemError(f"{where}: selects no control point; the model's control points span "
                        f"{box[0].round(6).tolist()} .. {box[1].round(6).tolist()} (model units)")
    return idx


@dataclass(frozen=True)
class Prescription:
    """Control points a condition moves, and how.

    points: (c,) control point indices; rest: (c, 3) their rest positions [m];
    motion: ``t -> (positions (c, 3) [m], velocities (c, 3) [m/s])``; label: for messages.
    """

    points: np.ndarray
    rest: np.ndarray
    motion: Callable[[float], tuple[np.ndarray, np.ndarray]]
    label: str


class BoundaryCondition(Stage):
    """Constrains a selection of control points."""

    kind = "boundary_condition"

    #: (3,) the model-local origin [m], set by :meth:`prescribe` before :meth:`motion`: rest positions are
    #: about it, so a position parameter in scene coordinates ``X`` [m] is ``X - origin`` there
    origin: np.ndarray = np.zeros(3)

    def select(self, disc: "Discretisation", where: str) -> np.ndarray:
        """Indices of the control points this condition holds (default: its ``region``)."""
        return select_region(self.config["region"], disc, f"{where}.region")

    def prescribe(self, disc: "Discretisation", where: str) -> Prescription:
        """The selected control points and their motion; ``disc`` in model units (``disc.unit``
        metres each), positions and velocities returned in metres."""
        idx = self.select(disc, where)
        rest = disc.q0[idx] * disc.unit
        self.origin = np.asarray(disc.origin, dtype=float) * disc.unit
        return Prescription(points=idx, rest=rest, motion=self.motion(rest, disc.unit, where), label=where)

    def motion(self, rest: np.ndarray, unit: float, where: str) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
        """``t -> (positions, velocities)`` of points with rest positions ``rest`` [m]; ``unit``:
        metres per model length unit (for length parameters given in model units)."""
        raise NotImplementedError(f'boundary condition "{self.type}" does not implement motion')
