"""Loading plugins: the built-in ones explicitly, third-party ones through entry points.

Environment variables:

``SMEM_DISABLE_PLUGIN_AUTOLOAD``
    set to ``1`` to load no third-party plugin (only the built-in stages).
``SMEM_BLOCK_PLUGINS``
    comma-separated plugin names that are not loaded: an entry-point name of
    the ``smem`` group, or a built-in module name such as ``smem_plugins.writers``.
"""
from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, field

import pluggy

from . import __version__, hookspecs
from .errors import PluginError, SmemError
from .registry import Registry

#: modules of the stages that ship with smem, registered like any plugin
BUILTIN_PLUGINS: tuple[str, ...] = (
    "smem_plugins.geometry",
    "smem_plugins.origins",
    "smem_plugins.weighting",
    "smem_plugins.quadrature",
    "smem_plugins.materials",
    "smem_plugins.integrators",
    "smem_plugins.conditions",
    "smem_plugins.loads",
    "smem_plugins.contact",
    "smem_plugins.writers",
)
ENTRY_POINT_GROUP = "smem"
ENV_DISABLE_AUTOLOAD = "SMEM_DISABLE_PLUGIN_AUTOLOAD"
ENV_BLOCK = "SMEM_BLOCK_PLUGINS"


@dataclass
class PluginInfo:
    """What ``smem plugins`` shows of one plugin."""

    name: str
    version: str
    distribution: str
    builtin: bool
    stages: list[str] = field(default_factory=list)


class PluginHost:
    """A pluggy manager with smem's hooks, and a typed facade over the hook calls."""

    def __init__(self, *, autoload: bool | None = None, blocked: list[str] | None = None):
        if autoload is None:
            autoload = os.environ.get(ENV_DISABLE_AUTOLOAD, "").strip() not in ("1", "true", "yes")
        if blocked is None:
            blocked = [b.strip() for b in os.environ.get(ENV_BLOCK, "").split(",") if b.strip()]
        self.autoload = autoload
        self.blocked = list(blocked)
        self.pm = pluggy.PluginManager("smem")
        self.pm.add_hookspecs(hookspecs)
        self._versions: dict[str, tuple[str, str]] = {}
        self._builtin: set[str] = set()

    def load(self) -> "PluginHost":
        """Register the built-in plugins, then (unless disabled) the entry-point ones."""
        for name in self.blocked:
            self.pm.set_blocked(name)
        for module_name in BUILTIN_PLUGINS:
            if self.pm.is_blocked(module_name):
                continue
            module = importlib.import_module(module_name)
            self.pm.register(module, name=module_name)
            self._builtin.add(module_name)
            self._versions[module_name] = ("smem", __version__)
        if self.autoload:
            try:
                self.pm.load_setuptools_entrypoints(ENTRY_POINT_GROUP)
            except Exception as exc:  # a broken third-party package must not look like a smem bug
                raise PluginError(f"loading plugins of the entry-point group {ENTRY_POINT_GROUP!r} failed: {exc}") from exc
            for plugin, dist in self.pm.list_plugin_distinfo():
                name = self.pm.get_name(plugin)
                self._versions[name] = (dist.metadata["name"], dist.version)
        try:
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            raise PluginError(str(exc)) from exc
        return self

    def register(self, plugin: object, name: str) -> None:
        """Register one more plugin object by hand (for embedding and tests)."""
        try:
            self.pm.register(plugin, name=name)
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            raise PluginError(str(exc)) from exc
        self._versions.setdefault(name, ("", ""))

    # typed facade over the hooks ---------------------------------------------
    def register_stages(self, registry: Registry) -> Registry:
        """Call every plugin's ``smem_register`` in load order, attributing each stage to its plugin."""
        # pluggy would call all implementations in one go; calling them one by one
        # lets the registry name the plugin of every stage (for duplicate errors).
        for impl in reversed(self.pm.hook.smem_register.get_hookimpls()):
            registry._registering(impl.plugin_name)
            try:
                impl.function(registry=registry)
            except SmemError:
                raise
            except Exception as exc:
                raise PluginError(f"plugin {impl.plugin_name!r} failed in smem_register: {exc!r}") from exc
        return registry

    def registry(self) -> Registry:
        return self.register_stages(Registry())

    def plugins(self, registry: Registry | None = None) -> list[PluginInfo]:
        """Every loaded plugin with its version and the stages it registered."""
        registry = registry or self.registry()
        stages = registry.by_plugin()
        out = []
        for name, _plugin in self.pm.list_name_plugin():
            dist, version = self._versions.get(name, ("", ""))
            out.append(
                PluginInfo(
                    name=name,
                    version=version,
                    distribution=dist,
                    builtin=name in self._builtin,
                    stages=[f"{e.kind}:{e.type}" for e in stages.get(name, [])],
                )
            )
        return out


_default: tuple[PluginHost, Registry] | None = None


def default_host() -> tuple[PluginHost, Registry]:
    """The process-wide plugin host and registry, loaded on first use."""
    global _default
    if _default is None:
        host = PluginHost().load()
        _default = (host, host.registry())
    return _default


def get_registry() -> Registry:
    """The process-wide registry of every loaded stage."""
    return default_host()[1]


def reset_default() -> None:
    """Forget the process-wide host (after changing the environment, e.g. in tests)."""
    global _default
    _default = None
