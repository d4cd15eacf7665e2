"""Non-finite numbers (NaN, Infinity, -Infinity, as Python's json reads them) are refused everywhere in a
scene, with the file and the JSON path; the cache key never hashes NaN like null."""
import json
import math

import pytest

from smem_core.errors import SceneError
from smem_core.output import hash_scene
from smem_core.scene import load_scene


def scene(**over):
    data = {
        "geometry": {"type": "box", "lower": [0, 0, 0], "upper": [0.2, 0.1, 0.1], "degree": 2},
        "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 6},
        "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poissons_ratio": 0.3, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-9, -1, -1], [1e-9, 1, 1]]}}],
        "integrator": {"type": "linearly_implicit_euler", "dt": 0.01},
        "coupling": {"kappa": 1.0},
        "steps": 2,
    }
    data.update(over)
    return data


# (a JSON text fragment replacing a value, the JSON path it sits at)
CASES = [
    ("materials", 0, "youngs_modulus"),
    ("materials", 0, "poissons_ratio"),
    ("materials", 0, "density"),
    ("integrator", "dt"),
    ("coupling", "kappa"),
    ("loads", 0, "acceleration", 1),
    ("geometry", "upper", 0),
    ("boundary_conditions", 0, "region", "box", 1, 2),
]


def _put(data, path, value):
    cur = data
    for key in path[:-1]:
        cur = cur[key]
    cur[path[-1]] = value


def _jpath(path):
    return "$" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
@pytest.mark.parametrize("path", CASES, ids=lambda p: _jpath(p))
def test_a_non_finite_number_in_a_scene_file_is_refused_with_file_and_path(tmp_path, token, path):
    data = scene()
    _put(data, path, "__X__")
    text = json.dumps(data).replace('"__X__"', token)
    assert token in text and math.isnan(json.loads('{"a": NaN}')["a"])  # Python's json reads these tokens
    f = tmp_path / "s.json"
    f.write_text(text)
    with pytest.raises(SceneError) as err:
        load_scene(f)
    msg = str(err.value)
    assert str(f) in msg and f"{_jpath(path)}: {token} is not allowed" in msg and "must be finite" in msg, msg


def test_non_finite_in_a_dict_scene_is_refused_too():
    data = scene()
    data["integrator"]["dt"] = float("nan")
    with pytest.raises(SceneError, match=r"\$\.integrator\.dt: NaN is not allowed.*must be finite"):
        load_scene(data)


def test_a_nan_does_not_hash_like_null():
    assert hash_scene({"a": float("nan")}) != hash_scene({"a": None})
    assert hash_scene({"a": float("inf")}) != hash_scene({"a": float("-inf")})
    assert hash_scene({"a": float("inf")}) != hash_scene({"a": None})
