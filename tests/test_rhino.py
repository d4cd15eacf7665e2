"""Rhino .3dm reading and writing through rhino3dm."""
import numpy as np
import pytest
import rhino3dm

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_plugins.geometry.mesh import TriangleMeshPart
from smem_plugins.geometry.nurbs.surface import NurbsSurface
from smem_plugins.geometry.rhino import read_3dm, write_3dm


def random_surface(rng, name, degrees):
    pu, pv = degrees
    nu, nv = pu + 1 + int(rng.integers(0, 4)), pv + 1 + int(rng.integers(0, 4))
    knots = []
    for n, p in ((nu, pu), (nv, pv)):
        inner = np.sort(rng.uniform(0, 1, n - p - 1))
        knots.append(np.concatenate([np.zeros(p + 1), inner, np.ones(p + 1)]) * 2.3 + 0.4)
    return NurbsSurface(degrees, tuple(knots), rng.normal(size=(nu, nv, 3)) * 10, rng.uniform(0.2, 4.0, (nu, nv)),
                        name=name)


def divergence_volume(part, extra=4):
    """Volume enclosed by outward-oriented parts: (1/3) sum w X.n (divergence theorem)."""
    s = part.sample(extra=extra)
    return float(np.sum(s.weights * np.einsum("ij,ij->i", s.points, s.normals)) / 3.0)


def rhino_point(srf, u, v):
    p = srf.PointAt(float(u), float(v))
    return np.array([p.X, p.Y, p.Z])


def test_exact_round_trip_of_rational_surfaces(tmp_path):
    rng = np.random.default_rng(0)
    model = Model([random_surface(rng, f"patch{i}", d) for i, d in enumerate([(1, 1), (2, 3), (3, 2), (3, 3), (1, 2)])])
    path = tmp_path / "rt.3dm"
    write_3dm(model, path)
    back = read_3dm(path)
    assert back.warnings == []
    assert [p.name for p in back.parts] == [p.name for p in model.parts]
    for a, b in zip(model.parts, back.parts):
        assert a.degrees == b.degrees and a.shape == b.shape
        assert all(np.array_equal(x, y) for x, y in zip(a.knots, b.knots))
        # weighted storage w x, read back as (w x) / w: at most rounding of one product and one quotient
        np.testing.assert_allclose(b.weights, a.weights, rtol=1e-15, atol=0)
        np.testing.assert_allclose(b.grid, a.grid, rtol=1e-15, atol=1e-15 * np.abs(a.grid).max())


def test_written_surfaces_evaluate_like_ours_in_rhino(tmp_path):
    # rhino3dm's own evaluator is the independent reference for knots and weighted points
    rng = np.random.default_rng(1)
    s = random_surface(rng, "eval", (3, 2))
    path = tmp_path / "eval.3dm"
    write_3dm(Model([s]), path)
    srf = rhino3dm.File3dm.Read(str(path)).Objects[0].Geometry
    (u0, u1), (v0, v1) = s.domain
    for u in np.linspace(u0, u1, 6):
        for v in np.linspace(v0, v1, 5):
            np.testing.assert_allclose(rhino_point(srf, u, v), s.evaluate(u, v)[0], atol=1e-12 * 10)


def test_rhino_made_rational_surface_reads_with_weighted_points(tmp_path):
    # a surface built with rhino3dm from homogeneous points (w x, w y, w z, w)
    rng = np.random.default_rng(2)
    ns = rhino3dm.NurbsSurface.Create(3, True, 3, 2, 4, 3)
    for kl, k in ((ns.KnotsU, [0.0, 0.0, 0.3, 1.0, 1.0]), (ns.KnotsV, [0.0, 0.6, 1.0])):
        for i, x in enumerate(k):
            kl[i] = x
    for i in range(4):
        for j in range(3):
            w, x = rng.uniform(0.5, 2.0), rng.normal(size=3)
            ns.Points[(i, j)] = rhino3dm.Point4d(*(w * x), w)
    f = rhino3dm.File3dm()
    f.Objects.AddSurface(ns)
    path = tmp_path / "rhino_made.3dm"
    f.Write(str(path), 0)
    s = read_3dm(path).parts[0]
    assert s.degrees == (2, 1) and s.shape == (4, 3)
    assert np.array_equal(s.knots[0], [0, 0, 0, 0.3, 1, 1, 1]) and np.array_equal(s.knots[1], [0, 0, 0.6, 1, 1])
    for u in np.linspace(0, 1, 5):
        for v in np.linspace(0, 1, 4):
            np.testing.assert_allclose(s.evaluate(u, v)[0], rhino_point(ns, u, v), atol=1e-13)


