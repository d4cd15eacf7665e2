"""Deformation origins: which parts share a translation (docs/design.md section 7).

An :class:`OriginStrategy` assigns every part one origin index. The rest
origin ``Xbar_o`` is then the area-weighted centroid of the samples of the
parts assigned to ``o`` (:func:`smem_core.kinematics.fitting.origin_centers`).
"""
from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .base import Stage

if TYPE_CHECKING:  # pragma: no cover
    from ..kinematics.rest import RestGeometry
    from ..kinematics.weights import BlendingWeights


@dataclass(frozen=True)
class OriginAssignment:
    """part_origin: (P,) int64 origin of each part, origins numbered 0..O-1 without gaps;
    report: JSON-ready facts (strategy, number of origins, solver, ...)."""

    part_origin: np.ndarray
    report: dict = field(default_factory=dict)

    @property
    def n_origins(self) -> int:
        return int(self.part_origin.max()) + 1 if self.part_origin.size else 0

    @staticmethod
    def from_labels(labels: np.ndarray, report: dict | None = None) -> "OriginAssignment":
        """Renumber arbitrary (P,) labels to 0..O-1 in order of first appearance."""
        labels = np.asarray(labels).reshape(-1)
        _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
        rank = np.empty(first.size, dtype=np.int64)
        rank[np.argsort(first)] = np.arange(first.size)
        out = rank[inverse.reshape(-1)]
        rep = dict(report or {})
        rep.setdefault("origins", int(first.size))
        return OriginAssignment(part_origin=out, report=rep)


class OriginStrategy(Stage):
    """Assigns every part one deformation origin."""

    kind = "origins"

    @abstractmethod
    def assign(self, rest: "RestGeometry", weights: "BlendingWeights", points: np.ndarray,
               volumes: np.ndarray) -> OriginAssignment:
        """Origins of the parts, given the rest geometry and the weights (k, P) at the
        quadrature points (k, 3) with volumes (k,)."""
