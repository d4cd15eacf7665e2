"""The contact surface of a model: its tessellation, welded, as a fixed linear map of the control points.

Vertices ``x = B q`` (B (nv, N) sparse: the NURBS basis at the tessellation's
parameters; rational weights stay fixed), triangles, per-vertex areas, and the
obstacle planes of a term's configuration. Shared by the penalty and the IPC
contact terms.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from smem_core.errors import SmemError
from smem_core.params import Param

PLANES_PARAM = Param(
    "json",
    'obstacle planes: [{"point": [x, y, z], "normal": [nx, ny, nz], "velocity": [vx, vy, vz]}, ...] in model '
    "length units; the model stays on the side the normal points to; velocity (optional, model lengths per "
    "second; a static solve: per unit of load factor) moves the plane; friction (optional): the Coulomb "
    "coefficient of this plane's contacts (default: the term's friction)",
    default=[],
    schema={"type": "array", "items": {
        "type": "object", "additionalProperties": False, "required": ["point", "normal"],
        "properties": {"point": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                       "normal": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                       "velocity": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                       "friction": {"type": "number", "minimum": 0}}}},
)
OBSTACLES_PARAM = Param(
    "json",
    'obstacle meshes: [{"path": "floor.obj", "scale": s, "transform": {...}, "velocity": [vx, vy, vz]}, ...]: '
    "triangle meshes read with meshio (OBJ, STL, PLY, ...; paths relative to the scene file), placed like the "
    "geometry (scale, then the transform of geometry.transform) in scene coordinates, model length units; velocity "
    "(optional, model lengths per second; a static solve: per unit of load factor) moves the mesh; friction "
    "(optional): the Coulomb coefficient of its contacts (default: the term's friction)",
    default=[],
    schema={"type": "array", "items": {
        "type": "object", "additionalProperties": False, "required": ["path"],
        "properties": {"path": {"type": "string", "minLength": 1},
                       "scale": {"type": "number", "exclusiveMinimum": 0},
                       "transform": {"type": ["object", "null"]},
                       "velocity": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                       "friction": {"type": "number", "minimum": 0}}}},
)
RESOLUTION_PARAM = Param("integer", "contact surface: tessellation subdivisions per knot span", default=4,
                         minimum=1, maximum=64)


@dataclass(frozen=True)
class ContactSurface:
    """basis: (nv, N) CSR; triangles: (nt, 3) int32; rest: (nv, 3) [m]; areas: (nv,) lumped [m^2]."""

    basis: sp.csr_matrix
    triangles: np.ndarray
    rest: np.ndarray
    areas: np.ndarray

    def vertices(self, q: np.ndarray) -> np.ndarray:
        """(nv, 3) vertices [m] of flat control points q (3N,) [m]."""
        return np.asarray(self.basis @ np.asarray(q, dtype=float).reshape(-1, 3))

    def to_dofs(self, g: np.ndarray) -> np.ndarray:
        """Flat (3N,) control-point forces of per-vertex forces g (nv, 3) or flat (3 nv,): ``B^T g``."""
        return np.asarray(self.basis.T @ np.asarray(g, dtype=float).reshape(-1, 3)).reshape(-1)

    @property
    def edge_length(self) -> float:
        """The longest triangle edge at rest [m]."""
        t = self.triangles
        e = np.concatenate([self.rest[t[:, 1]] - self.rest[t[:, 0]], self.rest[t[:, 2]] - self.rest[t[:, 1]],
                            self.rest[t[:, 0]] - self.rest[t[:, 2]]])
        return float(np.linalg.norm(e, axis=1).max()) if e.size else 0.0


def contact_surface(ctx, resolution: int, where: str) -> ContactSurface:
    """The welded tessellation of the model of ``ctx`` (a :class:`~smem_core.dynamics.terms.TermContext`).

    Vertices that coincide at rest (within 1e-9 of the model length: the shared rims of adjacent parts)
    become one, which keeps the first row of the basis; degenerate triangles are dropped.
    """
    B, tris, rest = ctx.surface_mesh(resolution)
    B = sp.csr_matrix(B)
    tol = 1e-9 * ctx.length
    tree = cKDTree(rest)
    rep = np.arange(rest.shape[0])
    for i, j in sorted(tree.query_pairs(tol)):
        rep[j] = min(rep[j], rep[i])
    # follow chains to the smallest index
    while True:
        nxt = rep[rep]
        if np.array_equal(nxt, rep):
            break
        rep = nxt
    keep, inverse = np.unique(rep, return_inverse=True)
    t = inverse[np.asarray(tris, dtype=np.int64)]
    t = t[(t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])]
    if t.shape[0] == 0:
        raise SmemError(f"{where}: the model's tessellation has no triangle to make a contact surface of")
    Bw = sp.csr_matrix(B[keep])
    Xw = rest[keep]
    cross = np.cross(Xw[t[:, 1]] - Xw[t[:, 0]], Xw[t[:, 2]] - Xw[t[:, 0]])
    tri_area = 0.5 * np.linalg.norm(cross, axis=1)
    areas = np.bincount(t.reshape(-1), weights=np.repeat(tri_area / 3.0, 3), minlength=Xw.shape[0])
    return ContactSurface(basis=Bw, triangles=t.astype(np.int32), rest=Xw, areas=areas)


def _velocity(entry: dict, ctx, where: str) -> np.ndarray:
    v = np.asarray(entry.get("velocity", [0.0, 0.0, 0.0]), dtype=float)
    if not np.all(np.isfinite(v)):
        raise SmemError(f"{where}.velocity: must be finite, got {entry['velocity']}")
    return v * ctx.unit


def planes_of(config: list, ctx, where: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(point [m] (3,), unit normal (3,))]`` of a ``planes`` parameter (scene coordinates, model units), the
    points about the model-local origin like every position of the mechanics; see :func:`plane_velocities`."""
    out = []
    for i, p in enumerate(config):
        n = np.asarray(p["normal"], dtype=float)
        norm = float(np.linalg.norm(n))
        if not (np.isfinite(norm) and norm > 0):
            raise SmemError(f"{where}.planes[{i}].normal: must be a non-zero finite vector, got {p['normal']}")
        point = np.asarray(p["point"], dtype=float)
        if not np.all(np.isfinite(point)):
            raise SmemError(f"{where}.planes[{i}].point: must be finite, got {p['point']}")
        out.append((ctx.disc_model.local(point) * ctx.unit, n / norm))
    return out


