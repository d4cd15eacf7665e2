"""The benchmark harness: suites, Pareto fronts, errors against references, result files.

These tests check what the harness computes and writes, never how long
anything takes (benchmarks/README.md).
"""
import csv
import json
import math
import os

import numpy as np
import pytest

from smem_core.bench.harness import run_suite
from smem_core.bench.measures import BaselineReference, make_reference
from smem_core.bench.report import pareto_front, write_rows, write_text
from smem_core.bench.suites import is_stress_suite, load_suite
from smem_core.bench.sweep import SweepError, apply_point, label
from smem_core.errors import SmemError

SPHERE_VOLUME = 4.0 / 3.0 * math.pi  # unit sphere
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
THREAD_VARIABLES = ("SMEM_THREADS", "SMEM_BLAS_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@pytest.fixture(scope="module", autouse=True)
def _restore_thread_variables():
    """run_suite sets the thread variables; give the other test modules theirs back."""
    saved = {var: os.environ.get(var) for var in THREAD_VARIABLES}
    yield
    for var, value in saved.items():
        if value is None:
            os.environ.pop(var, None)
        else:
            os.environ[var] = value


# ---------------------------------------------------------------------- suites
def test_suite_validation_is_strict(tmp_path):
    with pytest.raises(SmemError, match="Additional properties"):
        load_suite({"name": "x", "measures": ["volume"], "sweeps": {}})
    with pytest.raises(SmemError, match="measures"):
        load_suite({"name": "x"})
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"name": "x", "measures": [], "scene": "missing.json"}))
    with pytest.raises(SmemError, match="scene file not found"):
        load_suite(path)
    with pytest.raises(SmemError, match="stress suite"):
        load_suite({"name": "s", "bases": {}, "groups": []})


def test_set_changes_the_base_scene_before_the_sweep(tmp_path):
    (tmp_path / "base.json").write_text(json.dumps({"geometry": {"type": "sphere", "radius": 2.0}, "steps": 10}))
    suite = {"name": "x", "measures": ["volume"], "scene": "base.json", "set": {"steps": 1, "geometry.radius": 3.0},
             "sweep": {"cartesian": {"geometry.radius": [4.0, 5.0]}}}
    (tmp_path / "suite.json").write_text(json.dumps(suite))
    loaded = load_suite(tmp_path / "suite.json")
    assert loaded.scene == {"geometry": {"type": "sphere", "radius": 3.0}, "steps": 1}
    assert [apply_point(loaded.scene, p)["geometry"]["radius"] for p in loaded.points] == [4.0, 5.0]
    assert loaded.scene_dir == tmp_path


def test_product_sub_sweeps_that_set_one_path_are_refused_naming_the_file_and_both_entries(tmp_path):
    suite = {"name": "x", "measures": ["volume"], "scene": {"geometry": {"type": "sphere", "radius": 1.0}},
             "sweep": {"product": [{"cartesian": {"quadrature.grid": [[8, 8]]}},
                                   {"zip": {"quadrature.grid": [[16, 16]], "quadrature.rule": ["midpoint"]}}]}}
    (tmp_path / "clash.json").write_text(json.dumps(suite))
    with pytest.raises(SweepError) as info:
        load_suite(tmp_path / "clash.json")
    assert str(info.value).startswith(f"{tmp_path / 'clash.json'}: $.sweep.product[0].cartesian and "
                                      "$.sweep.product[1].zip both set 'quadrature.grid'")
    with pytest.raises(SweepError, match=r"^<dict>: \$\.set: sweep path 'geometry\.radius\.x'"):
        load_suite({**suite, "sweep": {"cartesian": {"quadrature.grid": [[8, 8]]}}, "set": {"geometry.radius.x": 2}})


def test_every_shipped_suite_loads():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "benchmarks" / "suites"
    files = [f for f in sorted(folder.glob("*.json")) if not is_stress_suite(json.loads(f.read_text()))]
    assert len(files) >= 6
    for f in files:
        suite = load_suite(f)
        assert suite.points, f.name
        make_reference(suite.get("reference"))


