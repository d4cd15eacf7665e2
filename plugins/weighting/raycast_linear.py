"""The paper's blending weights: a linear ramp in the ray-cast distance, closed-form normalisation.

``theta_p = clamp(1 - d_p / min(h_p, alpha), 0, 1)`` and ``w = theta / sum theta``
(the exact solution of the paper's QP, docs/design.md section 6).
"""
from __future__ import annotations

from .common import RaycastWeighting


class RaycastLinearWeights(RaycastWeighting):
    """Ray-cast distance weights with the paper's linear ramp, normalised in closed form."""

    type = "raycast_linear"
    ramp = "linear"
