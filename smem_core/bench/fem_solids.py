"""The FEM peer on curved solids: quadratic tetrahedra on curved gmsh meshes (scikit-fem).

A cylinder or hollow tube cantilever (radius R, inner radius R_i for a tube, length L along z, centred at
the origin, clamped on the face z = -L/2, gravity along -y) is meshed by gmsh (OpenCASCADE kernel, element size ``h``,
second-order elements, so the tetrahedra follow the curved wall) and solved with quadratic
(P2) vector elements on that isoparametric mesh, linear isotropic elasticity. The answer is the
quantity smem's ``end_deflection`` measure gives: the area mean of ``-u_y`` over the free end face,
and the first eigenfrequency (shift-invert Lanczos about 0). Timed by stage, the meshing included.

gmsh and scikit-fem are the optional dependency ``smem[bench]``.
"""
from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import SmemError
from . import fem_peer


def _libs():
    try:
        import gmsh
        import meshio
        import skfem
    except ImportError:  # pragma: no cover - depends on the environment
        raise SmemError("the curved FEM peer needs gmsh and scikit-fem: pip install 'smem[bench]'") from None
    return gmsh, meshio, skfem


@dataclass
class SolidResult:
    """One P2 solve of a curved solid: element size h [m], tetrahedra, dofs (scalar unknowns),
    end_deflection [m] (area mean of -u_y over the free end), first_frequency [Hz] or None,
    volume [m^3] of the mesh, seconds per stage (mesh, assembly, factor, static_solve, eigen_solve; static)."""

    h: float
    tetrahedra: int
    dofs: int
    end_deflection: float | None = None
    first_frequency: float | None = None
    volume: float | None = None
    seconds: dict = field(default_factory=dict)


def cylinder_mesh(radius: float, length: float, h: float, inner: float = 0.0):
    """Second-order tetrahedral skfem mesh (MeshTet2) of the cylinder along z centred at the origin (a hollow
    tube of inner radius ``inner`` when it is > 0)."""
    gmsh, meshio, _ = _libs()
    from skfem.io.meshio import from_meshio

    gmsh.initialize(["gmsh", "-nt", "1"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("cylinder")
        outer = gmsh.model.occ.addCylinder(0.0, 0.0, -0.5 * length, 0.0, 0.0, length, radius)
        if inner > 0:
            hole = gmsh.model.occ.addCylinder(0.0, 0.0, -0.5 * length, 0.0, 0.0, length, inner)
            gmsh.model.occ.cut([(3, outer)], [(3, hole)])
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * h)
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.setOrder(2)
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "cylinder.msh")
            gmsh.write(path)
            m = meshio.read(path)
    finally:
        gmsh.finalize()
    return from_meshio(meshio.Mesh(m.points, [c for c in m.cells if c.type == "tetra10"]))


def solve_cylinder(radius: float, length: float, youngs_modulus: float, poisson_ratio: float, density: float,
                   gravity: float, h: float, *, modal: bool = True, inner: float = 0.0) -> SolidResult:
    """The clamped cylinder (a tube with ``inner`` > 0) under gravity with P2 tetrahedra of size ``h``; see the
    module docstring."""
    _, _, skfem = _libs()
    from skfem.helpers import dot
    from skfem.models.elasticity import lame_parameters, linear_elasticity

    sec: dict[str, float] = {}
    t0 = time.perf_counter()
    mesh = cylinder_mesh(radius, length, h, inner)
    vec = skfem.ElementVector(skfem.ElementTetP2())
    # the mapping is quadratic, so the integrands are rational: order 4 is exact for the straight tets and
    # converges with h on the curved ones
    basis = skfem.Basis(mesh, vec, intorder=4)
    sec["mesh"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    K = skfem.asm(linear_elasticity(*lame_parameters(youngs_modulus, poisson_ratio)), basis)

    @skfem.LinearForm
    def weight(v, w):
        return -density * gravity * v[1]

    f = skfem.asm(weight, basis)
    clamped = basis.get_dofs(lambda x: x[2] < -0.5 * length + 1e-9 * length).all()
    free = basis.complement_dofs(clamped)
    Kf = K[free][:, free].tocsc()
    sec["assembly"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    lu = fem_peer.factor(Kf)
    sec["factor"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    u = np.zeros(K.shape[0])
    u[free] = lu.solve(f[free])
    sec["static_solve"] = time.perf_counter() - t0

    facets = mesh.facets_satisfying(lambda x: x[2] > 0.5 * length - 1e-9 * length)
    fb = skfem.FacetBasis(mesh, vec, facets=facets, intorder=4)
    uy = skfem.Functional(lambda w: w["u"][1]).assemble(fb, u=fb.interpolate(u))
    area = skfem.Functional(lambda w: 1.0 + 0.0 * w.x[0]).assemble(fb)
    volume = skfem.Functional(lambda w: 1.0 + 0.0 * w.x[0]).assemble(skfem.Basis(mesh, skfem.ElementTetP1(),
                                                                                   intorder=4))
    res = SolidResult(h=float(h), tetrahedra=int(mesh.t.shape[1]), dofs=int(K.shape[0]),
                      end_deflection=float(-uy / area), volume=float(volume))
    if modal:
        @skfem.BilinearForm
        def mass(a, b, w):
            return density * dot(a, b)

        t0 = time.perf_counter()
        res.first_frequency = fem_peer.first_frequency(Kf, skfem.asm(mass, basis)[free][:, free].tocsc(), lu)
        sec["eigen_solve"] = time.perf_counter() - t0
    sec["static"] = sec["mesh"] + sec["assembly"] + sec["factor"] + sec["static_solve"]
    res.seconds = sec
    return res
