"""Model readers and writers come from the registry by suffix: a plugin's format opens everywhere."""
import ast
import json
from pathlib import Path

import numpy as np
import pytest

import smem
from smem_core import hookimpl, plugin_host
from smem_core.cli import main
from smem_core.errors import GeometryError, PluginError
from smem_core.geometry import Model
from smem_core.params import Param
from smem_core.plugin_host import PluginHost
from smem_core.scene import load_scene
from smem_core.stages import ModelFileSource
from smem import load_model as read_model, write_model
from smem_plugins.geometry.nurbs.surface import NurbsSurface

ROOT = Path(__file__).resolve().parents[1]


def read_quad(path: Path) -> Model:
    """A test format: a text file of four corner points ``x y z`` (one per line) -> one bilinear patch."""
    pts = np.array([[float(v) for v in line.split()] for line in Path(path).read_text().splitlines() if line.strip()])
    grid = pts.reshape(2, 2, 3)
    return Model([NurbsSurface((1, 1), ([0, 0, 1, 1], [0, 0, 1, 1]), grid, name="quad")], source=str(path),
                 length_unit="cm")


class QuadSource(ModelFileSource):
    """A bilinear patch from a .quad text file (four corners), for this test only."""

    type = "quad_test"
    params = {"path": Param("path", "the .quad file")}
    suffixes = (".quad",)
    write_suffixes = (".quad",)

    def read(self, path):
        return read_quad(path)

    @classmethod
    def write_file(cls, model, path):
        Path(path).write_text("\n".join(" ".join(repr(float(x)) for x in p) for p in model.control_points()))


class QuadPlugin:
    @staticmethod
    @hookimpl
    def smem_register(registry):
        registry.add_geometry(QuadSource)


@pytest.fixture
def with_quad(monkeypatch):
    """The process-wide registry with the test plugin's reader (restored after the test)."""
    host = PluginHost(autoload=False).load()
    host.register(QuadPlugin(), name="quad_plugin")
    monkeypatch.setattr(plugin_host, "_default", (host, host.registry()))


def quad_file(tmp_path) -> Path:
    path = tmp_path / "patch.QUAD"  # suffixes are case-blind
    path.write_text("0 0 0\n0 2 0\n3 0 0\n3 2 1\n")
    return path


def test_a_plugin_reader_opens_its_suffix_through_load_model_info_and_scenes(with_quad, tmp_path, capsys):
    path = quad_file(tmp_path)
    model = smem.load_model(path)
    assert [p.name for p in model.parts] == ["quad"] and model.length_unit == "cm"
    np.testing.assert_array_equal(model.bounding_box(), [[0, 0, 0], [3, 2, 1]])
    assert read_model(path).n_control_points == 4

    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["parts"] == 1 and info["control_points"] == 4 and info["length_unit"] == "cm"
    assert main(["info", str(path)]) == 0
    assert "centimetres (cm)" in capsys.readouterr().out

    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"geometry": {"type": "quad_test", "path": path.name, "scale": 10.0},
                                 "length_unit": "mm"}))
    loaded = load_scene(scene).stage("geometry").load()  # cm x 10 = mm: no warning
    assert loaded.warnings == [] and loaded.length_unit == "mm"
    np.testing.assert_array_equal(loaded.bounding_box(), [[0, 0, 0], [30, 20, 10]])

    write_model(model, tmp_path / "copy.quad")
    np.testing.assert_array_equal(read_model(tmp_path / "copy.quad").control_points(), model.control_points())


def test_without_the_plugin_the_suffix_is_unknown_and_the_message_lists_what_is_read(tmp_path, capsys):
    path = quad_file(tmp_path)
    with pytest.raises(GeometryError) as e:
        smem.load_model(path)
    assert ".quad" in str(e.value) and ".igs" in str(e.value) and ".3dm" in str(e.value)
    assert main(["info", str(path)]) == 2
    assert "patch.QUAD: not a scene or model file" in capsys.readouterr().err


def test_two_readers_of_one_suffix_are_refused_naming_both():
    class OtherIges(QuadSource):
        """Another IGES reader."""

        type = "other_iges"
        suffixes = (".igs",)
        write_suffixes = ()

    class Plugin:
        @staticmethod
        @hookimpl
        def smem_register(registry):
            registry.add_geometry(OtherIges)

    host = PluginHost(autoload=False).load()
    host.register(Plugin(), name="second_iges")
    with pytest.raises(PluginError) as e:
        host.registry()
    msg = str(e.value)
    assert "'.igs'" in msg and "'iges'" in msg and "smem_plugins.geometry" in msg and "second_iges" in msg


def test_a_suffix_must_be_lower_case_with_a_dot():
    class Shouty(QuadSource):
        """Upper-case suffix."""

        type = "shouty"
        suffixes = (".QUAD",)

    class Plugin:
        @staticmethod
        @hookimpl
        def smem_register(registry):
            registry.add_geometry(Shouty)

    host = PluginHost(autoload=False).load()
    host.register(Plugin(), name="shouty")
    with pytest.raises(PluginError, match="lower case"):
        host.registry()


def _imports(path: Path) -> set[str]:
    """Sibling modules of plugins/geometry that ``path`` imports (relative or absolute)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level == 1:
                out.add(mod.split(".")[0] if mod else "")
                if not mod:
                    out.update(a.name for a in node.names)
            elif mod.startswith("smem_plugins.geometry."):
                out.add(mod.split(".")[2])
    return out


def test_the_geometry_io_modules_import_each_other_without_a_circle():
    io = ["model_io", "iges", "rhino", "smem_json", "mesh"]
    folder = ROOT / "plugins" / "geometry"
    graph = {m: _imports(folder / f"{m}.py") & set(io) for m in io}
    assert graph["model_io"] == set()  # the shared helpers and the dispatch know no format
    seen, done = set(), set()

    def visit(m, stack):
        assert m not in stack, f"import circle: {' -> '.join(stack + [m])}"
        if m in done:
            return
        for n in graph[m]:
            visit(n, stack + [m])
        done.add(m)

    for m in io:
        visit(m, [])
