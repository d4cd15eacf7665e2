"""A spring-to-point energy term: an example of a third-party :class:`smem_core.stages.Term`.

``V(q) = 1/2 k sum_i |x_i - (X_i + offset)|^2`` over the control points i
in ``region`` (rest positions X_i): each is tied to its rest position moved
by ``offset`` with a spring of stiffness k [N/m]. Quadratic, so its Hessian
is constant (``k`` on the selected DOFs) and a solver may factor it once.
``smem_core.testing.check_term`` verifies it against finite differences.
"""
import numpy as np
import scipy.sparse as sp

from smem_core.params import Param
from smem_core.stages import Term
from smem_core.stages.conditions import REGION_PARAM, select_region


class SpringToPoint(Term):
    """Springs tying the control points of a region to their rest positions plus an offset."""

    type = "spring_to_point"
    constant_hessian = True
    params = {
        "region": REGION_PARAM,
        "stiffness": Param("number", "spring stiffness per control point", unit="N/m", default=1e3, minimum=0),
        "offset": Param("vector3", "where the springs pull the points, relative to their rest positions",
                        unit="model length", default=[0.0, 0.0, 0.0]),
    }

    def bind(self, ctx, where):
        super().bind(ctx, where)
        points = select_region(self.config["region"], ctx.disc_model, f"{where}.region")
        self.dofs = (3 * points[:, None] + np.arange(3)).reshape(-1)
        target = ctx.disc.q0[points] + np.asarray(self.config["offset"], dtype=float) * ctx.unit
        self.target = target.reshape(-1)
        self.k = float(self.config["stiffness"])
        n = ctx.n_dofs
        self.H = sp.csr_matrix((np.full(self.dofs.size, self.k), (self.dofs, self.dofs)), shape=(n, n))

    def value(self, q):
        d = np.asarray(q, dtype=float)[self.dofs] - self.target
        return 0.5 * self.k * float(d @ d)

    def gradient(self, q):
        g = np.zeros(self.ctx.n_dofs)
        g[self.dofs] = self.k * (np.asarray(q, dtype=float)[self.dofs] - self.target)
        return g

    def hessian(self, q, project=False):
        return self.H
