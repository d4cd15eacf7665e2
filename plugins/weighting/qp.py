"""The paper's blending weights as its QP: ``min w^T diag(1/theta) w, 0 <= w <= 1, sum w = 1``.

Solved with qpsolvers' proxqp backend. The independent per-point QPs are
stacked block-diagonally, ``batch`` points per solver call (``batch = 1``: one
call per point, as the paper). Its KKT point is ``theta / sum theta`` with no
bound active (docs/design.md section 6), so the gradients are those of the closed
form; the tests check the QP values against it. This scheme is the base for
weightings with extra constraints; scenes use ``raycast_linear`` by default,
which is orders of magnitude faster.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from smem_core.errors import SmemError
from smem_core.kinematics.weights import normalise_closed_form
from smem_core.params import Param

from .common import RAYCAST_PARAMS, RaycastWeighting


def solve_weight_qps(k: int, point: np.ndarray, theta: np.ndarray, *, batch: int = 64,
                     tolerance: float = 1e-12) -> np.ndarray:
    """(h,) QP weights of pairs ``point`` (h,) sorted by point, with ``theta`` (h,) > 0.

    Each point's QP: ``min sum_p w_p^2 / theta_p`` s.t. ``sum_p w_p = 1``, ``0 <= w_p <= 1``.
    """
    from qpsolvers import solve_qp

    w = np.zeros(theta.shape[0])
    if theta.size == 0:
        return w
    if np.any(np.diff(point) < 0):
        raise ValueError("pairs must be sorted by point")
    starts = np.searchsorted(point, np.arange(k + 1))
    pts = np.flatnonzero(np.diff(starts) > 0)
    for b0 in range(0, pts.size, max(int(batch), 1)):
        group = pts[b0:b0 + max(int(batch), 1)]
        lo, hi = starts[group], starts[group + 1]
        idx = np.concatenate([np.arange(a, c) for a, c in zip(lo, hi)])
        n = idx.size
        Pm = sp.diags(2.0 / theta[idx], format="csc")
        owner = np.repeat(np.arange(group.size), hi - lo)
        A = sp.csc_matrix((np.ones(n), (owner, np.arange(n))), shape=(group.size, n))
        sol = solve_qp(Pm, np.zeros(n), A=A, b=np.ones(group.size), lb=np.zeros(n), ub=np.ones(n),
                       solver="proxqp", eps_abs=tolerance, eps_rel=0.0, max_iter=10000)
        if sol is None:
            raise SmemError(
                "kinematics.weights (raycast_qp): proxqp found no solution of the weight QP; "
                "use the closed form (type raycast_linear) or raise qp_tolerance"
            )
        w[idx] = sol
    return w


class RaycastQPWeights(RaycastWeighting):
    """The paper's linear-ramp weights normalised by solving its QP per point (proxqp)."""

    type = "raycast_qp"
    ramp = "linear"
    params = {
        **RAYCAST_PARAMS,
        "batch": Param("integer", "points whose QPs are stacked into one solver call (1: one call per point)",
                       default=64, minimum=1),
        "qp_tolerance": Param("number", "absolute tolerance of the QP solver", default=1e-12,
                              exclusive_minimum=0, maximum=1e-3),
    }

    def normaliser(self):
        batch = int(self.config["batch"])
        tol = float(self.config["qp_tolerance"])

        def normalise(k, point, theta, grad_theta):
            order = np.argsort(point, kind="stable")
            w = np.empty_like(theta)
            w[order] = solve_weight_qps(k, point[order], theta[order], batch=batch, tolerance=tol)
            # the KKT point is theta / S with no active bound: its gradient is the closed form's
            _, gw, S = normalise_closed_form(k, point, theta, grad_theta)
            return w, gw, S

        return normalise
