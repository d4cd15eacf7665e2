"""Scene validation: every error path names the file, the JSON path and what is valid."""
import json

import pytest

from smem_core import hookimpl
from smem_core.errors import NotAvailableError, SceneError
from smem_core.plugin_host import PluginHost
from smem_core.scene import load_scene
from smem_core.stages import Integrator


class _Plugin:
    """A plugin object registering one integrator class."""

    def __init__(self, cls):
        self.cls = cls

    @hookimpl
    def smem_register(self, registry):
        registry.add_integrator(self.cls)


@pytest.fixture(scope="module")
def registry():
    return PluginHost(autoload=False).load().registry()


def _problems(scene, registry):
    with pytest.raises(SceneError) as err:
        load_scene(scene, registry)
    return err.value


BOX = {"type": "box", "lower": [0, 0, 0], "upper": [1, 1, 1]}


def test_defaults_are_filled_after_validation_and_input_is_untouched(registry):
    raw = {"geometry": dict(BOX)}
    scene = load_scene(raw, registry)
    assert raw == {"geometry": BOX}  # validation and filling do not mutate the input
    assert scene.get("kinematics.order") == 2
    assert scene.get("kinematics.samples") == {"rule": "gauss_legendre", "extra": 1}
    # the default formulation (convergent) fills what the scene leaves out
    assert scene.get("kinematics.formulation") == "convergent"
    assert scene.get("kinematics.fit") == "shared_local"
    assert scene.get("kinematics.origins.type") == "grouped"
    assert scene.get("kinematics.weights.type") == "raycast_smooth"
    assert scene.get("kinematics.weights.threshold") == 0.0
    assert scene.get("quadrature.type") == "raycast_aligned"
    assert scene.get("coupling.error") == "kernel"
    assert scene.get("materials") == []
    assert scene.get("geometry.divisions") == 1  # a stage's own default


def test_the_paper_formulation_fills_the_published_method_and_explicit_keys_win(registry):
    scene = load_scene({"geometry": dict(BOX), "kinematics": {"formulation": "paper"}}, registry)
    assert scene.get("kinematics.fit") == "per_part"
    assert scene.get("kinematics.origins.type") == "flow"
    assert scene.get("kinematics.weights.type") == "raycast_linear"
    assert scene.get("quadrature.type") == "raycast"
    assert scene.get("coupling.error") == "blend"
    mixed = load_scene({"geometry": dict(BOX), "kinematics": {"formulation": "paper", "fit": "shared"},
                        "coupling": {"error": "own"}}, registry)
    assert mixed.get("kinematics.fit") == "shared" and mixed.get("coupling.error") == "own"
    assert mixed.get("kinematics.origins.type") == "flow"
    err = _problems({"geometry": dict(BOX), "kinematics": {"formulation": "fast"}}, registry)
    assert "convergent" in dict(err.problems)["$.kinematics.formulation"]


def test_unknown_keys_are_errors_with_the_valid_keys(registry):
    err = _problems({"geometry": dict(BOX, colour="red"), "kinematic": {}}, registry)
    paths = dict(err.problems)
    assert "colour" in paths["$.geometry"] and "upper" in paths["$.geometry"]
    assert "unknown key 'kinematic'" in paths["$.kinematic"] and "kinematics" in paths["$.kinematic"]


def test_wrong_type_and_range_name_path_value_and_valid_range(registry):
    err = _problems(
        {"geometry": BOX, "kinematics": {"order": 3, "samples": {"extra": -1}}, "steps": "ten",
         "materials": [{"type": "neohookean", "youngs_modulus": -5}]},
        registry,
    )
    paths = dict(err.problems)
    assert "3 is not one of [1, 2]" in paths["$.kinematics.order"]
    assert ">= 0" in paths["$.kinematics.samples.extra"]
    assert "'ten' is not of type 'integer'" in paths["$.steps"]
    assert "-5" in paths["$.materials[0].youngs_modulus"] and "Pa" in paths["$.materials[0].youngs_modulus"]


def test_unknown_type_lists_the_registered_types(registry):
    err = _problems({"geometry": BOX, "materials": [{"type": "neohooke", "youngs_modulus": 1}]}, registry)
    (path, msg), = err.problems
    assert path == "$.materials[0].type"
    assert "neohooke" in msg and "neohookean" in msg and "stable_neohookean" in msg


def test_missing_geometry_and_non_object_scene(registry):
    err = _problems({}, registry)
    assert err.problems[0][0] == "$.geometry" and "sphere" in err.problems[0][1]
    err = _problems([1, 2], registry)
    assert "JSON object" in str(err)


def test_malformed_json_names_file_line_and_column(tmp_path, registry):
    f = tmp_path / "broken.json"
    f.write_text('{"geometry": {"type": "box",}\n}')
    err = _problems(f, registry)
    assert str(f) in str(err) and "line 1" in str(err) and "column" in str(err)


def test_missing_scene_file(tmp_path, registry):
    err = _problems(tmp_path / "nope.json", registry)
    assert "nope.json" in str(err) and "not found" in str(err)


def test_relative_paths_resolve_against_the_scene_file(tmp_path, registry):
    (tmp_path / "models").mkdir()
    model = tmp_path / "models" / "m.json"
    model.write_text("{}")
    scene_file = tmp_path / "scene.json"
    scene_file.write_text(json.dumps({"geometry": {"type": "smem_json", "path": "models/m.json"}}))
    scene = load_scene(scene_file, registry)
    assert scene.get("geometry.path") == str(model.resolve())
    scene_file.write_text(json.dumps({"geometry": {"type": "smem_json", "path": "models/missing.json"}}))
    err = _problems(scene_file, registry)
    assert err.problems[0][0] == "$.geometry.path" and "missing.json" in err.problems[0][1]


def test_a_stage_that_does_not_run_yet_fails_clearly():
    class PlannedIntegrator(Integrator):
        """An integrator registered for its schema before its code exists."""

        type = "planned"
        available = False
        pending_reason = "planned for a later version"

    host = PluginHost(autoload=False).load()
    host.register(_Plugin(PlannedIntegrator), name="planned_plugin")
    scene = load_scene({"geometry": BOX, "integrator": {"type": "planned"}}, host.registry())
    assert [p for p, _ in scene.unavailable()] == ["$.integrator"]
    with pytest.raises(NotAvailableError, match='integrator "planned" is not available yet .planned for a later'):
        scene.stage("integrator")


def test_every_problem_is_reported_at_once(registry):
    err = _problems({"geometry": dict(BOX, upper=[1, 1]), "tessellation": {"resolution": 0}, "x": 1}, registry)
    assert {p for p, _ in err.problems} == {"$.geometry.upper", "$.tessellation.resolution", "$.x"}
