"""Trimmed NURBS surfaces end to end: samples, tessellation, closest points, loop checks, readers and writers.

Expected values come from mathematics: areas and volumes of plates with circular holes, cylinders
cut by planes and filleted boxes, and the area of the regular polygon a sampled circle becomes.
"""
import json
import warnings

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_plugins.geometry import step
from smem_plugins.geometry.generators import flat_patch
from smem import load_model as read_model, write_model
from smem_plugins.geometry.nurbs.trimmed import TrimmedNurbsSurface
from smem_plugins.quadrature.raycast_aligned import AlignedRaycastQuadrature

try:
    import OCP  # noqa: F401

    HAVE_OCP = True
except ImportError:
    HAVE_OCP = False
needs_ocp = pytest.mark.skipif(not HAVE_OCP, reason="cadquery-ocp (the 'cad' extra) is not installed")

SIDE, R = 4.0, 0.5  # square plate [0, 4]^2 (parameters [0, 1]^2), hole of radius 0.5 at its centre


def circle_loop(n, centre=(0.5, 0.5), radius=R / SIDE, clockwise=True):
    """(n + 1, 2) regular n-gon inscribed in a circle of the parameter square, closed."""
    th = np.linspace(0.0, 2 * np.pi, n + 1)
    th[-1] = 0.0
    s = -1.0 if clockwise else 1.0
    return np.stack([centre[0] + radius * np.cos(th), centre[1] + s * radius * np.sin(th)], 1)


SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]])


def plate(n, degree=1):
    return TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [SIDE, 0, 0], [0, SIDE, 0], degree=degree),
                                            [SQUARE, circle_loop(n)], name="plate")


def polygon_area(n, r=R):
    return 0.5 * n * r * r * np.sin(2 * np.pi / n)


# ----------------------------------------------------------------- the trimmed part itself

def test_sample_area_is_the_polygon_area_and_converges_to_the_disc():
    errors = []
    for n in (16, 64, 256):
        s = plate(n, degree=2).sample()
        assert s.weights.sum() == pytest.approx(SIDE**2 - polygon_area(n), rel=1e-12)
        errors.append(abs(s.weights.sum() - (SIDE**2 - np.pi * R * R)))
    # second order in the loop spacing: x4 points, /16 error
    assert errors[1] < errors[0] / 12 and errors[2] < errors[1] / 12
    assert errors[2] / (SIDE**2 - np.pi * R * R) < 2e-5


def test_samples_and_tessellation_stay_out_of_the_hole():
    n = 64
    p = plate(n)
    inner = R * np.cos(np.pi / n)  # the polygon's inner radius
    s = p.sample()
    assert np.linalg.norm(s.points[:, :2] - SIDE / 2, axis=1).min() >= inner - 1e-12
    t = p.tessellate(8)
    centroids = t.vertices[t.triangles].mean(axis=1)
    assert np.linalg.norm(centroids[:, :2] - SIDE / 2, axis=1).min() > inner
    a = np.linalg.norm(np.cross(t.vertices[t.triangles[:, 1]] - t.vertices[t.triangles[:, 0]],
                                t.vertices[t.triangles[:, 2]] - t.vertices[t.triangles[:, 0]]), axis=1) / 2
    assert a.sum() == pytest.approx(SIDE**2 - polygon_area(n), rel=1e-12)
    # counter-clockwise about the normal +z; every loop point is a vertex
    e1 = t.vertices[t.triangles[:, 1]] - t.vertices[t.triangles[:, 0]]
    e2 = t.vertices[t.triangles[:, 2]] - t.vertices[t.triangles[:, 0]]
    assert np.all(np.cross(e1, e2)[:, 2] > 0)
    d, _ = cKDTree(t.params).query(np.concatenate(p.loops))
    assert d.max() == 0.0


