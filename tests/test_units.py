"""Length units of model files, geometry.scale / geometry.transform, and the unit labels of every writer."""
import json
import math
import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest
import rhino3dm

import smem
from smem_core.cli import main
from smem_core.errors import SceneError, SmemError
from smem_core.geometry import Model
from smem_core.output import RunFolder
from smem_core.scene import load_scene
from smem_plugins.geometry.generators import BoxSource, SphereSource, box, sphere
from smem_plugins.geometry.iges import global_parameters, iges_length_unit, read_iges, write_iges
from smem_plugins.geometry.rhino import read_3dm, write_3dm
from smem_plugins.geometry.smem_json import read_json, write_json


def surface_volume(model: Model) -> float:
    """Enclosed volume by the divergence theorem, V = 1/3 sum over the surface of x . n dA (outward normals)."""
    total = 0.0
    for part in model.parts:
        s = part.sample("gauss_legendre", extra=4)
        total += float(np.sum(np.einsum("ij,ij->i", s.points, s.normals) * s.weights)) / 3.0
    return total


def g_section(text: str) -> list[str]:
    """Free-format Global record text as IGES G lines (72 columns, then G and the sequence number)."""
    chunks = [text[i:i + 72] for i in range(0, len(text), 72)]
    return [f"{c:<72}G{k:>7d}" for k, c in enumerate(chunks, start=1)]


def with_global(iges_text: str, record: str) -> str:
    """The IGES text with its Global section replaced by ``record`` (the T line's G count updated)."""
    lines = iges_text.splitlines()
    g = g_section(record)
    out = [ln for ln in lines if ln[72] == "S"] + g + [ln for ln in lines if ln[72] in "DP"]
    t = next(ln for ln in lines if ln[72] == "T")
    t = t[:8] + f"G{len(g):>7d}" + t[16:]
    return "\n".join(out + [t]) + "\n"


# A Global record written as another system would: delimiters given, Hollerith strings holding
# commas and semicolons, spread over two lines; parameter 14 = 2 (millimetres), 15 = 2HMM.
MM_RECORD = ("1H,,1H;,7HPart, A,12Hpart;one.igs,8HSome CAD,5H1.0.0,32,38,6,308,15,7HPart, A,1.0,2,2HMM,1,0.001,"
             "15H20240101.120000,1.0E-06,120.0,6HAuthor,3HOrg,11,0,15H20240101.120000;")


def test_global_section_parser_reads_hollerith_strings_with_delimiters(tmp_path):
    path = tmp_path / "g.igs"
    path.write_text("\n".join(g_section(MM_RECORD)) + "\n")
    params = global_parameters(path)
    assert params[2] == "Part, A" and params[3] == "part;one.igs" and params[13] == "2" and params[14] == "MM"
    assert len(params) == 25


@pytest.mark.parametrize("flag, name, unit", [
    ("1", "IN", "in"), ("2", "MM", "mm"), ("4", "FT", "ft"), ("6", "M", "m"), ("10", "CM", "cm"),
    ("3", "M", "m"),      # flag 3: the unit is the one parameter 15 names
    ("", "", "in"),       # parameter 14 defaults to 1, inches (IGES 5.3, section 2.2.4.3)
])
def test_iges_unit_flags(flag, name, unit):
    params = [""] * 13 + [flag, name]
    assert iges_length_unit(params) == (unit, None)


def test_iges_unknown_unit_flag_warns_and_declares_none():
    unit, note = iges_length_unit([""] * 13 + ["42", ""])
    assert unit is None and "42" in note


def iges_file(tmp_path, record: str = MM_RECORD, name: str = "part.igs"):
    path = tmp_path / name
    base = tmp_path / "base.igs"
    write_iges(sphere(radius=50.0), base)
    path.write_text(with_global(base.read_text(), record))
    return path


def test_an_iges_file_in_millimetres_is_read_as_millimetres_and_smem_info_shows_it(tmp_path, capsys):
    path = iges_file(tmp_path)
    model = read_iges(path)
    assert model.length_unit == "mm" and model.warnings == []
    assert smem.load_model(path).length_unit == "mm"
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["length_unit"] == "mm"
    np.testing.assert_allclose(info["bounding_box"], [[-50, -50, -50], [50, 50, 50]], atol=1e-12)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "length unit            millimetres (mm)" in out
    assert "[-50, -50, -50] .. [50, 50, 50] mm" in out


