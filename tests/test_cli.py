"""The smem command line: exit codes, messages without tracebacks, JSON output."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from smem_core.cli import main

ROOT = Path(__file__).resolve().parents[1]


def run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_info_json_on_a_model_file(capsys):
    code, out, _ = run(["info", str(ROOT / "scenes" / "models" / "teapot.json"), "--json"], capsys)
    assert code == 0
    info = json.loads(out)
    # the Utah teapot data: 32 bicubic patches of 4 x 4 control points
    assert info["parts"] == 32 and info["control_points"] == 32 * 16 and info["dofs"] == 3 * 32 * 16
    assert info["degrees"] == {"3x3": 32}
    assert {"parts", "control_points", "dofs", "bounding_box", "warnings"} <= set(info)


def test_info_on_a_scene_without_preprocessing(capsys):
    code, out, _ = run(["info", str(ROOT / "scenes" / "teapot.json"), "--no-preprocess"], capsys)
    assert code == 0 and "control points" in out and "512" in out and "points, volume" not in out


def test_info_on_a_scene_reports_the_kinematics(tmp_path, capsys):
    scene = tmp_path / "sphere.json"
    scene.write_text(json.dumps({"geometry": {"type": "sphere", "radius": 0.5},
                                 "quadrature": {"type": "raycast", "grid": [12, 12], "points_per_interval": 2}}))
    code, out, _ = run(["info", str(scene), "--json"], capsys)
    kin = json.loads(out)["kinematics"]
    assert code == 0
    # the ray-cast volume of the exact sphere: 4/3 pi r^3 (a 12 x 12 grid is within 1 %)
    assert kin["volume"] == pytest.approx(4 / 3 * 3.141592653589793 * 0.125, rel=1e-2)
    assert kin["quadrature_points"] > 0 and 0 < kin["weight_sparsity"] <= 1 and kin["fallback_points"] == 0
    assert {"quadrature", "weights", "origins", "fit"} <= set(kin["seconds"])


def test_bad_input_exits_2_without_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"geometry": {"type": "sphere", "radius": -1}}))
    code, out, err = run(["validate", str(bad)], capsys)
    assert code == 2 and "bad.json" in err and "$.geometry.radius" in err and "Traceback" not in err
    code, _, err = run(["info", str(tmp_path / "missing.igs")], capsys)
    assert code == 2 and "missing.igs" in err


def test_debug_flag_shows_the_traceback(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    proc = subprocess.run([sys.executable, "-m", "smem_core.cli", "--debug", "validate", str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "Traceback" in proc.stderr and "SceneError" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "smem_core.cli", "validate", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "line 1" in proc.stderr


def test_validate_reports_stages_not_available_yet(tmp_path, capsys, monkeypatch):
    from smem_core.plugin_host import get_registry

    monkeypatch.setattr(get_registry().get("material", "neohookean"), "available", False)
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps({"geometry": {"type": "sphere"}, "materials": [{"type": "neohookean", "youngs_modulus": 1e6}]}))
    code, _, err = run(["validate", str(scene)], capsys)
    assert code == 2 and "$.materials[0]" in err and "not available yet" in err


def test_validate_accepts_a_good_scene(tmp_path, capsys):
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps({"geometry": {"type": "sphere", "radius": 0.5}}))
    code, out, _ = run(["validate", str(scene)], capsys)
    assert code == 0 and "valid" in out


def test_plugins_lists_builtin_and_third_party(capsys):
    code, out, _ = run(["plugins", "--json"], capsys)
    infos = {i["name"]: i for i in json.loads(out)}
    assert code == 0
    assert "geometry:sphere" in infos["smem_plugins.geometry"]["stages"]
    assert infos["example"]["stages"] == ["geometry:ellipsoid", "material:mooney_rivlin", "term:spring_to_point"]


def test_schema_prints_json_schema(capsys):
    code, out, _ = run(["schema"], capsys)
    schema = json.loads(out)
    assert code == 0 and "geometry" in schema["properties"] and "geometry.sphere" in schema["$defs"]


@pytest.mark.parametrize("scene", sorted((ROOT / "scenes").glob("*.json")), ids=lambda p: p.name)
def test_every_scene_validates(scene, capsys):
    code, _, err = run(["validate", str(scene)], capsys)
    assert code == 0, err


def test_info_prints_the_chosen_cutoff_the_widened_parts_and_the_quadrature_axis(tmp_path, capsys):
    # the box whose face x = 1 has a thin strip out of the model-wide cutoff's reach (tests/test_weights.py)
    from smem import write_model
    from test_weights import STRIP_QUAD, _box_with_a_strip

    write_model(_box_with_a_strip(), tmp_path / "strip.json")
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"geometry": {"type": "smem_json", "path": "strip.json"}, "quadrature": STRIP_QUAD,
                                 "kinematics": {"order": 1, "origins": {"type": "single"},
                                                "weights": {"type": "raycast_linear", "cutoff_scale": 0.055}}}))
    code, out, _ = run(["info", str(scene), "--json"], capsys)
    assert code == 0
    kin = json.loads(out)["kinematics"]
    wc, qc = kin["weights_choice"], kin["quadrature_choice"]
    assert wc["cutoff"] == pytest.approx(0.055 * 2 ** 0.5) and wc["cutoff_source"] == "cutoff_scale"
    assert [w["label"] for w in wc["widened_parts"]] == ["part 6 ('xmax_strip')"]
    # a cube: every extent is 1, the longest-extent rule takes the first axis
    assert qc["type"] == "raycast" and qc["axis"] == "x" and qc["grid"] == [8, 8]
    assert qc["points"] == kin["quadrature_points"] == 8 * 8 * 4
    code, out, _ = run(["info", str(scene)], capsys)
    assert code == 0
    assert "weight cutoff          0.0777817 m (cutoff_scale x median part diagonal)" in out
    assert "wider cutoff           1 of the parts" in out
    assert "part 6 ('xmax_strip')          0.130569" in out
    assert "rays along x" in out and "grid 8x8, 256 points" in out


def test_validate_refuses_a_scene_whose_generator_asks_for_too_much(tmp_path, capsys):
    from smem_core.cli import main

    path = tmp_path / "big.json"
    path.write_text('{"geometry": {"type": "slab_beam", "slabs": 10000000}}')
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "$.geometry.slabs" in err and "4e+07 parts" in err and "Traceback" not in err
