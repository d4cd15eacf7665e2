"""Built-in loads: gravity, point forces and tractions, as constant generalized forces [N]."""
import numpy as np

from smem_core import hookimpl
from smem_core.dynamics.materials import resolve_parts
from smem_core.errors import SmemError
from smem_core.params import Param
from smem_core.stages import Load
from smem_core.stages.conditions import REGION_PARAM, select_region


class Gravity(Load):
    """Uniform body acceleration on every material point."""

    type = "gravity"
    params = {"acceleration": Param("vector3", "gravitational acceleration", default=[0.0, -9.8, 0.0], unit="m/s^2")}

    def force(self, ctx, where):
        # f = Pi^T sum_k rho_k v_k Gamma_k^T g: each component of g times Pi^T Gamma^T (rho v) (not through
        # Gq = Gamma Pi, which is larger and not needed otherwise)
        g = np.asarray(self.config["acceleration"], dtype=float)
        m = ctx.disc.Pi.T @ (ctx.disc.Gamma.T @ (ctx.densities * ctx.disc.volumes))
        return np.outer(m, g)


_POINT = Param(
    "json", "a rest position on the surface [model length]: the force acts at the surface sample nearest to "
    "it (through J^T); null: use region", default=None,
    schema={"type": ["array", "null"], "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
)
_REGION_OR_NULL = Param(
    "json", REGION_PARAM.doc + "; the force is shared equally by the selected control points; null: use point",
    default=None, schema={"anyOf": [REGION_PARAM.schema, {"type": "null"}]},
)


class PointForce(Load):
    """A force at a surface point, or shared equally by the selected control points."""

    type = "point_force"
    params = {"region": _REGION_OR_NULL, "point": _POINT, "force": Param("vector3", "total force", unit="N")}

    def force(self, ctx, where):
        F = np.asarray(self.config["force"], dtype=float)
        region, point = self.config["region"], self.config["point"]
        N = ctx.disc.n_control_points
        if (region is None) == (point is None):
            raise SmemError(f"{where}: give exactly one of region (control points sharing the force) and point "
                            "(a surface point the force acts at)")
        out = np.zeros((N, 3))
        if region is not None:
            idx = select_region(region, ctx.disc_model, f"{where}.region")
            out[idx] = F / idx.size
            return out
        X = ctx.disc_model.local(point)  # the point in scene coordinates, the samples about the model's origin
        Xs = ctx.disc_model.sample_points
        s = int(np.argmin(np.sum((Xs - X) ** 2, axis=1)))
        row = ctx.disc.J.getrow(s)
        out[row.indices] = np.outer(row.data, F)
        return out


class Traction(Load):
    """A uniform traction (force per area) on the surface of the selected parts."""

    type = "traction"
    params = {
        "parts": Param("json", "part indices or names", schema={"type": "array", "items": {"type": ["integer", "string"]}, "minItems": 1}),
        "traction": Param("vector3", "force per unit area (of the rest surface)", unit="Pa"),
    }

    def force(self, ctx, where):
        t = np.asarray(self.config["traction"], dtype=float)
        parts = resolve_parts(ctx.disc, self.config["parts"], f"{where}.parts")
        a = np.where(np.isin(ctx.disc.sample_parts, parts), ctx.disc.sample_areas, 0.0)
        return np.outer(ctx.disc.J.T @ a, t)


LOADS = (Gravity, PointForce, Traction)


@hookimpl
def smem_register(registry):
    for cls in LOADS:
        registry.add_load(cls)
