"""The rounding noise of positions, for thresholds that must not depend on where a model stands.

Positions carry a rounding of a few eps |X|: near the coordinate origin that is far below any
threshold relative to the model size, but a small part placed in a large assembly's coordinates
(a 0.2 m box 1 km from the origin) has noise of 1e-13 m in every sample, closest point and ray
hit. Thresholds that decide "zero", "on the surface" or "exactly on a flat part" take the larger of
their size-relative value and :func:`position_noise`.
"""
from __future__ import annotations

import numpy as np

#: margin over machine epsilon: sums of a few dozen terms (basis times control points, centroids)
NOISE_MARGIN = 1e3


def position_noise(points) -> float:
    """Length below which differences of the positions ``points`` (..., 3) [model units] are rounding noise:
    ``NOISE_MARGIN * eps * max |X|``."""
    X = np.asarray(points, dtype=float)
    big = float(np.abs(X).max()) if X.size else 0.0
    return NOISE_MARGIN * float(np.finfo(float).eps) * big
