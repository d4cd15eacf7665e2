"""The stability stress runner: sweeps, and that every run ends with the classification it earns.

Small models only (a block of 6 or 24 flat patches, a beam of 2 slabs); nothing here asserts a time.
"""
import csv
import json
import os

import pytest

from smem_core.bench import stress
from smem_core.bench.stress import (CLASSES, StressSuiteError, apply_point, configurations, load_stress_suite,
                                    run_one, run_specs, run_stress)

THREAD_VARIABLES = ("SMEM_THREADS", "SMEM_BLAS_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

BLOCK = {
    "geometry": {"type": "box", "lower": [-0.1, -0.05, -0.025], "upper": [0.1, 0.05, 0.025], "divisions": 1,
                 "degree": 1},
    "kinematics": {"order": 1, "formulation": "paper"},
    "quadrature": {"type": "raycast", "grid": [3, 3], "points_per_interval": 3},
    "materials": [{"type": "neohookean", "youngs_modulus": 1e6, "poisson_ratio": 0.3, "density": 1000.0}],
    "integrator": {"type": "linearly_implicit_euler", "dt": 1e-4},
    "steps": 4,
}

PINNED_CUBE = {
    "geometry": {"type": "box", "lower": [0.0, 0.0, 0.0], "upper": [0.1, 0.1, 0.1], "divisions": 2, "degree": 1},
    "kinematics": {"order": 1, "formulation": "paper"},
    "quadrature": {"type": "raycast", "grid": [3, 3], "points_per_interval": 3},
    "materials": [{"type": "linear", "youngs_modulus": 1e6, "poisson_ratio": 0.3, "density": 1000.0}],
    "loads": [{"type": "traction", "parts": ["zmax_0_0", "zmax_0_1", "zmax_1_0", "zmax_1_1"],
               "traction": [0.0, 0.0, -1e7]}],
    "boundary_conditions": [{"type": "pin", "region": {"box": [[-1.0, -1.0, -1e-6], [1.0, 1.0, 1e-6]]}}],
    "integrator": {"type": "linearly_implicit_euler", "dt": 0.01},
    "steps": 4,
}

BEAM = {
    "geometry": {"type": "slab_beam", "length": 1.0, "width": 0.1, "height": 0.1, "slabs": 2, "degree": 1},
    "kinematics": {"order": 1, "formulation": "paper"},
    "quadrature": {"type": "raycast", "grid": [3, 3], "points_per_interval": 4},
    "materials": [{"type": "neohookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": 1000.0}],
    "loads": [{"type": "gravity", "acceleration": [0.0, -9.8, 0.0]}],
    "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-6, -1.0, -1.0], [1e-6, 1.0, 1.0]]}}],
    "integrator": {"type": "newton_euler", "dt": 0.01},
    "steps": 2,
}

LIMITS = {**stress.DEFAULT_LIMITS, "max_steps": 12, "min_steps": 3, "duration": 0.01, "timeout_s": 30.0}


@pytest.fixture(scope="module", autouse=True)
def _cache_and_threads(tmp_path_factory):
    """Preprocessing goes to a cache of this module's own; the thread variables run_stress sets are restored."""
    saved = {var: os.environ.get(var) for var in THREAD_VARIABLES + ("SMEM_CACHE_DIR",)}
    os.environ["SMEM_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))
    yield
    for var, value in saved.items():
        if value is None:
            os.environ.pop(var, None)
        else:
            os.environ[var] = value


def spec(scene, point=None, limits=None, group="t"):
    """One run of ``scene`` with the sweep point applied (as configurations() makes them)."""
    sc, run = apply_point(scene, point or {})
    s = {"id": 0, "group": group, "base": "b", "point": point or {}, "scene": sc, "run": run,
         "limits": {**LIMITS, **(limits or {})}}
    s["label"] = stress._label(s)
    return s


# ---------------------------------------------------------------------- sweeps and suites
def test_a_whole_object_is_set_before_the_paths_below_it_and_run_options_are_split_off():
    scene, run = apply_point(BLOCK, {"integrator.dt": 0.5, "integrator": {"type": "newton_euler"},
                                     "materials.0.type": "stvk", "run.max_steps": 7})
    assert scene["integrator"] == {"type": "newton_euler", "dt": 0.5}
    assert scene["materials"][0] == {**BLOCK["materials"][0], "type": "stvk"}
    assert run == {"max_steps": 7}
    assert BLOCK["integrator"]["dt"] == 1e-4  # the base is not changed
    with pytest.raises(StressSuiteError, match="unknown run option"):
        apply_point(BLOCK, {"run.steps_please": 3})
    with pytest.raises(StressSuiteError, match="out of range"):
        apply_point(BLOCK, {"materials.3.type": "linear"})


def test_a_group_whose_product_sub_sweeps_set_one_path_is_refused_naming_both_entries_and_the_path():
    suite = load_stress_suite({"bases": {"block": BLOCK}, "groups": [
        {"name": "ok", "base": "block", "sweep": {"cartesian": {"integrator.dt": [0.1]}}},
        {"name": "clash", "base": "block", "sweep": {"product": [
            {"cartesian": {"integrator": [{"type": "newton_euler"}], "integrator.dt": [0.1]}},
            {"chain": [{"cartesian": {"steps": [2]}}, {"cartesian": {"integrator.dt": [0.2]}}]}]}}]})
    with pytest.raises(StressSuiteError, match=r"^<dict>: \$\.groups\[1\]\.sweep\.product\[0\]\.cartesian and "
                                               r"\$\.groups\[1\]\.sweep\.product\[1\]\.chain\[1\]\.cartesian "
                                               r"both set 'integrator\.dt'"):
        configurations(suite)


def test_a_groups_fixed_paths_join_every_point_and_a_swept_path_replaces_an_equal_one():
    suite = load_stress_suite({"bases": {"block": BLOCK}, "groups": [
        {"name": "g", "base": "block", "set": {"integrator.dt": 0.5, "steps": 3, "run.max_steps": 5},
         "sweep": {"cartesian": {"integrator": [{"type": "newton_euler"}], "steps": [7]}}}]})
    (run,) = configurations(suite)
    assert run["scene"]["integrator"] == {"type": "newton_euler", "dt": 0.5}
    assert run["scene"]["steps"] == 7
    assert run["run"] == {"max_steps": 5}
    assert run["label"] == "g integrator=newton_euler steps=7"
    bad = load_stress_suite({"bases": {"block": BLOCK}, "groups": [
        {"name": "g", "base": "block", "set": {"materials.2.type": "linear"}}]})
    with pytest.raises(StressSuiteError, match=r"\$\.groups\[0\] \(g\).*index 2 is out of range"):
        configurations(bad)


def test_smem_bench_names_a_bad_stress_suite_once_with_the_json_path(tmp_path, capsys):
    from smem_core.cli import main

    path = tmp_path / "clash.json"
    group = {"name": "g", "base": "block",
             "sweep": {"product": [{"cartesian": {"steps": [1]}}, {"cartesian": {"steps": [2]}}]}}
    path.write_text(json.dumps({"name": "s", "bases": {"block": BLOCK}, "groups": [group]}))
    assert main(["bench", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert capsys.readouterr().err == (f"smem: error: {path}: $.groups[0].sweep.product[0].cartesian and "
                                       "$.groups[0].sweep.product[1].cartesian both set 'steps': the sub-sweeps of a "
                                       "product must set different paths (give the alternatives of one path in a "
                                       "chain)\n")


def test_the_default_suite_loads_and_spans_the_required_ranges():
    path = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "suites", "stress.json")
    suite = load_stress_suite(path)
    runs = configurations(suite)
    dts = {r["scene"]["integrator"].get("dt") for r in runs}
    moduli = {r["scene"]["materials"][0]["youngs_modulus"] for r in runs}
    nus = {r["scene"]["materials"][0].get("poisson_ratio") for r in runs}
    assert min(d for d in dts if d) == pytest.approx(1e-4) and max(d for d in dts if d) == pytest.approx(1 / 24)
    assert min(moduli) == 1e3 and max(moduli) == 1e11
    assert min(nus) == 0.0 and max(nus) == 0.495
    assert {r["scene"]["kinematics"]["order"] for r in runs} == {1, 2}
    assert {r["scene"]["integrator"]["type"] for r in runs} == {"linearly_implicit_euler", "newton_euler",
                                                               "quasi_static"}
    assert len({r["scene"]["materials"][0]["type"] for r in runs}) == 5
    assert len({r["group"] for r in runs}) == len(suite["groups"])


# ---------------------------------------------------------------------- classification
def test_a_tiny_model_with_a_tiny_step_is_stable():
    row = run_one(spec(BLOCK, {"run.angular_velocity": [0.0, 0.0, 1.0]}))
    assert row["classification"] == "stable", row["message"]
    assert row["first_bad_step"] is None
    assert row["steps_done"] == row["steps_planned"] == 12  # ceil(duration / dt) = 100, cut to max_steps
    assert row["min_det_F"] > 0.99
    assert abs(row["max_excess_ratio"]) < 0.01
    assert row["max_momentum_drift"] < 1e-3


def test_the_step_count_follows_duration_over_dt_within_the_limits():
    row = run_one(spec(BLOCK, {"integrator.dt": 0.002}, limits={"duration": 0.01, "min_steps": 2, "max_steps": 50}))
    assert row["steps_planned"] == 5
    row = run_one(spec(BLOCK, {"integrator.dt": 1e-4}, limits={"duration": 1.0, "min_steps": 2, "max_steps": 6}))
    assert row["steps_planned"] == 6


def test_a_nan_injected_after_a_step_is_caught_at_that_step():
    row = run_one(spec(BLOCK, {"run.inject_nan_at_step": 2}, limits={"min_steps": 5}))
    assert row["classification"] == "nan"
    assert row["first_bad_step"] == 2
    assert row["steps_done"] == 2
    assert "non-finite" in row["message"]


def test_an_absurd_step_on_a_spinning_stiff_block_is_an_energy_blowup_not_a_crash():
    # linearly implicit Euler extrapolates the rotation linearly: a step of 0.1 rad stretches a
    # stiff block, which gains more energy than the spin had; Newton's backward Euler does not
    absurd = {"integrator.dt": 0.01, "materials.0.youngs_modulus": 1e7, "run.angular_velocity": [0.0, 0.0, 10.0]}
    row = run_one(spec(BLOCK, absurd))
    assert row["classification"] == "energy_blowup", row["message"]
    assert row["first_bad_step"] == 1
    assert "beyond the work supplied" in row["message"]
    newton = run_one(spec(BLOCK, {**absurd, "integrator": {"type": "newton_euler", "dt": 0.01}}))
    assert newton["classification"] == "stable", newton["message"]


def test_a_crushing_load_on_a_linear_block_is_classified_inverted():
    row = run_one(spec(PINNED_CUBE))
    assert row["classification"] == "inverted"
    assert row["first_bad_step"] == 1
    assert "det F <= 0" in row["message"]
    assert row["min_det_F"] <= 0


def test_an_inverted_neo_hookean_step_is_classified_from_the_integrator_error():
    row = run_one(spec(PINNED_CUBE, {"materials.0.type": "neohookean"}))
    assert row["classification"] == "inverted"
    assert row["first_bad_step"] == 1
    assert row["message"].startswith("step 1:")


def test_newton_allowed_one_iteration_is_a_newton_failure():
    row = run_one(spec(BEAM, {"integrator.max_iterations": 1, "integrator.tolerance": 1e-12}))
    assert row["classification"] == "newton_failure"
    assert row["first_bad_step"] == 1
    assert "did not converge" in row["message"]


def test_a_static_solve_of_a_free_body_is_a_setup_error():
    row = run_one(spec(BLOCK, {"integrator": {"type": "quasi_static"}}))
    assert row["classification"] == "setup_error"
    assert "rigid" in row["message"]


def test_a_run_past_its_time_limit_is_a_timeout():
    row = run_one(spec(BLOCK, {"run.sleep_s": 0.3, "run.timeout_s": 0.1}))
    assert row["classification"] == "timeout"
    assert row["first_bad_step"] == 1
    assert row["steps_done"] == 0


def test_a_step_error_cause_maps_to_its_class():
    c = stress._classify_step_error
    assert c("backward Euler: Newton did not converge in 50 iterations") == "newton_failure"
    assert c("backward Euler: the line search found no decrease (residual 3)") == "newton_failure"
    assert c("the step's matrix M + dt^2 K cannot be factored: singular") == "solver_error"
    assert c("the Hessian of backward Euler is not positive definite (Cholesky failed)") == "solver_error"
    assert c("the step inverted 3 of 64 quadrature points (det F <= 0 ...)") == "inverted"
    assert c("the state became NaN or infinite") == "nan"


def test_a_step_that_does_not_return_is_killed_in_a_worker_and_the_next_run_goes_on():
    stuck = spec(BLOCK, {"run.sleep_s": 60.0}, limits={"timeout_s": 0.5, "hard_timeout_s": 2.0})
    fine = spec(BLOCK)
    rows = run_specs([stuck, fine], workers=1)
    assert rows[0]["classification"] == "timeout"
    assert "killed" in rows[0]["message"]
    assert rows[1]["classification"] == "stable", rows[1]["message"]


# ---------------------------------------------------------------------- the suite's files
def test_run_stress_writes_json_csv_and_markdown_with_the_environment(tmp_path):
    suite = {
        "name": "tiny",
        "limits": {"max_steps": 4, "min_steps": 2, "duration": 0.01},
        "bases": {"block": BLOCK},
        "groups": [{"name": "g", "base": "block",
                    "sweep": {"cartesian": {"materials.0.type": ["linear", "stable_neohookean"],
                                            "run.inject_nan_at_step": [None, 1]}},
                    "table": {"rows": ["materials.0.type"], "columns": ["run.inject_nan_at_step"]}}],
    }
    result = run_stress(suite, tmp_path, workers=0, quiet=True)
    assert [r["classification"] for r in result["rows"]] == ["stable", "nan", "stable", "nan"]
    assert result["counts"]["total"] == {"stable": 2, "nan": 2}
    data = json.loads((tmp_path / "results.json").read_text())
    env = data["environment"]
    assert env["machine"]["cores"] >= 1 and env["versions"]["numpy"] and "git_commit" in env
    with open(tmp_path / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["classification"] for r in rows} <= set(CLASSES)
    assert rows[1]["first_bad_step"] == "1"
    md = (tmp_path / "results.md").read_text()
    assert "git commit" in md
    assert "| linear | . | N1 |" in md  # the outcome table: stable, then nan at step 1