def scene_file(tmp_path, geometry: dict, length_unit: str = "m", **extra) -> str:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps({"geometry": geometry, "length_unit": length_unit, **extra}))
    return str(path)


def test_a_scene_whose_unit_disagrees_with_the_file_warns_naming_both(tmp_path, capsys):
    iges_file(tmp_path)
    scene = load_scene(scene_file(tmp_path, {"type": "iges", "path": "part.igs"}, "m"))
    model = scene.stage("geometry").load()
    (warning,) = model.warnings
    assert "millimetres (mm)" in warning and "metres (m)" in warning and "1000 x" in warning
    assert "geometry.scale to 0.001" in warning
    assert model.length_unit == "m"  # what the simulation takes the coordinates as
    assert main(["info", scene_file(tmp_path, {"type": "iges", "path": "part.igs"}, "m"), "--no-preprocess"]) == 0
    assert "warning: the model file declares millimetres (mm) but the scene's length_unit is metres (m)" in \
        capsys.readouterr().out


def test_a_matching_unit_or_a_converting_scale_gives_no_warning(tmp_path):
    iges_file(tmp_path)
    same = load_scene(scene_file(tmp_path, {"type": "iges", "path": "part.igs"}, "mm")).stage("geometry").load()
    assert same.warnings == [] and same.length_unit == "mm"
    conv = load_scene(scene_file(tmp_path, {"type": "iges", "path": "part.igs", "scale": 0.001}, "m"))
    model = conv.stage("geometry").load()
    assert model.warnings == [] and model.length_unit == "m"
    np.testing.assert_allclose(model.bounding_box(), [[-0.05] * 3, [0.05] * 3], rtol=1e-14)


def test_scale_multiplies_the_bounding_box_by_s_and_the_volume_by_s_cubed():
    r, s = 0.5, 1000.0
    plain = SphereSource.from_config({"radius": r}).load()
    scaled = SphereSource.from_config({"radius": r, "scale": s}).load()
    # control points of the exact sphere span [-r, r] in every direction
    np.testing.assert_allclose(plain.bounding_box(), [[-r] * 3, [r] * 3], rtol=1e-15)
    np.testing.assert_allclose(scaled.bounding_box(), [[-s * r] * 3, [s * r] * 3], rtol=1e-15)
    v = 4.0 / 3.0 * math.pi * r ** 3
    assert surface_volume(plain) == pytest.approx(v, rel=1e-5)
    assert surface_volume(scaled) == pytest.approx(1e9 * surface_volume(plain), rel=1e-12)
    for a, b in zip(plain.parts, scaled.parts):
        np.testing.assert_array_equal(a.weights, b.weights)  # weights unchanged
        u = np.linspace(0, 1, 7)
        np.testing.assert_allclose(b.evaluate(u, u[::-1]), s * a.evaluate(u, u[::-1]), rtol=1e-13, atol=1e-10)


def test_the_quadrature_volume_scales_by_s_cubed():
    quad = {"type": "raycast", "grid": [10, 10], "points_per_interval": 2}
    v1 = smem.build({"geometry": {"type": "sphere", "radius": 0.5}, "quadrature": quad}).quadrature_volumes.sum()
    v2 = smem.build({"geometry": {"type": "sphere", "radius": 0.5, "scale": 1000.0},
                     "quadrature": quad}).quadrature_volumes.sum()
    assert v1 == pytest.approx(4.0 / 3.0 * math.pi * 0.125, rel=0.02)
    assert v2 == pytest.approx(1e9 * v1, rel=1e-9)  # the same rays and points, every length x 1000


