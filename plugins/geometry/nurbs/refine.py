"""Refinement of NURBS models by knot insertion: each part split into sub-patches, geometry unchanged.

Splitting a surface at a parameter value ``u*`` inserts ``u*`` until its multiplicity is
the degree (Boehm's algorithm); the control net then falls apart into two nets whose
surfaces are exactly the two halves of the original (rational surfaces are split in
homogeneous coordinates, so the weights of the pieces are those of the original at the
inserted knots). Each piece becomes its own part, so a refined model has more parts, and
so more polynomials and more control points: with the shape-matching kinematics that is
the one knob that trades accuracy for speed on every model (docs/convergence.md).

Knot insertion is done by splipy (``Surface.split``); this module only converts between
:class:`~smem_plugins.geometry.nurbs.surface.NurbsSurface` and splipy's homogeneous nets and
chooses where to split.

Where to split is chosen by :func:`smem_core.refinement.refine_model` (the scene's ``geometry.refine``).
"""
from __future__ import annotations

import numpy as np

from smem_core.errors import GeometryError


#: iso-curves per direction, and points along each, used to measure a part's extent for ``length``
_MEASURE_CURVES = 9
_MEASURE_POINTS_PER_SPAN = 16


def _to_splipy(part):
    from splipy import BSplineBasis, Surface

    (pu, pv), (ku, kv) = part.degrees, part.knots
    w = part.weights
    cp = np.concatenate([part.grid * w[..., None], w[..., None]], axis=2)  # (nu, nv, 4) homogeneous
    # splipy takes the control points flattened with the first parameter direction running fastest
    return Surface(BSplineBasis(pu + 1, ku), BSplineBasis(pv + 1, kv), cp.transpose(1, 0, 2).reshape(-1, 4),
                   rational=True)


def _from_splipy(surf, name: str):
    from .surface import NurbsSurface

    cp = np.asarray(surf.controlpoints, dtype=float)  # (nu, nv, 4) homogeneous
    w = cp[..., 3]
    (bu, bv) = surf.bases
    return NurbsSurface((bu.order - 1, bv.order - 1), (np.asarray(bu.knots, float), np.asarray(bv.knots, float)),
                        cp[..., :3] / w[..., None], w, name)


def iso_lengths(part) -> tuple[float, float]:
    """(longest u iso-curve, longest v iso-curve) of the part [model length], measured as polylines
    through ``_MEASURE_POINTS_PER_SPAN`` points per knot span on ``_MEASURE_CURVES`` iso-curves."""
    (u0, u1), (v0, v1) = part.domain
    su, sv = part.spans()
    nu = _MEASURE_POINTS_PER_SPAN * len(su) + 1
    nv = _MEASURE_POINTS_PER_SPAN * len(sv) + 1
    out = []
    for along, n_along, (a0, a1), (b0, b1) in ((0, nu, (u0, u1), (v0, v1)), (1, nv, (v0, v1), (u0, u1))):
        t = np.linspace(a0, a1, n_along)
        s = np.linspace(b0, b1, _MEASURE_CURVES)
        T, S = np.meshgrid(t, s, indexing="ij")  # (n_along, curves)
        u, v = (T, S) if along == 0 else (S, T)
        pts = part.evaluate(u.ravel(), v.ravel()).reshape(n_along, _MEASURE_CURVES, 3)
        out.append(float(np.linalg.norm(np.diff(pts, axis=0), axis=2).sum(axis=0).max()))
    return out[0], out[1]


def split_part(part, nu: int, nv: int) -> list:
    """The part cut into ``nu x nv`` pieces of equal parameter length, exactly (knot insertion).

    Pieces are named ``<name>[i,j]`` (i along u, j along v) and ordered row-major in (i, j).
    """
    if nu < 1 or nv < 1:
        raise GeometryError(f"refine: pieces per direction must be >= 1, got ({nu}, {nv})", part=part.name)
    if nu == 1 and nv == 1:
        return [part]
    (u0, u1), (v0, v1) = part.domain
    rows = [_to_splipy(part)]
    if nu > 1:
        rows = rows[0].split(list(np.linspace(u0, u1, nu + 1)[1:-1]), direction=0)
    pieces = []
    for i, row in enumerate(rows):
        cols = row.split(list(np.linspace(v0, v1, nv + 1)[1:-1]), direction=1) if nv > 1 else [row]
        for j, s in enumerate(cols):
            pieces.append(_from_splipy(s, f"{part.name}[{i},{j}]"))
    return pieces



def insert_knots(part, nu: int, nv: int):
    """The same surface with ``nu - 1`` (``nv - 1``) knots inserted in every knot span along u (v), evenly;
    one part, more control points (the continuity across the new knots is that of the surface)."""
    s = _to_splipy(part)
    if nu > 1:
        s.refine(int(nu) - 1, direction=0)
    if nv > 1:
        s.refine(int(nv) - 1, direction=1)
    return _from_splipy(s, part.name)
