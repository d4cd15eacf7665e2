"""Volume quadrature: points inside the model and their volumes.

A :class:`QuadratureRule` turns a model (and a ray caster over its
tessellation, :mod:`smem_core.kernels.raycast`) into a
:class:`VolumeQuadrature`: ``k`` points ``X_k`` (rest positions, model units)
with volumes ``v_k`` (model units cubed) such that ``sum_k v_k f(X_k)``
approximates ``integral over the solid of f dV``.
"""
from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SmemError
from .base import Stage

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry import Model
    from ..kernels.raycast import RayCaster


@dataclass(frozen=True)
class VolumeQuadrature:
    """Volume quadrature points.

    points:  (k, 3) positions inside the solid [length]
    volumes: (k,) volume carried by each point [length^3], all > 0
    report:  JSON-ready facts about the construction (rays, hits, intervals,
             unmatched rays, total volume, time, ...; see each rule)
    """

    points: np.ndarray
    volumes: np.ndarray
    report: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.volumes.shape[0])

    @property
    def total_volume(self) -> float:
        """Sum of the volumes [length^3]."""
        return float(self.volumes.sum())

    def centroid(self) -> np.ndarray:
        """(3,) volume centroid [length]."""
        return (self.volumes[:, None] * self.points).sum(axis=0) / self.total_volume

    def second_moment(self, about: np.ndarray | None = None) -> np.ndarray:
        """(3, 3) ``sum_k v_k (X_k - c)(X_k - c)^T`` about ``c`` (default: the centroid) [length^5]."""
        c = self.centroid() if about is None else np.asarray(about, dtype=float)
        r = self.points - c
        return np.einsum("k,ki,kj->ij", self.volumes, r, r)

    def inertia(self, about: np.ndarray | None = None, density: float = 1.0) -> np.ndarray:
        """(3, 3) inertia tensor ``density * sum_k v_k (|r|^2 I - r r^T)``, ``r = X_k - c``
        (c default: the centroid) [density * length^5]."""
        S = self.second_moment(about)
        return density * (np.trace(S) * np.eye(3) - S)


def empty_quadrature_error(rule: str, details: str = "") -> SmemError:
    """The error for a rule that found no point inside the model."""
    extra = f" ({details})" if details else ""
    return SmemError(
        f'quadrature "{rule}": no quadrature point lies inside the model{extra}; check that the model '
        "is closed and its parts consistently oriented (outward normals), or try "
        '"inside_rule": "parity", or refine the grid'
    )


class QuadratureRule(Stage):
    """Places volume quadrature points ``X_k`` with volumes ``v_k`` inside the model."""

    kind = "quadrature"

    @abstractmethod
    def build(self, model: "Model", caster: "RayCaster | None" = None, **context: Any) -> VolumeQuadrature:
        """Quadrature points of ``model``.

        caster: a RayCaster over the model's merged tessellation
        (:func:`smem_core.kernels.scene_mesh.scene_mesh`, one part id per model
        part); when omitted the rule tessellates the model itself. ``context``
        may carry ``mesh`` (the SceneMesh the caster was built from).
        """

    def estimate(self, model: "Model") -> list:
        """What :meth:`build` will take for ``model``, before it runs: a list of
        :class:`~smem_core.preflight.SizeEstimate` (rays, quadrature points), checked by
        :mod:`smem_core.preflight`. The default knows nothing (an empty list); rules whose grids can be
        made large should say."""
        return []