def test_a_rotation_preserves_the_volume_and_moves_points_as_a_rotation_does():
    lo, hi = (0.0, 0.0, 0.0), (2.0, 1.0, 0.5)
    plain = BoxSource.from_config({"lower": list(lo), "upper": list(hi)}).load()
    turned = BoxSource.from_config({"lower": list(lo), "upper": list(hi),
                                    "transform": {"rotate_deg": 37.0, "axis": [1, 2, 2]}}).load()
    assert surface_volume(plain) == pytest.approx(1.0, rel=1e-12)
    assert surface_volume(turned) == pytest.approx(1.0, rel=1e-12)
    # a quarter turn about z followed by a translation: (x, y, z) -> (-y + 5, x, z)
    quarter = BoxSource.from_config({"lower": list(lo), "upper": list(hi),
                                     "transform": {"rotate_deg": 90, "translate": [5, 0, 0]}}).load()
    np.testing.assert_allclose(quarter.bounding_box(), [[4, 0, 0], [5, 2, 0.5]], atol=1e-15)
    # the same map as a 4 x 4 matrix
    matrix = BoxSource.from_config({"lower": list(lo), "upper": list(hi), "transform": {
        "matrix": [[0, -1, 0, 5], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}).load()
    np.testing.assert_allclose(matrix.control_points(), quarter.control_points(), atol=1e-15)


def test_a_third_party_source_is_placed_too():
    from smem_example_plugin.ellipsoid import EllipsoidSource

    m = EllipsoidSource.from_config({"a": 1.0, "b": 2.0, "c": 3.0, "scale": 2.0,
                                     "transform": {"translate": [10, 0, 0]}}).load()
    np.testing.assert_allclose(m.bounding_box(), [[8, -4, -6], [12, 4, 6]], atol=1e-14)


@pytest.mark.parametrize("transform, words", [
    ({"matrix": [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]}, ["transform.matrix", "det > 0", "mirror"]),
    ({"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "rotate_deg": 10}, ["not both"]),
    ({"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]]}, ["last row", "[0, 0, 0, 1]"]),
    ({"matrix": [[1, 0, 0], [0, 1, 0, 0], [0, 0, 1]]}, ["3 x 3 or 4 x 4"]),
    ({"rotate_deg": 10, "axis": [0, 0, 0]}, ["transform.axis", "non-zero"]),
    ({"axis": [0, 0, 1]}, ["needs rotate_deg"]),
])
def test_bad_transforms_are_refused_naming_the_key(transform, words):
    with pytest.raises(SmemError) as e:
        BoxSource.from_config({"transform": transform})
    for w in words:
        assert w in str(e.value)


def test_a_misspelled_transform_key_is_a_scene_error(tmp_path, capsys):
    path = scene_file(tmp_path, {"type": "sphere", "transform": {"rotate": 90}})
    with pytest.raises(SceneError, match="rotate_deg"):
        load_scene(path)
    assert main(["validate", path]) == 2
    assert "$.geometry.transform" in capsys.readouterr().err


# --------------------------------------------------------------------------- writers


def test_readers_and_writers_keep_the_unit(tmp_path):
    model = Model(sphere(radius=2.0).parts, length_unit="cm")
    write_3dm(model, tmp_path / "a.3dm")
    assert rhino3dm.File3dm.Read(str(tmp_path / "a.3dm")).Settings.ModelUnitSystem == rhino3dm.UnitSystem.Centimeters
    assert read_3dm(tmp_path / "a.3dm").length_unit == "cm"
    write_json(model, tmp_path / "a.json")
    assert json.loads((tmp_path / "a.json").read_text())["length_unit"] == "cm"
    assert read_json(tmp_path / "a.json").length_unit == "cm"
    write_iges(model, tmp_path / "a.igs")
    params = global_parameters(tmp_path / "a.igs")
    assert params[13] == "10" and params[14] == "CM"
    assert read_iges(tmp_path / "a.igs").length_unit == "cm"
    # a model without a unit: the .3dm says none (not millimetres), the JSON has no key
    write_3dm(sphere(), tmp_path / "b.3dm")
    assert rhino3dm.File3dm.Read(str(tmp_path / "b.3dm")).Settings.ModelUnitSystem == \
        getattr(rhino3dm.UnitSystem, "None")
    write_json(sphere(), tmp_path / "b.json")
    assert "length_unit" not in json.loads((tmp_path / "b.json").read_text())


def test_a_bad_json_unit_names_the_file(tmp_path):
    (tmp_path / "m.json").write_text(json.dumps({"format": "smem-model", "version": 1, "length_unit": "furlong",
                                                 "parts": []}))
    with pytest.raises(SmemError, match=r"m\.json.*length_unit.*furlong"):
        read_json(tmp_path / "m.json")


def test_frames_written_from_a_scene_in_metres_are_labelled_metres(tmp_path):
    """What a run does: the scene's model opens the scene's writers; frames are labelled with its unit."""
    scene = load_scene({"geometry": {"type": "sphere", "radius": 0.5}, "length_unit": "m",
                        "output": [{"type": "rhino3dm"}, {"type": "smem_json"}, {"type": "vtu"}]})
    model = scene.stage("geometry").load()
    run = RunFolder(tmp_path / "run")
    run.begin("hash")
    writers = scene.stages("output")
    for w in writers:
        w.open(run, model, 3)
    q = model.control_points() + [0.0, 0.0, 0.1]
    for w in writers:
        w.write_frame(0, 0.0, q)
    f = rhino3dm.File3dm.Read(str(tmp_path / "run" / "frames" / "rhino3dm" / "frame_000000.3dm"))
    assert f.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Meters
    doc = json.loads((tmp_path / "run" / "frames" / "smem_json" / "frame_000000.json").read_text())
    assert doc["length_unit"] == "m"
    vtu = tmp_path / "run" / "frames" / "vtu" / "frame_000000.vtu"
    (field,) = ET.parse(vtu).getroot().findall("UnstructuredGrid/FieldData/DataArray")
    assert field.get("Name") == "metres_per_unit" and float(field.text) == 1.0
    back = meshio.read(vtu)  # still a VTU that meshio (and so smem's mesh reader) reads
    assert back.field_data["metres_per_unit"].tolist() == [1.0]
    np.testing.assert_allclose(back.points[:, 2].max(), 0.6, rtol=1e-12)


def test_vtu_frames_of_a_millimetre_scene_say_a_thousandth_of_a_metre(tmp_path):
    scene = load_scene({"geometry": {"type": "box"}, "length_unit": "mm", "output": [{"type": "vtu"}]})
    model = scene.stage("geometry").load()
    run = RunFolder(tmp_path / "run")
    run.begin("hash")
    (w,) = scene.stages("output")
    w.open(run, model, 2)
    w.write_frame(0, 0.0, model.control_points())
    back = meshio.read(tmp_path / "run" / "frames" / "vtu" / "frame_000000.vtu")
    assert back.field_data["metres_per_unit"].tolist() == [0.001]


def small_run_scene(**over) -> dict:
    data = {
        "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "degree": 2},
        "length_unit": "m",
        "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
        "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}],
        "integrator": {"type": "linearly_implicit_euler", "dt": 0.01, "solver": "direct"},
        "steps": 2, "steps_per_frame": 2, "output": [{"type": "rhino3dm"}],
    }
    data.update(over)
    return data


def test_a_run_in_metres_writes_3dm_frames_in_metres_and_the_same_run_in_mm_moves_1000_x_the_numbers(
        tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path / "cache"))
    smem.run(small_run_scene(), tmp_path / "m", progress=False)
    f = rhino3dm.File3dm.Read(str(tmp_path / "m" / "frames" / "rhino3dm" / "frame_000001.3dm"))
    assert f.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Meters
    # the same box given in metres and scaled to millimetres, in a millimetre scene: the same physics
    mm = small_run_scene(length_unit="mm", boundary_conditions=[
        {"type": "pin", "region": {"box": [[-1e-6, -1000, -1000], [1e-6, 1000, 1000]]}}])
    mm["geometry"] = {**mm["geometry"], "scale": 1000.0}
    smem.run(mm, tmp_path / "mm", progress=False)
    g = rhino3dm.File3dm.Read(str(tmp_path / "mm" / "frames" / "rhino3dm" / "frame_000001.3dm"))
    assert g.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Millimeters
    a = read_3dm(tmp_path / "m" / "frames" / "rhino3dm" / "frame_000001.3dm").control_points()
    b = read_3dm(tmp_path / "mm" / "frames" / "rhino3dm" / "frame_000001.3dm").control_points()
    rest = box((0, 0, 0), (0.2, 0.1, 0.1), degree=2).control_points()
    assert np.abs(a - rest).max() > 1e-6  # it moved under gravity
    np.testing.assert_allclose(b, 1000.0 * a, rtol=1e-6, atol=1e-9)