# ---------------------------------------------------------------------- pareto
def test_results_files_are_replaced_whole_with_the_permissions_of_a_plain_write(tmp_path):
    path = tmp_path / "results.csv"
    write_rows(path, [["a", "b"], [1, 2.5]])
    assert path.read_bytes() == b"a,b\r\n1,2.5\r\n"  # the csv module's line ends
    (tmp_path / "plain.md").write_text("x\n")
    write_text(tmp_path / "results.md", "# title\n")
    assert (tmp_path / "results.md").read_text(encoding="utf-8") == "# title\n"
    assert os.stat(path).st_mode == os.stat(tmp_path / "results.md").st_mode == os.stat(tmp_path / "plain.md").st_mode

    def rows_that_fail():
        yield ["c"]
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):
        write_rows(path, rows_that_fail())
    assert path.read_bytes() == b"a,b\r\n1,2.5\r\n"  # the old file, whole
    assert sorted(os.listdir(tmp_path)) == ["plain.md", "results.csv", "results.md"]  # no temporary file left


def test_pareto_front_on_hand_made_points():
    # (time, error): (2, 3) dominates (3, 4); (5, 5) is dominated by everything before it;
    # the duplicate (2, 3) does not dominate its twin; a NaN point is never on the front
    x = [1.0, 2.0, 3.0, 4.0, 2.0, 5.0, np.nan, 0.5]
    y = [5.0, 3.0, 4.0, 1.0, 3.0, 5.0, 0.1, 6.0]
    front = pareto_front(x, y)
    assert front.tolist() == [True, True, False, True, True, False, False, True]


def test_plot_where_selects_rows_by_sweep_value_and_keeps_peers():
    from smem_core.bench.report import selected

    a = {"kind": "smem", "point": {"quadrature": {"type": "q", "n": 4}}, "settings": {"fit": "shared"}}
    b = {"kind": "smem", "point": {"quadrature": {"type": "q", "n": 6}}, "settings": {"fit": "shared"}}
    c = {"kind": "smem", "point": {}, "settings": {"fit": "per_part"}}  # no quadrature.n: None
    peer = {"kind": "peer"}
    where = {"quadrature.n": [4, None]}
    assert [selected(r, where) for r in (a, b, c, peer)] == [True, False, True, True]
    assert [selected(r, {"fit": ["per_part"]}) for r in (a, b, c)] == [False, False, True]
    assert selected(b, None) and selected(b, {})


def test_pareto_front_with_ties_in_one_coordinate():
    # same time, different errors: only the lower error survives; same error, different times likewise
    assert pareto_front([1.0, 1.0, 2.0], [2.0, 1.0, 1.0]).tolist() == [False, True, False]


# ---------------------------------------------------------------------- the harness on a tiny suite
TINY = {
    "name": "tiny",
    "description": "volumes of a box and a sphere on coarse ray grids",
    "scene": {"geometry": {"type": "box", "lower": [0, 0, 0], "upper": [1.0, 0.5, 0.25]},
              "tessellation": {"resolution": 4},
              # the raw rule (what these tests measure), not its moment-fitted volumes
              "quadrature": {"type": "raycast", "grid": [4, 4], "points_per_interval": 2, "moment_fit": False}},
    "measures": ["volume", "centroid", "inertia"],
    "error": "volume",
    "time": "seconds.quadrature",
    "reference": {"type": "exact_solid"},
    "sweep": {"product": [
        {"cartesian": {"geometry": [{"type": "box", "lower": [0, 0, 0], "upper": [1.0, 0.5, 0.25]},
                                    {"type": "sphere", "radius": 1.0}]}},
        {"zip": {"quadrature.grid": [[4, 4], [8, 8]], "quadrature.points_per_interval": [1, 2]}},
        {"cartesian": {"quadrature.rule": ["midpoint", "gauss_legendre"]}},
    ]},
    "baseline": {"quadrature.rule": "midpoint"},
    "pareto_group": "geometry",
    "repeats": 1,
    "warmup": 0,
    "plots": [{"name": "volume_vs_time", "x": "seconds.quadrature", "y": "errors.inertia", "series": "quadrature.rule",
               "facet": "geometry"}],
}