def test_periodic_surface_is_clamped_with_the_same_shape(tmp_path):
    rng = np.random.default_rng(3)
    ns = rhino3dm.NurbsSurface.Create(3, True, 4, 3, 7, 4)
    ns.KnotsU.CreatePeriodicKnots(1.0)
    ns.KnotsV.CreateUniformKnots(1.0)
    for i in range(7):
        for j in range(4):
            w, x = rng.uniform(0.5, 2.0), rng.normal(size=3)
            ns.Points[(i, j)] = rhino3dm.Point4d(*(w * x), w)
    f = rhino3dm.File3dm()
    f.Objects.AddSurface(ns)
    path = tmp_path / "periodic.3dm"
    f.Write(str(path), 0)
    m = read_3dm(path)
    s = m.parts[0]
    assert any("clamped" in w for w in m.warnings)
    d0, d1 = ns.Domain(0), ns.Domain(1)
    assert s.domain == ((d0.T0, d0.T1), (d1.T0, d1.T1))
    for u in np.linspace(d0.T0, d0.T1, 9):
        for v in np.linspace(d1.T0, d1.T1, 4):
            np.testing.assert_allclose(s.evaluate(u, v)[0], rhino_point(ns, u, v), atol=1e-13)


def test_brep_sphere_faces_area_and_volume(tmp_path):
    r = 2.0
    f = rhino3dm.File3dm()
    f.Objects.AddBrep(rhino3dm.Brep.CreateFromSphere(rhino3dm.Sphere(rhino3dm.Point3d(0, 0, 0), r)))
    path = tmp_path / "sphere.3dm"
    f.Write(str(path), 0)
    (s,) = read_3dm(path).parts
    assert s.area() == pytest.approx(4 * np.pi * r**2, rel=1e-10)  # exact rational sphere
    assert divergence_volume(s) == pytest.approx(4 / 3 * np.pi * r**3, rel=1e-6)


def test_reversed_face_is_turned_to_the_face_normal(tmp_path):
    # Brep.Flip marks the faces reversed: the enclosed volume seen through the normals becomes negative
    r = 1.5
    b = rhino3dm.Brep.CreateFromSphere(rhino3dm.Sphere(rhino3dm.Point3d(0, 0, 0), r))
    b.Flip()
    assert b.Faces[0].OrientationIsReversed
    box = rhino3dm.Brep.CreateFromBox(rhino3dm.Box(rhino3dm.BoundingBox(rhino3dm.Point3d(0, 0, 0), rhino3dm.Point3d(1, 2, 3))))
    f = rhino3dm.File3dm()
    f.Objects.AddBrep(b)
    f.Objects.AddBrep(box)
    path = tmp_path / "flipped.3dm"
    f.Write(str(path), 0)
    parts = read_3dm(path).parts
    assert len(parts) == 7
    assert divergence_volume(parts[0]) == pytest.approx(-4 / 3 * np.pi * r**3, rel=1e-6)
    assert sum(divergence_volume(p) for p in parts[1:]) == pytest.approx(6.0, rel=1e-12)  # 1 x 2 x 3 box


def test_trimmed_face_keeps_its_trims(tmp_path):
    circle = rhino3dm.Circle(rhino3dm.Point3d(0, 0, 0), 1.0).ToNurbsCurve()
    b = rhino3dm.Brep.CreateTrimmedPlane(rhino3dm.Plane.WorldXY(), circle)
    f = rhino3dm.File3dm()
    attr = rhino3dm.ObjectAttributes()
    attr.Name = "disk"
    f.Objects.AddBrep(b, attr)
    path = tmp_path / "trimmed.3dm"
    f.Write(str(path), 0)
    m = read_3dm(path)
    assert m.warnings == []
    assert m.parts[0].name == "disk.0"
    # the part is the unit disk (area pi, to the inscribed polygon of its sampled circle), not the plane under it
    loop = m.parts[0].loops[0]
    n = loop.shape[0] - 1
    assert m.parts[0].area() == pytest.approx(np.pi, rel=2 * (2 * np.pi / n) ** 2 / 6)
    assert m.parts[0].area() < np.pi


def test_errors(tmp_path):
    missing = tmp_path / "absent.3dm"
    with pytest.raises(GeometryError, match="absent.3dm.*not found"):
        read_3dm(missing)
    junk = tmp_path / "junk.3dm"
    junk.write_bytes(b"\x00\x01 definitely not a 3dm file" * 20)
    with pytest.raises(GeometryError, match="junk.3dm"):
        read_3dm(junk)
    f = rhino3dm.File3dm()
    f.Objects.AddPoint(rhino3dm.Point3d(1, 2, 3))
    points_only = tmp_path / "points.3dm"
    f.Write(str(points_only), 0)
    with pytest.raises(GeometryError, match="points.3dm.*no NURBS surface"):
        read_3dm(points_only)


def test_writer_refuses_mesh_parts_and_leaves_nothing(tmp_path):
    rng = np.random.default_rng(4)
    tet = TriangleMeshPart([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    path = tmp_path / "out.3dm"
    with pytest.raises(GeometryError) as e:
        write_3dm(Model([random_surface(rng, "a", (2, 2)), tet]), path)
    assert "out.3dm" in str(e.value) and "part 1" in str(e.value)
    assert list(tmp_path.iterdir()) == []
