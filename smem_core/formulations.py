"""Formulations: named presets of the kinematics, coupling and quadrature settings that must agree.

A scene picks one with ``kinematics.formulation``; every key the preset names that the scene leaves out
is filled from it before the defaults (keys the scene sets win). ``convergent`` is the default: the
formulation that converges under refinement on slab beams and on curved multi-patch models
(docs/convergence.md). ``paper`` is the Shape Matching Element Method as published: one polynomial per
part, flow origins, linear ray-cast weights, the blended-map error term and the plain ray-cast rule (its volumes
as the rays give them, without moment fitting). ``coupling.surface``: what the writers write and contact touches,
each part's NURBS fit of the deformation map (convergent) or the control points as solved (paper, whose blend
error term ties them to the map).
"""
from __future__ import annotations

import copy

#: dotted scene key -> value, per formulation
FORMULATIONS: dict[str, dict[str, object]] = {
    "convergent": {
        "kinematics.fit": "shared_local",
        "kinematics.origins": {"type": "grouped"},
        "kinematics.weights": {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0, "rule": "enclosing"},
        "quadrature": {"type": "raycast_aligned", "cells_per_part": 4, "points_per_interval": 8},
        "coupling.error": "kernel",
        "coupling.surface": "map",
    },
    "paper": {
        "kinematics.fit": "per_part",
        "kinematics.origins": {"type": "flow"},
        "kinematics.weights": {"type": "raycast_linear"},
        "quadrature": {"type": "raycast", "moment_fit": False},
        "coupling.error": "blend",
        "coupling.surface": "control_points",
    },
}

DEFAULT = "convergent"


def apply_formulation(data: dict) -> dict:
    """A copy of the scene ``data`` with its formulation's keys filled where the scene leaves them out."""
    out = copy.deepcopy(data)
    name = (out.get("kinematics") or {}).get("formulation", DEFAULT)
    for dotted, value in FORMULATIONS[name].items():
        node = out
        *head, last = dotted.split(".")
        for key in head:
            node = node.setdefault(key, {})
        if last not in node:
            node[last] = copy.deepcopy(value)
    return out
