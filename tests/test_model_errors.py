"""read_model / write_model dispatch, check_model, and the file-source stages."""
import json

import numpy as np
import pytest

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_core.stages import ModelFileSource
from smem_plugins.geometry import file_sources
from smem_plugins.geometry.mesh import TriangleMeshPart
from smem import load_model as read_model, write_model
from smem_plugins.geometry.model_io import atomic_write, check_model
from smem_plugins.geometry.nurbs.surface import NurbsSurface

FILE_SOURCES = file_sources()
READ_SUFFIXES = (".igs", ".iges", ".3dm", ".json", ".obj", ".stl", ".ply", ".vtu", ".step", ".stp", ".brep")

TET_V = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
TET_T = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]


def saddle(name="saddle", shift=0.0):
    grid = np.array([[[i, j, (i - 1) * (j - 1) + shift] for j in range(3)] for i in range(3)], dtype=float)
    return NurbsSurface((2, 2), ([0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 1, 1]), grid, np.full((3, 3), 0.8), name=name)


def write_doc(path, parts):
    path.write_text(json.dumps({"format": "smem-model", "version": 1, "parts": parts}))
    return path


def nurbs_entry(grid, weights=None, knots=((0, 0, 1, 1), (0, 0, 1, 1)), degrees=(1, 1)):
    d = {"family": "nurbs", "degrees": list(degrees), "knots": [list(k) for k in knots],
         "control_points": np.asarray(grid, dtype=float).tolist()}
    if weights is not None:
        d["weights"] = weights
    return d


SQUARE = [[[0, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0]]]


def assert_names(excinfo, filename, part=None, *words):
    msg = str(excinfo.value)
    assert filename in msg, msg
    if part is not None:
        assert f"part {part}" in msg, msg
    for w in words:
        assert w in msg, msg


# ------------------------------------------------------------------ dispatch


@pytest.mark.parametrize("suffix", [".json", ".igs", ".iges", ".3dm"])
def test_write_read_round_trip_by_suffix(tmp_path, suffix):
    model = Model([saddle("a"), saddle("b", shift=2.0)])
    path = tmp_path / f"model{suffix.upper() if suffix == '.igs' else suffix}"  # suffixes are case-blind
    write_model(model, path)
    back = read_model(path)
    assert back.source == str(path)
    for a, b in zip(model.parts, back.parts):
        assert b.name == a.name
        u = np.linspace(0, 1, 5)
        np.testing.assert_allclose(b.evaluate(u, u[::-1]), a.evaluate(u, u[::-1]), atol=1e-14)


def test_mesh_suffix_dispatch(tmp_path):
    import meshio

    path = tmp_path / "tet.ply"
    meshio.write_points_cells(path, np.array(TET_V), [("triangle", np.array(TET_T))])
    (part,) = read_model(path).parts
    assert isinstance(part, TriangleMeshPart) and part.area() == pytest.approx(1.5 + np.sqrt(3) / 2)


def test_unknown_suffixes(tmp_path):
    path = tmp_path / "model.sat"
    path.write_text("700 0 1 0")
    with pytest.raises(GeometryError) as e:
        read_model(path)
    assert_names(e, "model.sat", None, ".sat", *READ_SUFFIXES)
    with pytest.raises(GeometryError) as e:
        write_model(Model([saddle()]), tmp_path / "out.stl")
    assert_names(e, "out.stl", None, ".3dm", ".json", ".igs")
    assert not (tmp_path / "out.stl").exists()


@pytest.mark.parametrize("name", ["a.igs", "b.iges", "c.3dm", "d.json", "e.obj", "f.stl", "g.ply", "h.vtu", "i.step",
                                  "j.stp", "k.brep"])
def test_missing_file_for_every_reader(tmp_path, name):
    with pytest.raises(GeometryError) as e:
        read_model(tmp_path / name)
    assert_names(e, name, None, "not found")


def test_directory_instead_of_file(tmp_path):
    folder = tmp_path / "folder.json"
    folder.mkdir()
    with pytest.raises(GeometryError) as e:
        read_model(folder)
    assert_names(e, "folder.json", None, "not a file")


# ------------------------------------------------------------------ the checks, through files


def test_nan_control_point(tmp_path):
    path = tmp_path / "nan.json"
    bad = nurbs_entry(SQUARE)
    bad["control_points"][1][1][2] = "NAN_HERE"
    text = json.dumps({"format": "smem-model", "version": 1, "parts": [nurbs_entry(SQUARE), bad]})
    path.write_text(text.replace('"NAN_HERE"', "NaN"))  # Python's json reads the NaN token
    with pytest.raises(GeometryError) as e:
        read_model(path)
    assert_names(e, "nan.json", 1, "finite")


def test_non_positive_weights(tmp_path):
    path = write_doc(tmp_path / "weights.json", [nurbs_entry(SQUARE, [[1, 1], [0, 1]])])
    with pytest.raises(GeometryError) as e:
        read_model(path)
    assert_names(e, "weights.json", 0, "weights must be finite and > 0")


