"""Penalty contact against static planes: cheap, and it lets surfaces penetrate (by design).

``V(q) = 1/2 k sum_j a_j sum_planes max(0, -s_j)^2`` over the contact
surface's vertices j (lumped areas a_j [m^2]), with the signed distance
``s_j = n . (x_j - p)`` to each plane (point p, unit normal n) and a pressure
stiffness k [Pa/m]: a vertex a depth delta below a plane is pushed back by the
pressure ``k delta``. Like the paper's contact springs, it holds a body only by
penetrating it a little (delta = pressure / k) and has no friction; it suits
the linearly implicit Euler, which takes its step whole. For contact that never
penetrates, use the ``ipc`` term.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from smem_core.params import Param
from smem_core.stages import Term

from .surface import (PLANES_PARAM, RESOLUTION_PARAM, contact_surface, plane_motions, plane_velocities, planes_at,
                      planes_of)


class PenaltyPlanes(Term):
    """Penalty contact with static planes (allows penetration; no friction)."""

    type = "penalty_planes"
    params = {
        "planes": PLANES_PARAM,
        "stiffness": Param("json", "pressure per metre of penetration; null: 1000 E / l (E the mean Young's "
                           "modulus, l the model length)", unit="Pa/m", default=None,
                           schema={"type": ["number", "null"], "exclusiveMinimum": 0}),
        "resolution": RESOLUTION_PARAM,
    }

    def bind(self, ctx, where):
        super().bind(ctx, where)
        self.planes0 = planes_of(self.config["planes"], ctx, where)
        self.plane_velocities = plane_velocities(self.config["planes"], ctx, where)
        self.plane_motions = plane_motions(self.config["planes"], ctx, where)
        self.planes = planes_at(self.planes0, self.plane_velocities, self.plane_motions, 0.0)
        self.surface = contact_surface(ctx, self.config["resolution"], where)
        k = self.config["stiffness"]
        self.k = float(1e3 * ctx.youngs_modulus / ctx.length if k is None else k)

    def set_time(self, t_end):
        """Planes with a velocity or keyframes move to where they are at ``t_end``."""
        self.planes = planes_at(self.planes0, self.plane_velocities, self.plane_motions, t_end)

    def _depths(self, q):
        """(planes, nv) penetration depths max(0, -s) [m] and the vertices (nv, 3)."""
        x = self.surface.vertices(q)
        d = np.stack([np.maximum(0.0, -(x - p) @ n) for p, n in self.planes]) if self.planes \
            else np.zeros((0, x.shape[0]))
        return d, x

    def value(self, q):
        d, _ = self._depths(q)
        return 0.5 * self.k * float(np.sum(self.surface.areas * d * d))

    def vertex_forces(self, q) -> np.ndarray:
        """(nv, 3) contact forces on the vertices [N] (minus the energy gradient)."""
        d, x = self._depths(q)
        f = np.zeros_like(x)
        for (p, n), dk in zip(self.planes, d):
            f += (self.k * self.surface.areas * dk)[:, None] * n
        return f

    def gradient(self, q):
        return -self.surface.to_dofs(self.vertex_forces(q))

    def hessian(self, q, project=False):
        """``sum over planes of (B_a^T diag(k a) B_a) (x) n n^T`` over the active (penetrating) vertices a only:
        a row of B touches many control points where the surface is the fit of the map (coupling.surface)."""
        d, _ = self._depths(q)
        B = self.surface.basis
        N = B.shape[1]
        H = sp.csr_matrix((3 * N, 3 * N))
        for (p, n), dk in zip(self.planes, d):
            active = np.flatnonzero(dk > 0)
            if active.size:
                Ba = B[active]
                S = Ba.T @ sp.diags(self.k * self.surface.areas[active]) @ Ba
                H = H + sp.kron(S, np.outer(n, n), format="csr")
        return sp.csr_matrix(H)

    def surface_forces(self, q):
        """The penalty forces on the contact surface's vertices [N], at their rest positions."""
        return self.surface.rest, self.vertex_forces(q)

    def report(self, q):
        d, _ = self._depths(q)
        f = self.vertex_forces(q)
        return {"contacts": int(np.count_nonzero(d.max(axis=0) > 0)) if d.size else 0,
                "max_penetration_m": float(d.max()) if d.size else 0.0,
                "normal_force_N": float(np.linalg.norm(f.sum(axis=0)))}