@pytest.fixture(scope="module")
def tiny_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    result = run_suite(TINY, out, log=lambda *a: None)
    return result, out


def test_tiny_suite_measures_every_configuration(tiny_result):
    result, _ = tiny_result
    rows = result["rows"]
    assert len(rows) == 2 * 2 * 2
    assert all(r["status"] == "ok" for r in rows)
    for r in rows:
        assert set(r["seconds"]) >= {"geometry", "tessellation", "quadrature", "total"}
        assert r["sizes"]["quadrature_points"] > 0
        assert r["memory"]["peak_mib"] > 0


def test_errors_are_taken_against_the_exact_solid(tiny_result):
    result, _ = tiny_result
    for r in result["rows"]:
        v = r["values"]["volume"]
        if r["point"]["geometry"]["type"] == "box":
            # a ray-cast box aligned with the grid: chords are exact, so is the volume (1 x 0.5 x 0.25)
            assert v == pytest.approx(0.125, rel=1e-12)
            assert r["errors"]["volume"] < 1e-12
            assert r["values"]["centroid"] == pytest.approx([0.5, 0.25, 0.125], abs=1e-12)
        else:
            assert r["errors"]["volume"] == pytest.approx(abs(v - SPHERE_VOLUME) / SPHERE_VOLUME, rel=1e-12)
            assert r["errors"]["volume"] > 1e-4  # a 4 x 4 or 8 x 8 grid cannot resolve a sphere
        assert r["error"] == r["errors"]["volume"]


def test_one_point_midpoints_get_the_box_inertia_wrong_and_gauss_legendre_gets_it_right(tiny_result):
    result, _ = tiny_result
    box = [r for r in result["rows"] if r["point"]["geometry"]["type"] == "box"]
    two_gauss = [r for r in box if r["point"]["quadrature.points_per_interval"] == 2
                 and r["point"]["quadrature.rule"] == "gauss_legendre"]
    one_mid = [r for r in box if r["point"]["quadrature.points_per_interval"] == 1
               and r["point"]["quadrature.rule"] == "midpoint"]
    # along the ray (x, length 1) one midpoint puts all mass at the chord centre: I_yy and I_zz lose V a^2 / 12
    # (a = 1); across the grid, 4 cell centres in y, z integrate y^2 with the midpoint error -(b^2 / 12) / 16
    assert one_mid[0]["errors"]["inertia"] > 0.3
    # two Gauss points integrate x^2 exactly; the remaining error is the midpoint rule across the 8 x 8 grid
    b, c = 0.5, 0.25
    V = 0.125
    exact = V / 12 * np.array([b * b + c * c, 1 + c * c, 1 + b * b])
    across = V / 12 * np.array([(b * b + c * c) / 64, c * c / 64, b * b / 64])  # midpoint rule deficit, 8 cells
    expected = np.linalg.norm(across) / np.linalg.norm(exact)
    assert two_gauss[0]["errors"]["inertia"] == pytest.approx(expected, rel=1e-9)


def test_ratios_against_the_baseline_partner(tiny_result):
    result, _ = tiny_result
    for r in result["rows"]:
        partner = dict(r["point"], **{"quadrature.rule": "midpoint"})
        assert r["ratio"]["baseline"] == label(partner)
        if r["point"]["quadrature.rule"] == "midpoint":
            assert r["ratio"]["time"] == 1.0


def test_pareto_marks_within_each_geometry(tiny_result):
    result, _ = tiny_result
    for kind in ("box", "sphere"):
        rows = [r for r in result["rows"] if r["point"]["geometry"]["type"] == kind]
        x = [r["seconds"]["quadrature"] for r in rows]
        y = [r["error"] for r in rows]
        assert [r["pareto"] for r in rows] == pareto_front(x, y).tolist()


