"""The small scenes the run, monitor, lock, runtime and writer tests share, and helpers around them.

``small_box(**over)``: a 0.2 x 0.1 x 0.1 m box of 6 biquadratic patches pinned at x = 0, sagging under gravity
(-y), neo-Hookean, linearly implicit Euler, 6 steps, 4 frames; keys in ``over`` replace the scene's.
``two_boxes()``: a 0.2 x 0.2 x 0.1 m box and a 0.1 x 0.1 x 0.05 m box 1 cm above it, one model of 12
biquadratic patches (two separate solids); ``lower_box()`` / ``upper_box()`` the two alone.
``isolated_cache``: a fixture that gives each test its own preprocessing cache folder (import it into a
test module to use it there, autouse). ``frames(out)``: every complete frame's control points of a run.
``refit(km, fit, part_origin)``: a kinematic model with its fits replaced (for the tests of the fits).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest


def small_box(**over) -> dict:
    data = {
        "name": "small",
        "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "degree": 2},
        "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
        "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}],
        "integrator": {"type": "linearly_implicit_euler", "dt": 0.01, "solver": "direct"},
        "steps": 6,
        "steps_per_frame": 2,
    }
    data.update(over)
    return data


def lower_box():
    from smem_plugins.geometry.generators import box

    return box((0.0, 0.0, 0.0), (0.2, 0.2, 0.1), degree=2)


def upper_box():
    from smem_plugins.geometry.generators import box

    return box((0.05, 0.05, 0.11), (0.15, 0.15, 0.16), degree=2)


def two_boxes():
    """The two boxes as one model (parts 0-5 the lower box, 6-11 the upper)."""
    from smem_core.geometry import Model

    return Model(parts=list(lower_box().parts) + list(upper_box().parts), source="two boxes")


def model_file_scene(path, name: str, dt: float = 0.01, **over) -> dict:
    """A scene of the smem JSON model at ``path``: a soft neo-Hookean solid (E = 1e5 Pa), Newton backward
    Euler at ``dt`` [s], 3 steps, no output; ``over`` replaces top-level keys."""
    data = {
        "name": name,
        "geometry": {"type": "smem_json", "path": str(path)},
        "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": 1000.0}],
        "integrator": {"type": "newton_euler", "dt": dt},
        "steps": 3,
        "output": [],
    }
    data.update(over)
    return data


@pytest.fixture(autouse=True)
def isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path / "cache"))


def frames(out: Path) -> list[np.ndarray]:
    from smem_core.output import RunFolder

    run = RunFolder(out)
    run._manifest = json.loads((out / "run.json").read_text())
    return [run.load_state(f)["q"] for f in range(run.last_complete_frame() + 1)]


def refit(km, fit: str = "shared", part_origin=None, **kw):
    """The kinematic model with its fits replaced: ``"shared"`` (one joint polynomial per origin,
    :mod:`smem_core.kinematics.shared_fit`) or ``"part"`` (the paper's, unchanged). ``part_origin``
    (P,) assigns the parts to other origins (default: the model's own)."""
    if fit == "part" and part_origin is None:
        return km
    from dataclasses import replace

    from smem_core.kinematics.deformation import operators
    from smem_core.kinematics.fitting import build_fit
    from smem_core.kinematics.shared_fit import build_shared_fit

    po = km.fit.part_origin if part_origin is None else np.asarray(part_origin)
    if fit == "part":
        f, rep = build_fit(km.model.parts, km.samples, po, km.order, offsets=km.model.offsets(),
                           lengths=km.rest.lengths), {}
    else:
        f, rep = build_shared_fit(km.model.parts, km.samples, po, km.order,
                                  offsets=km.model.offsets(), lengths=km.rest.lengths, **kw)
    Gam, G = operators(f, km.weights, km.quadrature.points, weight_gradients=km.weight_gradients)
    report = dict(km.report)
    report["fit"] = {**f.report(), **rep}
    return replace(km, fit=f, Gamma=Gam, G=G, report=report)
