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


# ---------------------------------------------------------------- preflight: sizes that drive memory or time
#: (id, where, JSON text, JSON path named, what is counted); each of these ended in MemoryError or hours of
#: work before preflight (a 1e5 x 1e5 grid, 1e7 points per interval, 1e7 slabs, ...)
SIZES = [
    ("ray grid 1e5 x 1e5", ("quadrature", "grid"), "[100000, 100000]", "$.quadrature.grid", "1e+10 rays"),
    ("1e7 points per interval", ("quadrature", "points_per_interval"), "10000000",
     "$.quadrature.points_per_interval", "quadrature points"),
    ("aligned transverse points", ("quadrature",), '{"type": "raycast_aligned", "transverse_points": 1000}',
     "$.quadrature.grid", "6.4e+07 rays"),
    ("voxel grid 1000^3", ("quadrature",), '{"type": "voxel", "grid": [1000, 1000, 1000]}', "$.quadrature.grid",
     "1e+09 quadrature points"),
    ("1e7 slabs", ("geometry",), '{"type": "slab_beam", "slabs": 10000000}', "$.geometry.slabs", "4e+07 parts"),
    ("box divisions 1e4", ("geometry", "divisions"), "10000", "$.geometry.divisions", "6e+08 parts"),
    ("refine 256 x 256", ("geometry", "refine"), '{"u": 256, "v": 256}', "$.geometry.refine", "393,216 parts"),
    ("refine length 1e-5", ("geometry", "refine"), '{"length": 1e-5}', "$.geometry.refine", "1e+09 parts"),
    ("tessellation of a refined sphere", ("tessellation",), '{"resolution": 256}', "$.tessellation.resolution",
     "triangles"),
]


@pytest.fixture()
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SMEM_CACHE_DIR", str(tmp_path / "cache"))


@pytest.mark.parametrize("case", SIZES, ids=[c[0] for c in SIZES])
def test_a_size_too_large_is_refused_before_anything_is_built(tmp_path, capsys, own_cache, case):
    import time

    _name, where, text, path, counted = case
    data = base()
    if path == "$.tessellation.resolution":  # 16 x 16 refined sphere parts, 256 cells a span: 3.4e7 triangles
        data["geometry"] = {"type": "sphere", "radius": 0.1, "refine": {"u": 16, "v": 16}}
    _set(data, where, "__BAD__")
    f = tmp_path / "big scene.json"
    f.write_text(json.dumps(data).replace('"__BAD__"', text))
    for argv in (["run", str(f), "--out", str(tmp_path / "out"), "--no-progress"], ["info", str(f)]):
        t0 = time.perf_counter()
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2, (argv[0], err)
        assert time.perf_counter() - t0 < 20, argv[0]
        assert f"{f}: {path}: this asks for" in err and counted in err, (argv[0], err)
        assert "or pass --force" in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()


def test_force_runs_what_preflight_refuses(tmp_path, capsys, own_cache, monkeypatch):
    from smem_core import preflight

    monkeypatch.setitem(preflight.LIMITS, "rays", 10)  # the base scene's 4 x 4 grid: 16 rays
    f = tmp_path / "s.json"
    f.write_text(json.dumps(base()))
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "$.quadrature.grid: this asks for 16 rays" in capsys.readouterr().err
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--no-progress", "--force"]) == 0
    assert (tmp_path / "out" / "summary.json").exists()


def test_preprocessing_that_needs_more_memory_than_is_available_is_refused(tmp_path, capsys, own_cache,
                                                                           monkeypatch):
    from smem_core import preflight

    monkeypatch.setattr(preflight, "available_memory", lambda: 10 ** 6)  # 1 MB free
    data = base()
    data["quadrature"]["grid"] = [40, 40]  # 6,400 points: about 38 MB by the per-point cost
    f = tmp_path / "s.json"
    f.write_text(json.dumps(data))
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{f}: $.quadrature.points_per_interval: preprocessing would need about" in err, err
    assert "more than the 1 MB this machine has available" in err and "or pass --force" in err, err
    assert not (tmp_path / "out").exists()


def test_available_memory_is_read_from_the_machine():
    from smem_core import preflight

    have = preflight.available_memory()
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    assert have is not None and 0 < have <= total


# ---------------------------------------------------------------- stage errors name the scene file
#: (id, where, JSON text, message after the file name)
STAGE_ERRORS = [
    ("pin selecting nothing", ("boundary_conditions", 0, "region"), '{"box": [[5, 5, 5], [6, 6, 6]]}',
     "$.boundary_conditions[0].region: selects no control point"),
    ("material on an unknown part", ("materials", 0, "parts"), '["nope"]',
     "$.materials[0].parts[0]: no part named 'nope'"),
    ("point force without region or point", ("loads", 0), '{"type": "point_force", "force": [1, 0, 0]}',
     "$.loads[0]: give exactly one of region"),
    ("box with upper not above lower", ("geometry", "upper"), "[0, 0.1, 0.1]",
     "$.geometry: box generator: upper must exceed lower in every coordinate"),
    ("torus with minor above major", ("geometry",), '{"type": "torus", "major": 1, "minor": 2}',
     "$.geometry: torus generator: minor radius must be < major radius"),
    ("tube with inner above outer", ("geometry",), '{"type": "tube", "inner": 2, "outer": 1}',
     "$.geometry: tube generator: inner radius must be < outer radius"),
]


@pytest.mark.parametrize("case", STAGE_ERRORS, ids=[c[0] for c in STAGE_ERRORS])
def test_a_stage_error_names_the_scene_file_and_the_json_path(tmp_path, capsys, own_cache, case):
    _name, where, text, message = case
    f = _write(tmp_path, where, text)
    assert main(["run", str(f), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"smem: error: {f}: {message}" in err and "part box" not in err and "Traceback" not in err, err
