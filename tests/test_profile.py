"""The step profiler and the skip report: what they attribute and count (never how long anything takes)."""
import json
import os

import pytest

from smem_core.bench import profile as prof

THREAD_VARIABLES = ("SMEM_THREADS", "SMEM_BLAS_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def block(material: str = "neohookean") -> dict:
    """A pinned block under gravity: 24 flat patches, 64 quadrature points, a VTU frame per step."""
    return {
        "name": f"tiny_{material}",
        "geometry": {"type": "box", "lower": [0.0, 0.0, 0.0], "upper": [0.2, 0.1, 0.1], "divisions": 2, "degree": 1},
        "kinematics": {"order": 1, "formulation": "paper"},
        "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 4},
        "materials": [{"type": material, "youngs_modulus": 1e5, "poisson_ratio": 0.3, "density": 1000.0}],
        "loads": [{"type": "gravity", "acceleration": [0.0, 0.0, -9.8]}],
        "boundary_conditions": [{"type": "pin", "region": {"box": [[-1e-6, -1.0, -1.0], [1e-6, 1.0, 1.0]]}}],
        "integrator": {"type": "linearly_implicit_euler", "dt": 0.01},
        "steps": 3,
        "output": [{"type": "vtu"}],
    }


@pytest.fixture(scope="module", autouse=True)
def _cache_and_threads(tmp_path_factory):
    saved = {var: os.environ.get(var) for var in THREAD_VARIABLES + ("SMEM_CACHE_DIR",)}
    os.environ["SMEM_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))
    yield
    for var, value in saved.items():
        if value is None:
            os.environ.pop(var, None)
        else:
            os.environ[var] = value


def test_the_step_recorder_keeps_each_steps_time_and_its_stages_so_far():
    from smem_core.timing import recording, stage

    inner = stage("inner")(lambda: sum(range(2000)))

    @stage("outer", context="step")
    def outer():
        inner()
        inner()
        return sum(range(5000))

    rec = prof.StepRecorder()
    with recording(rec):
        for _ in range(3):
            outer()
        inner()  # between the steps: a frame's work
    tab = rec.table("step")
    assert tab["outer"]["calls"] == 3 and tab["inner"]["calls"] == 6
    assert tab["outer"]["seconds"] + tab["inner"]["seconds"] == pytest.approx(sum(rec.step_totals), rel=1e-9)
    assert tab["outer"]["inclusive_seconds"] == pytest.approx(sum(rec.step_totals), rel=1e-9)
    assert len(rec.step_totals) == len(rec.step_snapshots) == 3
    assert sum(rec.step_snapshots[-1].values()) == pytest.approx(sum(rec.step_totals), rel=1e-9)
    assert rec.table("frame")["inner"]["calls"] == 1


def test_the_stages_of_a_profiled_run_sum_to_no_more_than_the_measured_step_time():
    from smem_core import timing

    rec = prof.profile_scene(block(), steps=3)
    measured = rec["step_measured_s"]["total"]
    assert rec["steps"] == 3 and rec["frames"] == 4
    assert rec["stages_sum_s"] <= measured
    assert rec["named_stages_sum_s"] <= rec["stages_sum_s"]
    assert rec["stages_sum_s"] == pytest.approx(rec["step_profiled_s"]["total"], rel=1e-9)
    stages = rec["stages"]
    # linearly implicit Euler with the lagged solver (CG), pins only: no line search, no lifting
    assert set(stages) == {"kinematics", "material", "gradient_assembly", "coupling", "loads", "inertia",
                           "hessian_assembly", "hessian_products", "factorisation", "solve", "constraints",
                           "integrator_other"}
    for name in ("kinematics", "material", "gradient_assembly", "hessian_assembly", "solve", "factorisation"):
        assert stages[name]["calls_per_step"] > 0, name
    assert stages["integrator_other"]["calls_per_step"] == 1 and stages["constraints"]["calls_per_step"] == 1
    assert stages["material"]["calls_per_step"] >= 1  # at least one kernel launch a step (psi, P, dP/dF)
    assert set(rec["per_frame"]) >= {"writer:vtu", "checkpoint"}
    assert rec["per_frame"]["writer:vtu"]["calls"] >= 4  # open, a frame each, close
    assert set(rec["setup_s"]) == {"preprocess", "system_build"}
    assert timing.active() is None  # the recorder is gone afterwards


def test_a_moving_prescription_is_lifted_once_a_step_and_the_solver_products_stay_hessian_products():
    twisted = block()
    twisted["boundary_conditions"].append({"type": "prescribed_rotation", "angular_velocity": 1.0,
                                           "region": {"box": [[0.2 - 1e-6, -1.0, -1.0], [0.2 + 1e-6, 1.0, 1.0]]},
                                           "axis": [1.0, 0.0, 0.0], "center": [0.2, 0.05, 0.05]})
    stages = prof.profile_scene(twisted, steps=2)["stages"]
    assert stages["lifting"]["calls_per_step"] == 1  # the step's own product (a M + b K) u of the prescribed motion
    assert stages["hessian_products"]["calls_per_step"] >= 1  # CG's products inside the solve


def test_the_skip_report_shows_the_cache_serving_the_second_preprocessing_and_the_kept_factorisations():
    lin = {i["item"]: i for i in prof.skip_report(block("linear"), steps=3, qp=True)["items"]}
    cache = lin["preprocessing_cache"]
    assert cache["first_cached"] is False and cache["second_cached"] is True
    assert cache["with_s"] < cache["first_s"]
    fac = lin["constant_factorisation"]
    assert fac["factorizations"] == {"with": 1, "without": 3, "without_reassembly": 3}
    assert lin["closed_form_weights"]["measured"] and lin["closed_form_weights"]["without_s"] > 0
    assert lin["constraints"]["lifting_calls_per_step"] == 0  # pins only: no lifting product
    assert lin["error_term"]["kappa_zero_matrix_nnz"] == 0
    nl = {i["item"]: i for i in prof.skip_report(block("neohookean"), steps=3, qp=False)["items"]}
    assert nl["lagged_factorisation"]["factorizations"]["without"] == 3
    assert nl["lagged_factorisation"]["factorizations"]["with"] < 3
    reuse = nl["material_evaluation_reuse"]["kernel_launches_per_step"]
    assert reuse["with"] < reuse["without"]
    assert nl["closed_form_weights"]["measured"] is False


def test_run_profile_writes_json_markdown_and_the_cprofile_listing(tmp_path):
    result = prof.run_profile([block()], tmp_path, steps=2, skip_steps=3, with_cprofile=True, qp=False, quiet=True)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["environment"]["machine"]["cores"] >= 1 and "git_commit" in data["environment"]
    assert data["profiles"][0]["scene"] == "tiny_neohookean"
    assert "cprofile_top" not in data["profiles"][0]
    listing = tmp_path / data["profiles"][0]["cprofile_file"]
    assert "function calls" in listing.read_text()
    md = (tmp_path / "results.md").read_text()
    assert "## Skip report" in md and "| tiny_neohookean | preprocessing_cache | yes |" in md
    assert result["skips"][0]["items"][0]["second_cached"] is True


def test_the_profile_command_prints_the_stages_and_the_skips_and_writes_the_files(tmp_path, capsys):
    from smem_core.cli import main

    scene = tmp_path / "tiny.json"
    scene.write_text(json.dumps(block()))
    out = tmp_path / "out"
    code = main(["profile", str(scene), "--steps", "2", "--skip-steps", "2", "--no-qp", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    for name in ("kinematics", "material", "gradient_assembly", "solve", "integrator_other",
                 "preprocessing_cache", "lagged_factorisation", "material_evaluation_reuse"):
        assert name in text, name
    data = json.loads((out / "results.json").read_text())
    rec = data["profiles"][0]
    assert rec["scene"] == "tiny_neohookean" and rec["steps"] == 2 and data["skip_steps"] == 2
    # exclusive times: the stages' shares of the profiled steps (and of the steps after the first) add up to 1
    assert sum(v["fraction"] for v in rec["stages"].values()) == pytest.approx(1.0, rel=1e-9)
    assert sum(v["later_fraction"] for v in rec["stages"].values()) == pytest.approx(1.0, rel=1e-9)
    assert "## Skip report" in (out / "results.md").read_text() and (out / rec["cprofile_file"]).exists()
    code = main(["profile", str(scene), "--steps", "2", "--skip-steps", "2", "--no-qp", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and set(data["profiles"][0]["stages"]) >= {"material", "solve", "integrator_other"}
    assert {i["item"] for i in data["skips"][0]["items"]} >= {"preprocessing_cache", "lagged_factorisation"}


def test_the_profile_command_exits_2_on_a_missing_or_bad_scene(tmp_path, capsys):
    from smem_core.cli import main

    code = main(["profile", str(tmp_path / "missing.json")])
    err = capsys.readouterr().err
    assert code == 2 and "missing.json" in err and "not found" in err and "Traceback" not in err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**block(), "materials": [{"type": "neohookean", "youngs_modulus": -1.0}]}))
    code = main(["profile", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "bad.json" in err and "$.materials[0].youngs_modulus" in err
    assert not (tmp_path / "out").exists()