def test_result_files_are_written(tiny_result):
    result, out = tiny_result
    data = json.loads((out / "results.json").read_text())
    env = data["environment"]
    assert env["machine"]["cpu"] and env["machine"]["cores"] >= 1
    assert env["versions"]["numpy"] == np.__version__
    assert "git_commit" in env and "threads" in env
    assert len(data["rows"]) == 8
    with (out / "results.csv").open() as fh:
        lines = list(csv.DictReader(fh))
    assert len(lines) == 8
    assert {"geometry", "quadrature.grid", "quadrature.rule", "seconds.quadrature", "errors.volume", "pareto"} <= \
        set(lines[0])
    md = (out / "results.md").read_text()
    assert "| configuration |" in md and env["machine"]["cpu"] in md
    assert result["plots"] == ["volume_vs_time_box.png", "volume_vs_time_sphere.png"]
    for name in result["plots"]:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
        assert f"]({name})" in md


def test_a_failing_configuration_is_recorded_and_the_run_goes_on(tmp_path):
    suite = dict(TINY, sweep={"cartesian": {"geometry": [{"type": "sphere", "radius": 1.0},
                                                         {"type": "sphere", "radius": -1.0}]}}, plots=[],
                 baseline=None, pareto_group=None)
    result = run_suite(suite, tmp_path, log=lambda *a: None)
    assert [r["status"] for r in result["rows"]] == ["ok", "failed"]
    assert "radius" in result["rows"][1]["message"]
    assert "radius" in (tmp_path / "results.md").read_text()


# ---------------------------------------------------------------------- kinematics-level measures
def test_patch_test_and_baseline_weights_on_a_small_box(tmp_path):
    suite = {
        "name": "tiny_weights",
        "scene": {"geometry": {"type": "box", "divisions": 1, "degree": 1},
                  "kinematics": {"order": 1, "origins": {"type": "single"}},
                  "quadrature": {"type": "raycast", "grid": [3, 3], "points_per_interval": 2}},
        "measures": ["weights", "patch_test"],
        "error": "weights",
        "reference": {"type": "baseline", "where": {"kinematics.weights": {"type": "raycast_linear"}}},
        "sweep": {"cartesian": {"kinematics.weights": [{"type": "raycast_linear"}, {"type": "raycast_qp"}]}},
        "warmup": 0,
    }
    result = run_suite(suite, tmp_path, plots=False, log=lambda *a: None)
    lin, qp = result["rows"]
    assert lin["status"] == qp["status"] == "ok"
    # the closed form reproduces affine motions exactly (exact answer 0: round-off only)
    assert lin["errors"]["patch_position"] < 1e-12 and lin["errors"]["patch_gradient"] < 1e-10
    # the baseline is its own partner; the QP's KKT point is the closed form (docs/design.md section 6)
    assert lin["errors"]["weights"] == 0.0
    assert qp["errors"]["weights"] < 1e-8
    assert qp["ratio"]["baseline"] == lin["label"]


def test_baseline_comparison_rejects_different_quadratures():
    import scipy.sparse as sp

    a = {"weights": sp.csr_matrix(np.ones((3, 2)) / 2), "size": 1.0}
    b = {"weights": sp.csr_matrix(np.ones((4, 2)) / 2), "size": 1.0}
    with pytest.raises(SmemError, match="same quadrature"):
        BaselineReference.compare(a, b)


def test_cantilever_reference_defaults_by_the_beam():
    # the design beam of docs/design.md section 13 defaults to its converged 3-D values (14.722 mm, 5.0912 Hz);
    # another beam to the in-run FEM peer's; a choice the suite gives wins over both
    design = {"geometry": {"type": "slab_beam"}}
    longer = {"geometry": {"type": "slab_beam", "length": 2.0}}
    ref = make_reference({"type": "cantilever"})
    ref.peer_values.update(tip_deflection=0.25, first_frequency=1.5)
    assert ref.values(design) == {"tip_deflection": 0.014722, "first_frequency": 5.0912}
    assert ref.values(longer) == {"tip_deflection": 0.25, "first_frequency": 1.5}
    chosen = make_reference({"type": "cantilever", "tip_deflection": 0.5, "first_frequency": "peer"})
    chosen.peer_values["first_frequency"] = 1.5
    assert chosen.values(design) == {"tip_deflection": 0.5, "first_frequency": 1.5}
    # the second and third frequencies are referenced only where the suite names them
    modal = make_reference({"type": "cantilever", "second_frequency": "peer", "third_frequency": 30.0})
    modal.peer_values["second_frequency"] = 5.2
    assert modal.values(design) == {"tip_deflection": 0.014722, "first_frequency": 5.0912,
                                    "second_frequency": 5.2, "third_frequency": 30.0}
    with pytest.raises(SmemError, match="third_frequency: unknown choice 'design'"):
        make_reference({"type": "cantilever", "third_frequency": "design"}).values(design)


