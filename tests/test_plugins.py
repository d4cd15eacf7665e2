"""Plugin discovery, blocking and registration errors."""
import types

import pytest

from smem_core import hookimpl
from smem_core.errors import PluginError
from smem_core.plugin_host import BUILTIN_PLUGINS, PluginHost
from smem_core.stages import GeometrySource, Material


def _plugin(fn_name="smem_register", body=None):
    mod = types.ModuleType("fake_plugin")
    setattr(mod, fn_name, hookimpl(body or (lambda registry: None)))
    return mod


def test_builtin_stages_are_registered_through_the_hooks():
    host = PluginHost(autoload=False).load()
    registry = host.registry()
    # every built-in module is a plugin of its own and provides stages
    by_plugin = registry.by_plugin()
    assert set(by_plugin) == set(BUILTIN_PLUGINS)
    assert {"iges", "rhino3dm", "smem_json", "mesh", "sphere", "torus", "cylinder", "box", "slab_beam"} <= set(
        registry.types("geometry")
    )
    assert "neohookean" in registry.types("material")
    assert "ellipsoid" not in registry.types("geometry")  # autoload off


def test_entry_point_plugin_is_discovered_with_its_distribution():
    host = PluginHost(autoload=True, blocked=[]).load()
    registry = host.registry()
    entry = registry.entry("geometry", "ellipsoid")
    assert entry.plugin == "example"
    info = {i.name: i for i in host.plugins(registry)}["example"]
    assert info.distribution == "smem-example-plugin" and info.version == "0.1.0"
    assert info.stages == ["geometry:ellipsoid", "material:mooney_rivlin", "term:spring_to_point"] and not info.builtin


def test_environment_variables_disable_autoload_and_block(monkeypatch):
    monkeypatch.setenv("SMEM_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert "ellipsoid" not in PluginHost().load().registry().types("geometry")
    monkeypatch.delenv("SMEM_DISABLE_PLUGIN_AUTOLOAD")
    monkeypatch.setenv("SMEM_BLOCK_PLUGINS", "example, smem_plugins.writers")
    registry = PluginHost().load().registry()
    assert "ellipsoid" not in registry.types("geometry")
    assert registry.types("writer") == []
    assert "sphere" in registry.types("geometry")


def test_duplicate_stage_name_names_both_plugins():
    class OtherSphere(GeometrySource):
        """Another sphere."""

        type = "sphere"

        def load(self):
            raise AssertionError("never loaded")

    host = PluginHost(autoload=False).load()
    host.register(_plugin(body=lambda registry: registry.add_geometry(OtherSphere)), name="thirdparty_spheres")
    with pytest.raises(PluginError) as err:
        host.registry()
    msg = str(err.value)
    assert "smem_plugins.geometry" in msg and "thirdparty_spheres" in msg and '"sphere"' in msg


def test_misspelled_hook_is_caught_by_check_pending():
    host = PluginHost(autoload=False).load()
    with pytest.raises(PluginError, match="smem_regster"):
        host.register(_plugin("smem_regster"), name="typo_plugin")


def test_registering_a_wrong_class_is_an_error():
    class NotAMaterial(GeometrySource):
        """Geometry, not a material."""

        type = "wrong"

        def load(self):
            raise AssertionError("never loaded")

    host = PluginHost(autoload=False).load()
    host.register(_plugin(body=lambda registry: registry.add_material(NotAMaterial)), name="confused")
    with pytest.raises(PluginError, match="confused.*subclass of Material"):
        host.registry()


def test_a_stage_name_must_be_an_identifier():
    class Spaced(Material):
        """Bad name."""

        type = "neo hookean"

    host = PluginHost(autoload=False).load()
    host.register(_plugin(body=lambda registry: registry.add_material(Spaced)), name="spaced")
    with pytest.raises(PluginError, match="not a valid stage name"):
        host.registry()


def test_exception_inside_a_plugin_names_the_plugin():
    def broken(registry):
        raise RuntimeError("boom")

    host = PluginHost(autoload=False).load()
    host.register(_plugin(body=broken), name="broken_plugin")
    with pytest.raises(PluginError, match="broken_plugin.*boom"):
        host.registry()