def test_closest_points_are_clamped_onto_the_trims():
    n = 256
    p = plate(n)
    X = np.array([[2.0, 2.0, 1.0], [2.1, 2.0, -0.5], [3.0, 3.0, 0.3]])
    Y, uv = p.closest_points(X)
    # above the hole: the nearest point is on the hole's rim (radius R, to the polygon's sagitta)
    rim = np.linalg.norm(Y[:2, :2] - SIDE / 2, axis=1)
    assert np.all(np.abs(rim - R) <= R * (1 - np.cos(np.pi / n)) + 1e-12)
    assert np.allclose(Y[:, 2], 0.0)
    assert Y[1, 0] > 2.0  # towards the query's side
    assert np.allclose(Y[2], [3.0, 3.0, 0.0])  # inside the region: the plain closest point
    assert np.all(p.contains(uv))
    assert np.allclose(p.evaluate(uv[:, 0], uv[:, 1]), Y)


def test_moved_and_split_parts_keep_the_region():
    p = plate(64, degree=2)
    q = p.with_control_points(p.control_points * 2.0)
    assert isinstance(q, TrimmedNurbsSurface) and all(np.array_equal(a, b) for a, b in zip(p.loops, q.loops))
    assert q.sample().weights.sum() == pytest.approx(4 * p.sample().weights.sum(), rel=1e-12)
    pieces = p.split(2, 2)
    assert len(pieces) == 4
    assert sum(x.sample().weights.sum() for x in pieces) == pytest.approx(SIDE**2 - polygon_area(64), rel=1e-10)


@pytest.mark.parametrize("loops, match", [
    ([SQUARE[:-1]], "outer loop 0 is open"),
    ([SQUARE, circle_loop(16)[:-1]], "hole loop 1 is open"),
    ([np.array([[0, 0], [1, 1], [1, 0], [0, 1], [0, 0]], float)], "outer loop 0 crosses itself"),
    ([SQUARE, circle_loop(16, centre=(0.9, 0.5), radius=0.3)], "leaves the parameter domain|not a valid region"),
    ([SQUARE * 1.5], "outer loop 0 leaves the parameter domain"),
    ([SQUARE * 0.4, circle_loop(8, centre=(0.7, 0.7), radius=0.1)], "hole loop 1 is not inside the outer loop"),
])
def test_bad_loops_are_clear_errors_naming_part_and_loop(loops, match):
    with pytest.raises(GeometryError, match=match) as e:
        TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [1, 0, 0], [0, 1, 0]), loops, name="lid")
    assert "lid" in str(e.value)


def test_a_loop_slightly_outside_is_clipped_with_a_warning():
    loop = SQUARE.copy()
    loop[1, 0] = 1.0 + 1e-4
    p = TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [1, 0, 0], [0, 1, 0]), [loop], name="lid")
    assert len(p.trim_warnings) == 1 and "lid" in p.trim_warnings[0] and "outer loop 0" in p.trim_warnings[0]
    assert p.loops[0][:, 0].max() == 1.0


def test_json_round_trip_keeps_every_loop_and_names_bad_ones(tmp_path):
    m = Model(parts=[plate(32), flat_patch([0, 0, 1], [1, 0, 0], [0, 1, 0], name="plain")], length_unit="m")
    write_model(m, tmp_path / "m.json")
    back = read_model(tmp_path / "m.json")
    assert isinstance(back.parts[0], TrimmedNurbsSurface) and not isinstance(back.parts[1], TrimmedNurbsSurface)
    assert all(np.array_equal(a, b) for a, b in zip(m.parts[0].loops, back.parts[0].loops))
    data = json.loads((tmp_path / "m.json").read_text())
    data["parts"][0]["loops"][1] = data["parts"][0]["loops"][1][:-1]  # open the hole
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(GeometryError, match=r"bad\.json.*part 0.*hole loop 1 is open"):
        read_model(tmp_path / "bad.json")


# ----------------------------------------------------------------- .3dm

def rhino_cylinder(path, r=1.0, h=2.0):
    import rhino3dm

    f = rhino3dm.File3dm()
    f.Objects.AddBrep(rhino3dm.Brep.CreateFromCylinder(rhino3dm.Cylinder(rhino3dm.Circle(
        rhino3dm.Point3d(0, 0, 0), r), h), True, True))
    f.Write(str(path), 0)


