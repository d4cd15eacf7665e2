"""Sweeps of scene parameters (smem_core.bench.sweep), as the benchmark and the stress suites use them."""
import pytest

from smem_core.bench.sweep import (SweepError, apply_point, expand, format_value, get_path, label, path_name,
                                   point_text, set_path)
from smem_core.errors import SmemError


# ---------------------------------------------------------------------- expanding
def test_cartesian_sweep_varies_the_last_path_fastest():
    pts = expand({"cartesian": {"a": [1, 2], "b.c": ["x", "y", "z"]}})
    assert len(pts) == 6
    assert pts[0] == {"a": 1, "b.c": "x"}
    assert pts[1] == {"a": 1, "b.c": "y"}
    assert pts[3] == {"a": 2, "b.c": "x"}


def test_zip_sweep_pairs_values_and_needs_equal_lengths():
    assert expand({"zip": {"g": [[8, 8], [16, 16]], "n": [2, 4]}}) == [{"g": [8, 8], "n": 2}, {"g": [16, 16], "n": 4}]
    with pytest.raises(SweepError, match=r"\$\.sweep\.zip: the value lists must have equal lengths"):
        expand({"zip": {"g": [1, 2, 3], "n": [2, 4]}})


def test_product_and_chain_combine_sweeps():
    tree = {"chain": [
        {"product": [{"zip": {"a": [1, 2], "b": [3, 4]}}, {"cartesian": {"c": [5, 6, 7]}}]},
        {"cartesian": {"a": [0]}},
    ]}
    pts = expand(tree)
    assert len(pts) == 2 * 3 + 1
    assert pts[0] == {"a": 1, "b": 3, "c": 5}
    assert pts[5] == {"a": 2, "b": 4, "c": 7}
    assert pts[-1] == {"a": 0}


def test_a_chain_inside_a_product_may_set_different_paths_per_branch():
    tree = {"product": [
        {"cartesian": {"integrator": [{"type": "a"}, {"type": "b"}]}},
        {"chain": [{"zip": {"x": [1, 2], "y": [3, 4]}}, {"cartesian": {"x": [0]}}]},
    ]}
    pts = expand(tree)
    assert pts == [{"integrator": {"type": t}, **rest} for t in "ab"
                   for rest in ({"x": 1, "y": 3}, {"x": 2, "y": 4}, {"x": 0})]
    assert expand(None) == [{}]


def test_product_sub_sweeps_that_set_one_path_are_refused_naming_both_and_the_path():
    with pytest.raises(SweepError) as info:
        expand({"product": [{"cartesian": {"a": [1], "b": [2]}}, {"zip": {"c": [3], "a": [4]}}]})
    assert str(info.value).startswith("$.sweep.product[0].cartesian and $.sweep.product[1].zip both set 'a'")
    assert isinstance(info.value, SmemError)
    # nested: the entries are named by their full JSON path (here under a stress suite's group)
    tree = {"chain": [{"cartesian": {"x": [0]}},
                      {"product": [{"chain": [{"cartesian": {"y": [1]}}, {"cartesian": {"x": [1]}}]},
                                   {"cartesian": {"x": [2]}}]}]}
    with pytest.raises(SweepError) as info:
        expand(tree, "$.groups[2].sweep")
    assert str(info.value).startswith("$.groups[2].sweep.chain[1].product[0].chain[1].cartesian and "
                                      "$.groups[2].sweep.chain[1].product[1].cartesian both set 'x'")


def test_a_whole_object_and_a_path_below_it_do_not_clash():
    pts = expand({"product": [{"cartesian": {"integrator": [{"type": "newton_euler"}]}},
                              {"cartesian": {"integrator.dt": [0.1, 0.2]}}]})
    assert pts == [{"integrator": {"type": "newton_euler"}, "integrator.dt": dt} for dt in (0.1, 0.2)]