# ---------------------------------------------------------------------- the FEM peer in a suite
def test_peer_rows_and_their_errors(tmp_path):
    pytest.importorskip("skfem")
    suite = {
        "name": "tiny_peer",
        "scene": {"geometry": {"type": "slab_beam", "slabs": 2, "degree": 2},
                  "materials": [{"type": "linear", "youngs_modulus": 1e8}]},
        "measures": [],
        "error": "tip_deflection",
        "time": "seconds.static",
        "reference": {"type": "cantilever"},
        "peers": [{"type": "fem", "element": "P2", "divisions": [[10, 1, 1], [20, 2, 2]]},
                  {"type": "fem", "element": "P1", "divisions": [[10, 1, 1]]}],
        "plots": [{"name": "peer", "x": "seconds.static", "y": "errors.tip_deflection"}],
    }
    result = run_suite(suite, tmp_path, log=lambda *a: None)
    assert result["rows"] == []
    peers = result["peers"]
    assert [p["label"] for p in peers] == ["FEM P2 10x1x1", "FEM P2 20x2x2", "FEM P1 10x1x1"]
    for p in peers:
        # the reference beam of docs/design.md: its reference is the converged 14.722 mm
        assert p["errors"]["tip_deflection"] == pytest.approx(abs(p["values"]["tip_deflection"] - 0.014722) / 0.014722)
    # the refined P2 mesh is more accurate; locking P1 is the worst
    errs = [p["error"] for p in peers]
    assert errs[1] < errs[0] < errs[2]
    assert (tmp_path / "peer.png").read_bytes()[:8] == PNG_MAGIC


# ---------------------------------------------------------------------- the command
def test_smem_bench_command(tmp_path, capsys):
    from smem_core.cli import main

    suite = dict(TINY, sweep={"cartesian": {"quadrature.rule": ["midpoint", "gauss_legendre"]}}, plots=[],
                 pareto_group=None)
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(suite))
    out = tmp_path / "out"
    assert main(["bench", str(path), "--out", str(out), "--quiet", "--no-plots"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["configurations"] == 2 and printed["failed"] == 0
    assert (out / "results.json").exists() and (out / "results.csv").exists() and (out / "results.md").exists()
    assert main(["bench", str(tmp_path / "nope.json")]) == 2


@pytest.mark.parametrize("bad", ["../../..", "../escape", "/tmp/elsewhere", "a/b", "a\\b", "..", ".", ".hidden",
                                 "-rf", "x" * 121])
def test_a_suite_name_cannot_put_results_outside_out(tmp_path, capsys, bad):
    from smem_core.cli import main

    work = tmp_path / "work"
    work.mkdir()
    suite = work / "suite.json"
    suite.write_text(json.dumps({"name": bad, "measures": ["volume"], "scene": {"geometry": {"type": "sphere"}}}))
    with pytest.raises(SmemError, match=r"\$\.name: .* cannot name a results folder"):
        load_suite(suite)
    other = work / "other.json"
    other.write_text(json.dumps({"name": "fine", "measures": ["volume"], "scene": {"geometry": {"type": "sphere"}}}))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["bench", str(suite), str(other), "--out", str(work / "out"), "--quiet", "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert f"{suite}: $.name:" in err and "Traceback" not in err, err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing written anywhere


@pytest.mark.parametrize("good", ["cantilever_accuracy", "fem-convergence", "scaling v2.1", "A1"])
def test_plain_suite_names_are_accepted(good):
    assert load_suite({"name": good, "measures": ["volume"]}).name == good
