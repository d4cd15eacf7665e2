"""The FEM peer on curved solids: quadratic tetrahedra on curved gmsh meshes (scikit-fem).

Two cantilevers, each meshed by gmsh (OpenCASCADE kernel, element size ``h``, second-order elements, so the
tetrahedra follow the curved wall) and solved with quadratic (P2) vector elements on that isoparametric mesh,
linear isotropic elasticity:

- a cylinder or hollow tube (radius R, inner radius R_i for a tube, length L along z, centred at the origin,
  clamped on the face z = -L/2, gravity along -y): :func:`solve_cylinder`;
- a curved beam, the ring-torus arc of :func:`smem_plugins.geometry.generators.torus_arc` (centre line
  ``R (cos t, sin t, 0)``, t from 0 to the arc's angle, tube radius a, clamped on its end face in the plane
  y = 0, gravity along -z, perpendicular to the arc's plane): :func:`solve_torus_arc`;
- a ball squeezed between two plates, the truncated sphere of
  :func:`smem_plugins.geometry.generators.truncated_sphere` (radius R, flat faces z = +-h bonded to the plates,
  the bottom one held, the top one displaced by a given vector, no gravity): :func:`solve_squeezed_sphere`.

The answers are the quantities smem's measures give: for the cantilevers ``end_deflection``, the area mean
over the free end face of the displacement along the gravity; for the squeezed ball ``reaction_force``, the
force of the top plate on the ball along its displacement; and the three lowest eigenfrequencies of the held
solid (shift-invert Lanczos about 0). Timed by stage, the meshing included.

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
    end_deflection [m] (area mean over the free end of the displacement along the gravity) or reaction_force [N]
    (of a prescribed face on the solid, along its displacement), first_frequency,
    second_frequency and third_frequency [Hz] (the three lowest, ascending) or None,
    volume [m^3] of the mesh, seconds per stage (mesh, assembly, factor, static_solve, eigen_solve; static)."""

    h: float
    tetrahedra: int
    dofs: int
    end_deflection: float | None = None
    reaction_force: float | None = None
    first_frequency: float | None = None
    second_frequency: float | None = None
    third_frequency: float | None = None
    volume: float | None = None
    seconds: dict = field(default_factory=dict)


def _mesh(build, h: float, grade=None):
    """Second-order tetrahedral skfem mesh (MeshTet2) of the OCC solid that ``build(gmsh)`` adds, size ``h``;
    ``grade(gmsh, h)``, if given, sets a background size field (finer elements where the solution is singular)
    and returns the smallest size it asks for."""
    gmsh, meshio, _ = _libs()
    from skfem.io.meshio import from_meshio

    gmsh.initialize(["gmsh", "-nt", "1"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("solid")
        build(gmsh)
        gmsh.model.occ.synchronize()
        smallest = grade(gmsh, h) if grade is not None else h
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.5 * smallest)
        gmsh.model.mesh.generate(3)
        gmsh.model.mesh.setOrder(2)
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "solid.msh")
            gmsh.write(path)
            m = meshio.read(path)
    finally:
        gmsh.finalize()
    return from_meshio(meshio.Mesh(m.points, [c for c in m.cells if c.type == "tetra10"]))


def cylinder_mesh(radius: float, length: float, h: float, inner: float = 0.0):
    """Second-order tetrahedral skfem mesh (MeshTet2) of the cylinder along z centred at the origin (a hollow
    tube of inner radius ``inner`` when it is > 0)."""
    def build(gmsh):
        outer = gmsh.model.occ.addCylinder(0.0, 0.0, -0.5 * length, 0.0, 0.0, length, radius)
        if inner > 0:
            hole = gmsh.model.occ.addCylinder(0.0, 0.0, -0.5 * length, 0.0, 0.0, length, inner)
            gmsh.model.occ.cut([(3, outer)], [(3, hole)])

    return _mesh(build, h)


def torus_arc_mesh(major: float, minor: float, angle: float, h: float):
    """Second-order tetrahedral skfem mesh (MeshTet2) of the ring-torus arc about z from azimuth 0 to ``angle``
    [degrees] (OCC's torus with an angular opening starts at the plane y = 0)."""
    return _mesh(lambda gmsh: gmsh.model.occ.addTorus(0.0, 0.0, 0.0, major, minor, angle=np.radians(angle)), h)


def truncated_sphere_mesh(radius: float, half_height: float, h: float):
    """Second-order tetrahedral skfem mesh (MeshTet2) of the sphere about the origin between ``z = +-half_height``
    (OCC's sphere with latitude limits +-asin(half_height / radius): a zone with two flat disk faces)."""
    lat = float(np.arcsin(half_height / radius))
    return _mesh(lambda gmsh: gmsh.model.occ.addSphere(0.0, 0.0, 0.0, radius, angle1=-lat, angle2=lat), h,
                 grade=_rim_grading(half_height, radius) if RIM_GRADING else None)