def test_3dm_trimmed_brep_faces_volume_and_round_trip(tmp_path):
    import rhino3dm

    rhino_cylinder(tmp_path / "cyl.3dm")
    m = read_model(tmp_path / "cyl.3dm")
    caps = [p for p in m.parts if isinstance(p, TrimmedNurbsSurface)]
    assert len(m.parts) == 3 and len(caps) == 2
    for cap in caps:  # the cap's loop is the unit circle, projected from the Brep edge
        xyz = cap.evaluate(cap.loops[0][:, 0], cap.loops[0][:, 1])
        assert np.allclose(np.linalg.norm(xyz[:, :2], axis=1), 1.0, atol=1e-9)
    q = AlignedRaycastQuadrature.from_config({}).build(m)
    assert q.volumes.sum() == pytest.approx(2 * np.pi, rel=1e-3)
    with pytest.warns(UserWarning, match="cannot build trimmed Brep faces"):
        write_model(m, tmp_path / "out.3dm")
    back = read_model(tmp_path / "out.3dm")
    f = rhino3dm.File3dm.Read(str(tmp_path / "out.3dm"))  # what Rhino sees: the surfaces, loops in user strings
    for obj, a, b in zip(f.Objects, m.parts, back.parts):
        stored = obj.Attributes.GetUserString("smem.loops")
        if isinstance(a, TrimmedNurbsSurface):
            assert len(json.loads(stored)) == len(a.loops) == len(b.loops)
            assert all(np.array_equal(x, np.array(y)) for x, y in zip(a.loops, json.loads(stored)))
            assert all(np.array_equal(x, y) for x, y in zip(a.loops, b.loops))
        else:
            assert not stored and not isinstance(b, TrimmedNurbsSurface)
        np.testing.assert_allclose(b.grid, a.grid, atol=1e-12)


# ----------------------------------------------------------------- STEP / B-rep through OpenCASCADE

def _watertight_edge_counts(model):
    V, T, off = [], [], 0
    for p in model.parts:
        t = p.tessellate(8)
        V.append(t.vertices)
        T.append(t.triangles + off)
        off += len(t.vertices)
    V, T = np.concatenate(V), np.concatenate(T)
    pairs = cKDTree(V).query_pairs(1e-7 * np.linalg.norm(np.ptp(V, 0)), output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(V), len(V)))
    _, label = connected_components(g, directed=False)
    T = label[T]
    e = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return set(counts.tolist())


def _plate_with_hole():
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder
    from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt

    box = BRepPrimAPI_MakeBox(4.0, 4.0, 1.0).Shape()
    cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(2, 2, -1), gp_Dir(0, 0, 1)), 1.0, 3.0).Shape()
    return BRepAlgoAPI_Cut(box, cyl).Shape(), 16.0 - np.pi


def _cut_cylinder():
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder
    from OCP.gp import gp_Ax1, gp_Ax2, gp_Dir, gp_Pnt, gp_Trsf

    cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)), 1.0, 2.0).Shape()
    half = BRepPrimAPI_MakeBox(gp_Pnt(-5, -5, 0), 10.0, 10.0, 5.0).Shape()  # z > 0, tilted, then raised to z = 1
    tilt, lift = gp_Trsf(), gp_Trsf()
    tilt.SetRotation(gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(0, 1, 0)), 0.4)
    lift.SetTranslation(gp_Pnt(0, 0, 0), gp_Pnt(0, 0, 1))
    half = BRepBuilderAPI_Transform(BRepBuilderAPI_Transform(half, tilt).Shape(), lift).Shape()
    # the plane through (0, 0, 1) cuts the cylinder symmetrically about that point: half the volume remains
    return BRepAlgoAPI_Cut(cyl, half).Shape(), np.pi * 1.0 * 2.0 / 2


def _filleted_box():
    from OCP.BRep import BRep_Tool
    from OCP.BRepFilletAPI import BRepFilletAPI_MakeFillet
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.TopAbs import TopAbs_EDGE
    from OCP.TopExp import TopExp, TopExp_Explorer
    from OCP.TopoDS import TopoDS

    box = BRepPrimAPI_MakeBox(4.0, 3.0, 2.0).Shape()
    fillet = BRepFilletAPI_MakeFillet(box)
    ex = TopExp_Explorer(box, TopAbs_EDGE)
    while ex.More():  # the edge along x at y = z = 0
        e = TopoDS.Edge(ex.Current())
        ex.Next()
        a, b = (BRep_Tool.Pnt_s(v) for v in (TopExp.FirstVertex_s(e), TopExp.LastVertex_s(e)))
        if max(abs(a.Y()), abs(a.Z()), abs(b.Y()), abs(b.Z())) < 1e-12:
            fillet.Add(0.5, e)
            break
    r = 0.5  # the fillet removes (r^2 - pi r^2 / 4) of cross-section along the 4-long edge
    return fillet.Shape(), 24.0 - (r * r - np.pi * r * r / 4) * 4.0