@pytest.mark.parametrize("tree, where", [
    ({"cartesian": {"a": [1]}, "zip": {"b": [2]}}, r"\$\.sweep: a sweep is an object with one key"),
    ({"grid": {"a": [1]}}, r"\$\.sweep: a sweep is an object with one key"),
    ({"cartesian": {"a": []}}, r"\$\.sweep\.cartesian\.a: a non-empty list"),
    ({"cartesian": {"a": 3}}, r"\$\.sweep\.cartesian\.a: a non-empty list"),
    ({"product": []}, r"\$\.sweep\.product: a non-empty list of sweeps"),
    ({"chain": [{"cartesian": {"a": [1]}}, [1, 2]]}, r"\$\.sweep\.chain\[1\]: a sweep is an object"),
])
def test_malformed_sweeps_are_refused_with_their_json_path(tree, where):
    with pytest.raises(SweepError, match=where):
        expand(tree)


# ---------------------------------------------------------------------- paths
def test_points_set_dotted_scene_paths():
    scene = {"quadrature": {"type": "raycast", "grid": [8, 8]},
             "materials": [{"type": "linear", "youngs_modulus": 1.0}]}
    out = apply_point(scene, {"quadrature.grid": [16, 16], "materials.0.youngs_modulus": 5.0,
                              "kinematics.weights": {"type": "raycast_qp"}, "integrator.dt": 0.01})
    assert out["quadrature"] == {"type": "raycast", "grid": [16, 16]}
    assert out["materials"][0]["youngs_modulus"] == 5.0
    assert out["kinematics"]["weights"] == {"type": "raycast_qp"}
    assert get_path(out, "integrator.dt") == 0.01
    assert scene["quadrature"]["grid"] == [8, 8]  # the base scene is not changed


def test_a_whole_object_is_set_before_the_paths_below_it_wherever_the_point_lists_them():
    scene = {"integrator": {"type": "linearly_implicit_euler", "dt": 1e-4}, "steps": 4}
    out = apply_point(scene, {"integrator.dt": 0.5, "steps": 8, "integrator": {"type": "newton_euler"}})
    assert out == {"integrator": {"type": "newton_euler", "dt": 0.5}, "steps": 8}


@pytest.mark.parametrize("path, message", [
    ("materials.3.density", r"index 3 is out of range \(the list 'materials' has 1 entries\)"),
    ("materials.-2.density", r"index -2 is out of range"),
    ("materials.first.density", r"'first' indexes a list; use an integer"),
    ("steps.value", r"'steps' is int 4, not an object or a list"),
    ("integrator..dt", r"none of them empty"),
    ("", r"none of them empty"),
])
def test_a_path_that_cannot_be_set_is_refused_naming_it(path, message):
    scene = {"materials": [{"type": "linear"}], "steps": 4}
    with pytest.raises(SweepError, match=message) as info:
        set_path(scene, path, 1.0)
    assert repr(path) in str(info.value)


def test_a_negative_index_counts_from_the_end():
    scene = {"materials": [{"density": 1.0}, {"density": 2.0}]}
    set_path(scene, "materials.-1.density", 5.0)
    assert scene == {"materials": [{"density": 1.0}, {"density": 5.0}]}


# ---------------------------------------------------------------------- labels
def test_labels_name_paths_briefly_and_format_values():
    assert label({"quadrature.grid": [16, 16], "kinematics.weights": {"type": "raycast_qp", "batch": 1}}) == \
        "grid=16x16 weights=raycast_qp(batch=1)"
    assert label({}) == "base"
    assert [path_name(p) for p in ("materials.0.youngs_modulus", "materials.0.poisson_ratio", "materials.0.type",
                                   "integrator.type", "integrator.dt", "kinematics.weights.type")] == \
        ["E", "nu", "material", "integrator", "dt", "weights"]
    assert [format_value(v) for v in (1e-4, 1e6, 0.25, 1.0 / 24)] == ["0.0001", "1e+06", "0.25", "0.0416667"]
    assert [format_value(v, compact=True) for v in (1e-4, 1e5, 1e11, 0.25, 1.0 / 24, 0.0)] == \
        ["1e-4", "1e5", "1e11", "0.25", "0.04167", "0"]
    assert format_value([0.0, -1e5], compact=True) == "[0,-1e5]"
    assert format_value({"type": "newton_euler", "dt": 0.01}, compact=True) == "newton_euler"
    assert point_text({"integrator.dt": 1e-3, "materials.0.youngs_modulus": 1e5}, compact=True) == "dt=1e-3 E=1e5"
