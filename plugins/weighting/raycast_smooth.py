"""Smooth ray-cast blending weights: a smoothstep ramp and a smooth minimum (docs/design.md section 6).

``theta_p = 1 - smoothstep(d_p / m_p)`` with ``smoothstep(t) = 3 t^2 - 2 t^3`` on [0, 1]
and ``m_p = smin(h_p, alpha)``, a C1 polynomial smooth minimum over a band of
``smooth_width * alpha``. The linear ramp's kinks at ``d = m`` and at ``h = alpha``
become C1, so the weights (and F through grad w) have no kinks from the ramp.
"""
from __future__ import annotations

from smem_core.params import Param

from .common import RAYCAST_PARAMS, RaycastWeighting


class RaycastSmoothWeights(RaycastWeighting):
    """Ray-cast distance weights with a smoothstep ramp and a smooth minimum (C1 in X)."""

    type = "raycast_smooth"
    ramp = "smoothstep"
    params = {
        **RAYCAST_PARAMS,
        "smooth_width": Param(
            "number",
            "band of the smooth minimum of h and the cutoff, as a fraction of the cutoff",
            default=0.25,
            exclusive_minimum=0,
            maximum=0.5,
        ),
    }

    def smooth_width(self) -> float:
        return float(self.config["smooth_width"])