@needs_ocp
@pytest.mark.parametrize("build", [_plate_with_hole, _cut_cylinder, _filleted_box])
def test_brep_solids_volume_and_watertight_tessellation(tmp_path, build):
    from OCP.BRepTools import BRepTools

    shape, exact = build()
    BRepTools.Write_s(shape, str(tmp_path / "solid.brep"))
    m = read_model(tmp_path / "solid.brep")
    assert m.length_unit is None and not m.warnings
    assert all(isinstance(p, TrimmedNurbsSurface) for p in m.parts)
    assert _watertight_edge_counts(m) == {2}
    q = AlignedRaycastQuadrature.from_config({}).build(m)
    assert q.report["unmatched_rays"] == 0
    assert q.volumes.sum() == pytest.approx(exact, rel=1e-3)


@needs_ocp
def test_step_file_through_the_registry(tmp_path):
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    shape, exact = _plate_with_hole()
    w = STEPControl_Writer()
    w.Transfer(shape, STEPControl_AsIs)
    w.Write(str(tmp_path / "plate.stp"))
    m = read_model(tmp_path / "plate.stp")
    assert m.length_unit == "mm" and len(m.parts) == 7
    holes = [p for p in m.parts if len(p.loops) == 2]
    assert len(holes) == 2  # top and bottom faces
    area = sum(p.sample().weights.sum() for p in m.parts)
    exact_area = 2 * (16 - np.pi) + 4 * 4.0 + 2 * np.pi
    assert area == pytest.approx(exact_area, rel=1e-4)


def test_step_without_opencascade_names_the_extra(tmp_path, monkeypatch):
    (tmp_path / "x.step").write_text("ISO-10303-21;\nEND-ISO-10303-21;\n")
    monkeypatch.setattr(step, "_occ", lambda: False)
    for name in ("x.step",):
        with pytest.raises(GeometryError, match=r"x\.step.*pip install 'smem\[cad\]'"):
            read_model(tmp_path / name)


@needs_ocp
def test_unreadable_step_is_a_clear_error(tmp_path):
    (tmp_path / "bad.stp").write_text("not a step file\n")
    with pytest.raises(GeometryError, match=r"bad\.stp.*not a readable STEP file"):
        read_model(tmp_path / "bad.stp")
    (tmp_path / "bad.brep").write_text("nothing\n")
    with pytest.raises(GeometryError, match=r"bad\.brep.*not a readable OpenCASCADE B-rep file"):
        read_model(tmp_path / "bad.brep")


def test_warnings_are_not_raised_for_valid_trims():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert plate(16).trim_warnings == []


@needs_ocp
@pytest.mark.parametrize("build", [_plate_with_hole, _cut_cylinder, _filleted_box])
def test_iges_trimmed_surfaces_from_opencascade(tmp_path, build):
    """OpenCASCADE's IGES writer (faces mode) writes each face as a 144 over a 128 with 142 loops whose
    parameter-space curves are 102 composites of 126 B-splines."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_NurbsConvert
    from OCP.IGESControl import IGESControl_Writer

    shape, exact = build()
    w = IGESControl_Writer("MM", 0)
    w.AddShape(BRepBuilderAPI_NurbsConvert(shape, True).Shape())
    w.ComputeModel()
    w.Write(str(tmp_path / "solid.igs"))
    m = read_model(tmp_path / "solid.igs")
    assert m.length_unit == "mm"
    assert all(isinstance(p, TrimmedNurbsSurface) for p in m.parts)
    assert not any("untrimmed" in x for x in m.warnings)
    q = AlignedRaycastQuadrature.from_config({}).build(m)
    assert q.report["unmatched_rays"] == 0
    assert q.volumes.sum() == pytest.approx(exact, rel=1e-3)
