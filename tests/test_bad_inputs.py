"""A corpus of bad scenes through the command line (`smem validate` and `smem run`): every one ends with exit
status 2 and a message naming the scene file and the JSON path, never a traceback, a hang or a run folder."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from smem_core.cli import main


def base():
    return {
        "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "degree": 2},
        "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 4},
        "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}],
        "integrator": {"type": "linearly_implicit_euler", "dt": 0.01},
        "steps": 2,
    }


def _set(data, path, value):
    cur = data
    for key in path[:-1]:
        cur = cur[key]
    cur[path[-1]] = value


def _jpath(path):
    return "$" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)


#: (id, where, JSON text of the bad value); the value is put at ``where`` in the base scene
VALUES = [
    ("E NaN", ("materials", 0, "youngs_modulus"), "NaN"),
    ("nu Infinity", ("materials", 0, "poissons_ratio"), "Infinity"),
    ("density -Infinity", ("materials", 0, "density"), "-Infinity"),
    ("dt NaN", ("integrator", "dt"), "NaN"),
    ("dt Infinity", ("integrator", "dt"), "Infinity"),
    ("dt overflow", ("integrator", "dt"), "1e400"),
    ("gravity NaN", ("loads", 0, "acceleration", 1), "NaN"),
    ("box corner Infinity", ("geometry", "upper", 2), "Infinity"),
    ("pin box NaN", ("boundary_conditions", 0, "region", "box", 0, 0), "NaN"),
    ("grid NaN", ("quadrature", "grid", 0), "NaN"),
    ("coupling kappa NaN", ("coupling",), '{"kappa": NaN}'),
    ("kinematics order 3", ("kinematics",), '{"order": 3}'),
    ("monitor energy NaN", ("monitor",), '{"energy_factor": NaN}'),
    ("monitor stretch below 1", ("monitor",), '{"max_stretch": 0.5}'),
    ("monitor unknown key", ("monitor",), '{"limit": 3}'),
    ("steps a string", ("steps",), '"ten"'),
    ("steps negative", ("steps",), "-1"),
    ("steps_per_frame 0", ("steps_per_frame",), "0"),
    ("steps 1e12", ("steps",), "1000000000000"),
    ("unknown top key", ("stepz",), "3"),
    ("unknown material", ("materials", 0, "type"), '"jelly"'),
    ("rotation angle NaN", ("boundary_conditions", 0),
     '{"type": "prescribed_rotation", "region": {"box": [[-1, -1, -1], [1e-9, 1, 1]]}, "total_angle": NaN}'),
    ("rotation rate Infinity", ("boundary_conditions", 0),
     '{"type": "prescribed_rotation", "region": {"box": [[-1, -1, -1], [1e-9, 1, 1]]}, "angular_velocity": Infinity}'),
]


def _expected_path(where):
    # a whole object replaced: the problem is inside it
    return _jpath(where)


def _write(tmp_path, where, text) -> Path:
    data = base()
    _set(data, where, "__BAD__")
    f = tmp_path / "bad scene.json"
    f.write_text(json.dumps(data).replace('"__BAD__"', text))
    return f


@pytest.mark.parametrize("case", VALUES, ids=[c[0] for c in VALUES])
def test_a_bad_value_is_a_clear_error_of_validate_and_run(tmp_path, capsys, case):
    _name, where, text = case
    f = _write(tmp_path, where, text)
    for argv in (["validate", str(f)], ["run", str(f), "--out", str(tmp_path / "out"), "--no-progress"]):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2, (argv[0], err)
        assert "Traceback" not in err and f"{f}: {_expected_path(where)}" in err, (argv[0], err)
    assert not (tmp_path / "out").exists()  # refused before a run folder was made


def test_a_malformed_or_missing_scene_file_is_named(tmp_path, capsys):
    f = tmp_path / "broken.json"
    f.write_text('{"steps": 2,, }')
    assert main(["validate", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"{f}: malformed JSON at line 1, column 13" in err
    assert main(["validate", str(tmp_path / "absent.json")]) == 2
    assert f"{tmp_path / 'absent.json'}: scene file not found" in capsys.readouterr().err
    assert main(["validate", str(tmp_path)]) == 2
    assert f"{tmp_path}: is a directory, not a scene file" in capsys.readouterr().err
    f.write_text("[1, 2]")
    assert main(["validate", str(f)]) == 2
    assert f"{f}: $: a scene is a JSON object" in capsys.readouterr().err


def test_a_geometry_path_that_is_a_directory_is_refused(tmp_path, capsys):
    data = base()
    data["geometry"] = {"type": "smem_json", "path": str(tmp_path)}
    f = tmp_path / "s.json"
    f.write_text(json.dumps(data))
    for argv in (["validate", str(f)], ["run", str(f), "--out", str(tmp_path / "out")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"{f}: $.geometry.path: {tmp_path} is a directory, not a model file" in err
    assert main(["info", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_a_geometry_path_or_scene_naming_a_fifo_or_a_device_does_not_hang(tmp_path, kind):
    if kind == "fifo":
        target = tmp_path / "model.json"
        os.mkfifo(target)
    else:
        target = Path("/dev/zero")
    data = base()
    data["geometry"] = {"type": "smem_json", "path": str(target)}
    f = tmp_path / "s.json"
    f.write_text(json.dumps(data))
    # in a subprocess with a timeout: a blocking read would hang the test session itself
    script = ("import sys; from smem_core.cli import main; "
              "codes = [main(['validate', sys.argv[1]]), main(['validate', sys.argv[2]]), main(['info', sys.argv[2]])]; "
              "print(codes)")
    proc = subprocess.run([sys.executable, "-c", script, str(f), str(target)], capture_output=True, text=True,
                          timeout=30)
    assert proc.stdout.strip() == "[2, 2, 2]", proc.stderr
    assert f"{f}: $.geometry.path: {target} is a" in proc.stderr and "not a model file" in proc.stderr
    assert f"{target}: is a {'FIFO' if kind == 'fifo' else 'device'}" in proc.stderr
    assert "Traceback" not in proc.stderr