def plane_velocities(config: list, ctx, where: str) -> list[np.ndarray]:
    """(3,) velocity [m/s] of each plane of a ``planes`` parameter (zero unless given)."""
    return [_velocity(p, ctx, f"{where}.planes[{i}]") for i, p in enumerate(config)]


def obstacle_velocities(config: list, ctx, where: str) -> list[np.ndarray]:
    """(3,) velocity [m/s] of each mesh of an ``obstacles`` parameter (zero unless given)."""
    return [_velocity(o, ctx, f"{where}.obstacles[{i}]") for i, o in enumerate(config)]


def obstacle_meshes(config: list, ctx, where: str, base_dir=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(vertices (n, 3) [m] about the model-local origin, triangles (m, 3) int)]`` of an ``obstacles``
    parameter; errors name the obstacle's JSON path and file."""
    import os

    import meshio

    from smem_core.stages.geometry import placement

    out = []
    for i, ob in enumerate(config):
        at = f"{where}.obstacles[{i}]"
        path = ob["path"]
        if base_dir is not None and not os.path.isabs(path):
            path = os.path.join(base_dir, path)
        if not os.path.isfile(path):
            raise SmemError(f"{at}.path: {path}: no such file (a triangle mesh meshio reads: OBJ, STL, PLY, ...)")
        try:
            mesh = meshio.read(path)
        except Exception as exc:  # meshio raises many types for unreadable files
            raise SmemError(f"{at}.path: {path}: not a mesh meshio can read ({type(exc).__name__}: {exc})") from None
        tris = [c.data for c in mesh.cells if c.type == "triangle"]
        if not tris:
            raise SmemError(f"{at}.path: {path}: has no triangles (cells: {[c.type for c in mesh.cells]})")
        X = np.asarray(mesh.points, dtype=float)[:, :3]
        if X.shape[1] < 3 or not np.all(np.isfinite(X)):
            raise SmemError(f"{at}.path: {path}: the vertices must be finite 3-D points")
        try:
            pl = placement(float(ob.get("scale", 1.0)), ob.get("transform"))
        except SmemError as exc:
            raise SmemError(str(exc).replace("$.geometry.transform", f"{at}.transform")) from None
        if pl is not None:
            X = X @ pl[0].T + pl[1]
        out.append((ctx.disc_model.local(X) * ctx.unit, np.concatenate(tris).astype(np.int64)))
    return out
