"""Exact low-order volume moments of a closed model, and quadrature weights corrected to match them.

Moments by the divergence theorem: for a monomial ``f = x^a y^b z^c`` of the local
coordinates ``xi = (X - c) / s``, ``F = (xi_x^(a+1) y^b z^c / (a + 1), 0, 0)`` has
``div F = f / s``, so ``int_V f dV = s * sum over the surface of F . n dA``, evaluated with each
part's Gauss-Legendre samples (exact for polynomial parts up to the rule's degree, and converging
fast for rational ones). This holds for a closed, consistently oriented surface without overlaps;
the caller checks that (no unmatched rays, no ray along which parts overlap, and the surface volume
within 25 % of the ray-cast volume).

Moment fitting (as in the embedded-domain quadratures of Müller, Kummer and Oberlack 2013, or
Joulaian et al. 2016): keep the points of a ray-cast rule and change their volumes as little as
possible, in the norm ``sum_k delta_k^2 / v_k``, so that the rule integrates every polynomial up
to degree 2 exactly: ``v' = v (1 + A lambda)``, ``(A^T V A) lambda = M - A^T v``, with ``A`` the
(k, 10) monomials at the points and ``M`` their exact moments. Volume, centroid and inertia are
then exact to the accuracy of the surface samples; what the correction leaves of a higher moment
is reported by the volume_integration suite, not hidden.

No library computes volume moments of NURBS solids or corrects a point set to them, so both are
written here (about 60 lines of numpy).
"""
from __future__ import annotations

import numpy as np

#: exponents (a, b, c) of the monomials matched: degree 0, 1 and 2 (10 of them)
EXPONENTS = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (2, 0, 0), (0, 2, 0), (0, 0, 2),
                      (1, 1, 0), (0, 1, 1), (1, 0, 1)])
#: surface samples beyond degree + 1 per knot span and direction used for the moments
SAMPLE_EXTRA = 6


def monomials(points: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """(k, 10) the monomials of :data:`EXPONENTS` at ``(points - center) / scale``."""
    xi = (np.asarray(points, float) - center) / scale
    return np.prod(xi[:, None, :] ** EXPONENTS[None, :, :], axis=2)


def surface_moments(model, center: np.ndarray, scale: float) -> np.ndarray:
    """(10,) ``int_V monomial dV`` [length^3] of the solid bounded by the model's parts (see the module docs)."""
    out = np.zeros(len(EXPONENTS))
    for part in model.parts:
        s = part.sample("gauss_legendre", SAMPLE_EXTRA)
        xi = (s.points - center) / scale
        for j, (a, b, c) in enumerate(EXPONENTS):
            F = xi[:, 0] ** (a + 1) * xi[:, 1] ** b * xi[:, 2] ** c / (a + 1)
            out[j] += scale * float((F * s.normals[:, 0]) @ s.weights)
    return out


def fit_volumes(points: np.ndarray, volumes: np.ndarray, model, *, max_change: float = 0.5,
                volume_tolerance: float = 0.25) -> tuple[np.ndarray, dict]:
    """Volumes (k,) corrected so that the rule integrates the degree-2 monomials exactly, and a report.

    The correction is skipped (volumes returned unchanged, the report says why) where the surface
    moments cannot be trusted or the correction would be large: the surface volume differs from the
    ray-cast one by more than ``volume_tolerance`` (relative: inconsistent normals, or an opening the rays
    did not see), or some point's volume would change by more than ``max_change`` (relative).
    """
    v = np.asarray(volumes, float)
    center = (v @ points) / v.sum()
    scale = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) or 1.0
    exact = surface_moments(model, center, scale)
    report = {"moment_fit": "skipped", "surface_volume": float(exact[0]), "raycast_volume": float(v.sum())}
    if not (exact[0] > 0 and abs(exact[0] - v.sum()) <= volume_tolerance * v.sum()):
        report["reason"] = ("the surface does not bound the ray-cast volume (open, overlapping or inconsistently "
                            "oriented parts)")
        return v, report
    A = monomials(points, center, scale)
    lam = np.linalg.lstsq((A * v[:, None]).T @ A, exact - A.T @ v, rcond=1e-13)[0]
    factor = 1.0 + A @ lam
    if np.any(np.abs(factor - 1.0) > max_change):
        report["reason"] = f"the correction would change a point's volume by {np.abs(factor - 1).max():.2g}"
        return v, report
    report.update(moment_fit="done", largest_change=float(np.abs(factor - 1.0).max()))
    return v * factor, report


def moment_fit_param():
    """The ``moment_fit`` parameter of the ray-cast rules."""
    from smem_core.params import Param

    return Param("boolean", "correct the volumes (least change) so that volume, centroid and inertia are those "
                 "of the solid bounded by the surface (divergence theorem); skipped, and reported, where the "
                 "surface is open or overlaps itself", default=True)


def apply_moment_fit(enabled: bool, points: np.ndarray, volumes: np.ndarray, model, stats: dict):
    """``(volumes, report)``: :func:`fit_volumes` where ``enabled``, every ray closed and no parts overlap
    (``stats``: the ray casting's ``unmatched_rays`` and ``overlap_rays``); else the volumes unchanged."""
    if not enabled:
        return volumes, {"moment_fit": "off"}
    if stats.get("unmatched_rays"):
        return volumes, {"moment_fit": "skipped",
                         "reason": f"{stats['unmatched_rays']} rays do not close (an open model)"}
    if stats.get("overlap_rays"):
        return volumes, {"moment_fit": "skipped", "reason": f"parts overlap along {stats['overlap_rays']} rays (the "
                         "surface integrals would count the overlap twice)"}
    return fit_volumes(points, volumes, model)