#: the truncated sphere's rims, where a bonded face meets the free surface, carry a stress singularity (a
#: bonded edge, which slows P2 convergence there); the peer's mesh is graded towards them: size
#: ``RIM_GRADING[0] h`` on the rims, growing linearly to h at ``RIM_GRADING[1]`` radii (None: uniform)
RIM_GRADING: tuple | None = (0.125, 0.3)


def _rim_grading(half_height: float, radius: float):
    def grade(gmsh, h):
        ratio, reach = RIM_GRADING
        tol = 1e-4 * radius  # OCC pads its bounding boxes by about 1e-7
        rims = [tag for dim, tag in gmsh.model.getEntities(1)
                if abs(abs(gmsh.model.getBoundingBox(dim, tag)[2]) - half_height) < tol
                and abs(gmsh.model.getBoundingBox(dim, tag)[5] - gmsh.model.getBoundingBox(dim, tag)[2]) < tol]
        f = gmsh.model.mesh.field
        dist = f.add("Distance")
        f.setNumbers(dist, "CurvesList", rims)
        f.setNumber(dist, "Sampling", 200)
        th = f.add("Threshold")
        f.setNumber(th, "InField", dist)
        f.setNumber(th, "SizeMin", ratio * h)
        f.setNumber(th, "SizeMax", h)
        f.setNumber(th, "DistMin", 0.0)
        f.setNumber(th, "DistMax", reach * radius)
        f.setAsBackgroundMesh(th)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        return ratio * h

    return grade


def _modal(Kf, basis, free, density: float, lu, sec: dict, res: SolidResult) -> None:
    """The three lowest eigenfrequencies [Hz] of the held solid into ``res`` (timed ``eigen_solve``)."""
    _, _, skfem = _libs()
    from skfem.helpers import dot

    @skfem.BilinearForm
    def mass(a, b, w):
        return density * dot(a, b)

    t0 = time.perf_counter()
    res.first_frequency, res.second_frequency, res.third_frequency = fem_peer.frequencies(
        Kf, skfem.asm(mass, basis)[free][:, free].tocsc(), lu, 3)
    sec["eigen_solve"] = time.perf_counter() - t0


def _volume(mesh) -> float:
    _, _, skfem = _libs()
    return float(skfem.Functional(lambda w: 1.0 + 0.0 * w.x[0]).assemble(
        skfem.Basis(mesh, skfem.ElementTetP1(), intorder=4)))


def _p2_basis(mesh, sec: dict):
    """The P2 vector element and its basis on ``mesh`` (time added to ``sec["mesh"]``)."""
    _, _, skfem = _libs()
    t0 = time.perf_counter()
    vec = skfem.ElementVector(skfem.ElementTetP2())
    # the mapping is quadratic, so the integrands are rational: order 4 is exact for the straight tets and
    # converges with h on the curved ones
    basis = skfem.Basis(mesh, vec, intorder=4)
    sec["mesh"] += time.perf_counter() - t0
    return vec, basis


def _stiffness(basis, youngs_modulus: float, poisson_ratio: float):
    """The linear-elastic stiffness (CSR) on ``basis``."""
    _, _, skfem = _libs()
    from skfem.models.elasticity import lame_parameters, linear_elasticity

    return skfem.asm(linear_elasticity(*lame_parameters(youngs_modulus, poisson_ratio)), basis).tocsr()