def test_knot_vector_of_wrong_length(tmp_path):
    path = write_doc(tmp_path / "knots.json",
                     [nurbs_entry(SQUARE), nurbs_entry(SQUARE, knots=((0, 0, 0.5, 1, 1), (0, 0, 1, 1)))])
    with pytest.raises(GeometryError) as e:
        read_model(path)
    assert_names(e, "knots.json", 1, "2 + 1 + 1 = 4")


def test_decreasing_knots(tmp_path):
    grid = [[[i, j, 0] for j in range(2)] for i in range(3)]
    path = write_doc(tmp_path / "decreasing.json", [nurbs_entry(grid, knots=((0, 0, 0.7, 0.2, 1), (0, 0, 1, 1)))])
    with pytest.raises(GeometryError) as e:
        read_model(path)
    assert_names(e, "decreasing.json", 0, "non-decreasing")


@pytest.mark.parametrize(
    "grid",
    [
        [[[0, 0, 0], [0, 0, 0]], [[1, 0, 0], [1, 0, 0]]],  # two coincident rows: a line, not a surface
        [[[0, 0, 0], [1, 1, 1]], [[2, 2, 2], [3, 3, 3]]],  # all points on one line
        [[[1, 2, 3], [1, 2, 3]], [[1, 2, 3], [1, 2, 3]]],  # a single point
    ],
)
def test_degenerate_zero_area_surface(tmp_path, grid):
    path = write_doc(tmp_path / "flat.json", [nurbs_entry(SQUARE), nurbs_entry(grid)])
    with pytest.raises(GeometryError) as e:
        read_model(path)
    assert_names(e, "flat.json", 1, "degenerate")


def test_tiny_but_valid_surface_passes():
    # area / diagonal^2 = 1e-8 >> 1e-12: thin, not degenerate
    thin = NurbsSurface((1, 1), ([0, 0, 1, 1], [0, 0, 1, 1]), [[[0, 0, 0], [0, 1e-8, 0]], [[1, 0, 0], [1, 1e-8, 0]]])
    assert check_model(Model([thin]), "thin.json").parts[0] is thin


def test_empty_model(tmp_path):
    with pytest.raises(GeometryError) as e:
        read_model(write_doc(tmp_path / "none.json", []))
    assert_names(e, "none.json", None, "no parts")


def test_malformed_json_and_corrupt_iges(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "smem-model", "version": 1, "parts": [}')
    with pytest.raises(GeometryError) as e:
        read_model(bad)
    assert_names(e, "bad.json", None, "line 1, column 50")
    igs = tmp_path / "bad.igs"
    igs.write_text("S      1\n" + "garbage " * 20 + "\n")
    with pytest.raises(GeometryError) as e:
        read_model(igs)
    assert_names(e, "bad.igs", None, "not a readable IGES file")


def test_check_model_on_a_deformed_model():
    tet = TriangleMeshPart(TET_V, TET_T, name="tet")
    moved = np.array(TET_V)
    moved[2, 1] = np.inf
    blown = Model([tet, tet.with_control_points(moved)])
    with pytest.raises(GeometryError) as e:
        check_model(blown, "frame_0007.json")
    assert_names(e, "frame_0007.json", 1, "not finite", "'tet'")
    crushed = Model([tet.with_control_points(np.zeros((4, 3)))])
    with pytest.raises(GeometryError) as e:
        check_model(crushed, "frame_0008.json")
    assert_names(e, "frame_0008.json", 0, "degenerate")


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("previous")

    def fail(tmp):
        with open(tmp, "w") as f:
            f.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, fail)
    assert target.read_text() == "previous"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]
    with pytest.raises(GeometryError, match="folder"):
        atomic_write(tmp_path / "no" / "such" / "x.json", lambda t: None)


# ------------------------------------------------------------------ stages


def test_file_sources(tmp_path):
    assert {c.type for c in FILE_SOURCES} == {"iges", "rhino3dm", "smem_json", "mesh", "step"}
    suffixes = [s for c in FILE_SOURCES for s in c.suffixes]
    assert sorted(suffixes) == sorted(READ_SUFFIXES)
    model = Model([saddle("x")])
    for cls in FILE_SOURCES:
        assert issubclass(cls, ModelFileSource) and cls.kind == "geometry"
        assert set(cls.params) == {"path", "scale", "transform", "refine"}
        assert cls.params["path"].kind == "path" and cls.params["path"].required
        assert cls.doc()
        if cls.type in ("mesh", "step"):  # read only
            continue
        path = tmp_path / f"scene_model{cls.suffixes[0]}"
        write_model(model, path)
        loaded = cls.from_config({"type": cls.type, "path": str(path)}).load()
        assert [p.name for p in loaded.parts] == ["x"]
        assert cls.schema()["required"] == ["type", "path"]
    mesh_src = next(c for c in FILE_SOURCES if c.type == "mesh")
    with pytest.raises(GeometryError, match="nothing.obj"):
        mesh_src.from_config({"path": str(tmp_path / "nothing.obj")}).load()