def _factor_solve(Kf, rhs: np.ndarray, sec: dict):
    """``(lu, x)``: the factor of the free stiffness and ``Kf x = rhs`` (timed ``factor``, ``static_solve``)."""
    t0 = time.perf_counter()
    lu = fem_peer.factor(Kf)
    sec["factor"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    x = lu.solve(rhs)
    sec["static_solve"] = time.perf_counter() - t0
    return lu, x


def _solve(mesh, clamped_at, free_end_at, gravity: np.ndarray, youngs_modulus: float, poisson_ratio: float,
           density: float, h: float, modal: bool, mesh_seconds: float) -> SolidResult:
    """P2 solve on ``mesh``: clamped where ``clamped_at(x)`` (x: (3, n) points) holds, loaded by the gravity
    (3,) [m/s^2]; the end deflection is the area mean over the facets where ``free_end_at(x)`` holds of u along
    the gravity's direction."""
    _, _, skfem = _libs()
    from skfem.helpers import dot

    sec: dict[str, float] = {"mesh": mesh_seconds}
    vec, basis = _p2_basis(mesh, sec)
    g = np.asarray(gravity, dtype=float)

    t0 = time.perf_counter()
    K = _stiffness(basis, youngs_modulus, poisson_ratio)

    @skfem.LinearForm
    def weight(v, w):
        return density * (g[0] * v[0] + g[1] * v[1] + g[2] * v[2])

    f = skfem.asm(weight, basis)
    clamped = basis.get_dofs(clamped_at).all()
    free = basis.complement_dofs(clamped)
    Kf = K[free][:, free].tocsc()
    sec["assembly"] = time.perf_counter() - t0
    u = np.zeros(K.shape[0])
    lu, u[free] = _factor_solve(Kf, f[free], sec)

    down = g / np.linalg.norm(g)
    facets = mesh.facets_satisfying(free_end_at)
    fb = skfem.FacetBasis(mesh, vec, facets=facets, intorder=4)
    along = skfem.Functional(lambda w: dot(w["u"], down[:, None, None] + 0.0 * w["u"])).assemble(
        fb, u=fb.interpolate(u))
    area = skfem.Functional(lambda w: 1.0 + 0.0 * w.x[0]).assemble(fb)
    res = SolidResult(h=float(h), tetrahedra=int(mesh.t.shape[1]), dofs=int(K.shape[0]),
                      end_deflection=float(along / area), volume=_volume(mesh))
    if modal:
        _modal(Kf, basis, free, density, lu, sec, res)
    sec["static"] = sec["mesh"] + sec["assembly"] + sec["factor"] + sec["static_solve"]
    res.seconds = sec
    return res


def solve_cylinder(radius: float, length: float, youngs_modulus: float, poisson_ratio: float, density: float,
                   gravity: float, h: float, *, modal: bool = True, inner: float = 0.0) -> SolidResult:
    """The clamped cylinder (a tube with ``inner`` > 0) under gravity |g| [m/s^2] along -y with P2 tetrahedra of
    size ``h``; see the module docstring."""
    t0 = time.perf_counter()
    mesh = cylinder_mesh(radius, length, h, inner)
    tol = 1e-9 * length
    return _solve(mesh, lambda x: x[2] < -0.5 * length + tol, lambda x: x[2] > 0.5 * length - tol,
                  np.array([0.0, -float(gravity), 0.0]), youngs_modulus, poisson_ratio, density, h, modal,
                  time.perf_counter() - t0)


def solve_torus_arc(major: float, minor: float, angle: float, youngs_modulus: float, poisson_ratio: float,
                    density: float, gravity: float, h: float, *, modal: bool = True) -> SolidResult:
    """The ring-torus arc (azimuth 0 to ``angle`` [degrees] about z; radii ``major`` > ``minor`` [m]) clamped on
    its face in the plane y = 0, under gravity |g| [m/s^2] along -z, with P2 tetrahedra of size ``h``; the free
    end face is the one at azimuth ``angle``. See the module docstring."""
    t0 = time.perf_counter()
    mesh = torus_arc_mesh(major, minor, angle, h)
    t1 = np.radians(angle)
    normal = np.array([-np.sin(t1), np.cos(t1)])  # of the end face's plane, in xy
    tol = 1e-9 * major

    def at_end(x):
        return np.abs(normal[0] * x[0] + normal[1] * x[1]) < tol

    def at_start(x):
        return (np.abs(x[1]) < tol) & (x[0] > 0)

    return _solve(mesh, at_start, at_end, np.array([0.0, 0.0, -float(gravity)]), youngs_modulus, poisson_ratio,
                  density, h, modal, time.perf_counter() - t0)


def solve_squeezed_sphere(radius: float, half_height: float, displacement, youngs_modulus: float,
                          poisson_ratio: float, density: float, h: float, *, modal: bool = True) -> SolidResult:
    """The truncated sphere (radius ``radius``, flat faces at ``z = +-half_height`` [m]) with its bottom face held
    and its top face moved by ``displacement`` (3,) [m] (both bonded: every component prescribed), no loads, with
    P2 tetrahedra of size ``h``. ``reaction_force`` [N]: the top face's nodal reactions ``K u`` summed and
    projected on the displacement's direction (which equals ``2 W / |displacement|``, W the strain energy, by
    Clapeyron's theorem); the frequencies: both faces held. See the module docstring."""
    t0 = time.perf_counter()
    mesh = truncated_sphere_mesh(radius, half_height, h)
    sec: dict[str, float] = {"mesh": time.perf_counter() - t0}
    _, basis = _p2_basis(mesh, sec)
    t0 = time.perf_counter()
    K = _stiffness(basis, youngs_modulus, poisson_ratio)
    tol = 1e-9 * radius
    bottom = basis.get_dofs(lambda x: x[2] < -half_height + tol)
    top = basis.get_dofs(lambda x: x[2] > half_height - tol)
    d = np.asarray(displacement, dtype=float)
    u = np.zeros(K.shape[0])
    for k in range(3):
        u[top.all(f"u^{k + 1}")] = d[k]
    held = np.union1d(bottom.all(), top.all())
    free = basis.complement_dofs(held)
    Kf = K[free][:, free].tocsc()
    sec["assembly"] = time.perf_counter() - t0
    lu, u[free] = _factor_solve(Kf, -(K[free][:, held] @ u[held]), sec)
    r = K @ u
    on_top = top.all()
    force = float(r[on_top] @ u[on_top]) / float(np.linalg.norm(d))
    res = SolidResult(h=float(h), tetrahedra=int(mesh.t.shape[1]), dofs=int(K.shape[0]), reaction_force=force,
                      volume=_volume(mesh))
    if modal:
        _modal(Kf, basis, free, density, lu, sec, res)
    sec["static"] = sec["mesh"] + sec["assembly"] + sec["factor"] + sec["static_solve"]
    res.seconds = sec
    return res
