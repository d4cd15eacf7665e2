"""The typed registry of stage classes: one ``add_*`` per stage kind."""
from __future__ import annotations

from dataclasses import dataclass

from .errors import PluginError
from .stages import KINDS, ModelFileSource, Stage


@dataclass(frozen=True)
class Entry:
    """A registered stage class and the plugin that registered it."""

    kind: str
    type: str
    cls: type[Stage]
    plugin: str


class Registry:
    """Stage classes by kind and ``type`` name, with the plugin that provided each."""

    def __init__(self) -> None:
        self._entries: dict[str, dict[str, Entry]] = {kind: {} for kind in KINDS}
        self._plugin = "<unknown>"

    # one typed adder per kind -------------------------------------------------
    def add_geometry(self, cls: type[Stage]) -> None:
        """Register a geometry source (model file reader or generator)."""
        self._add("geometry", cls)

    def add_origins(self, cls: type[Stage]) -> None:
        """Register a deformation-origin strategy."""
        self._add("origins", cls)

    def add_weighting(self, cls: type[Stage]) -> None:
        """Register a blending-weight scheme."""
        self._add("weighting", cls)

    def add_quadrature(self, cls: type[Stage]) -> None:
        """Register a volume quadrature rule."""
        self._add("quadrature", cls)

    def add_material(self, cls: type[Stage]) -> None:
        """Register a constitutive model."""
        self._add("material", cls)

    def add_integrator(self, cls: type[Stage]) -> None:
        """Register a time integrator or static solver."""
        self._add("integrator", cls)

    def add_boundary_condition(self, cls: type[Stage]) -> None:
        """Register a Dirichlet boundary condition."""
        self._add("boundary_condition", cls)

    def add_load(self, cls: type[Stage]) -> None:
        """Register an external load."""
        self._add("load", cls)

    def add_term(self, cls: type[Stage]) -> None:
        """Register an energy term (contact, springs, damping: see :mod:`smem_core.stages.term`)."""
        self._add("term", cls)

    def add_writer(self, cls: type[Stage]) -> None:
        """Register an output writer."""
        self._add("writer", cls)

    # lookup -------------------------------------------------------------------
    def get(self, kind: str, type_name: str) -> type[Stage]:
        """The class registered as ``type_name`` for ``kind`` (KeyError if none)."""
        return self._entries[kind][type_name].cls

    def entry(self, kind: str, type_name: str) -> Entry:
        return self._entries[kind][type_name]

    def types(self, kind: str) -> list[str]:
        """Registered type names of a kind, sorted."""
        return sorted(self._entries[kind])

    def entries(self, kind: str | None = None) -> list[Entry]:
        """Every entry (of one kind, or all kinds in pipeline order)."""
        kinds = [kind] if kind else list(KINDS)
        return [e for k in kinds for _, e in sorted(self._entries[k].items())]

    # model files by suffix ----------------------------------------------------
    def model_formats(self) -> list[type[ModelFileSource]]:
        """Every registered model file source (reader), by type name."""
        return [e.cls for e in self.entries("geometry") if issubclass(e.cls, ModelFileSource)]

    def model_reader(self, suffix: str) -> type[ModelFileSource] | None:
        """The model file source that reads files ending in ``suffix`` (``".igs"``; any case), or None."""
        s = suffix.lower()
        return next((c for c in self.model_formats() if s in c.suffixes), None)

    def model_writer(self, suffix: str) -> type[ModelFileSource] | None:
        """The model file source whose ``write_file`` writes files ending in ``suffix``, or None."""
        s = suffix.lower()
        return next((c for c in self.model_formats() if s in c.write_suffixes), None)

    def read_model(self, path):
        """The :class:`~smem_core.geometry.Model` of the file ``path``, read by the registered reader of its
        suffix (any case), as the file has it; a GeometryError naming the file and the suffixes that can be
        read where none reads it."""
        from pathlib import Path

        from .errors import GeometryError

        p = Path(path)
        cls = self.model_reader(p.suffix)
        if cls is None:
            raise GeometryError(f"unknown model file type {p.suffix.lower() or '(no suffix)'!r}; supported: "
                                f"{', '.join(self.read_suffixes())}", source=str(p))
        return cls.read_file(p)

    def write_model(self, model, path) -> None:
        """Write ``model`` with the registered writer of the suffix of ``path`` (.3dm, .json, .igs/.iges, ...),
        in scene coordinates (a geometry stage's model about its local origin gets the origin added back)."""
        from pathlib import Path

        from .errors import GeometryError

        p = Path(path)
        cls = self.model_writer(p.suffix)
        if cls is None:
            raise GeometryError(f"cannot write model file type {p.suffix.lower() or '(no suffix)'!r}; supported: "
                                f"{', '.join(self.write_suffixes())}", source=str(p))
        cls.write_file(model.in_scene_coordinates(), p)

    def read_suffixes(self) -> list[str]:
        """Every model file suffix some registered reader reads, in registration order of the types."""
        return [s for c in self.model_formats() for s in c.suffixes]

    def write_suffixes(self) -> list[str]:
        """Every model file suffix some registered writer writes."""
        return [s for c in self.model_formats() for s in c.write_suffixes]

    def by_plugin(self) -> dict[str, list[Entry]]:
        out: dict[str, list[Entry]] = {}
        for e in self.entries():
            out.setdefault(e.plugin, []).append(e)
        return out

    # internals ----------------------------------------------------------------
    def _registering(self, plugin: str) -> None:
        """Attribute the following ``add_*`` calls to ``plugin`` (used by the plugin host)."""
        self._plugin = plugin

    def _add(self, kind: str, cls: type[Stage]) -> None:
        base = KINDS[kind]
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise PluginError(f"plugin {self._plugin!r}: add_{kind}({cls!r}) needs a subclass of {base.__name__}")
        name = getattr(cls, "type", "")
        if not isinstance(name, str) or not name.isidentifier():
            raise PluginError(
                f"plugin {self._plugin!r}: {cls.__name__}.type = {name!r} is not a valid stage name "
                "(letters, digits and underscores, not starting with a digit)"
            )
        if cls.kind != kind:
            raise PluginError(f"plugin {self._plugin!r}: {cls.__name__} is a {cls.kind!r} stage, not {kind!r}")
        old = self._entries[kind].get(name)
        if old is not None:
            raise PluginError(
                f'{kind} "{name}" is registered twice: by plugin {old.plugin!r} ({old.cls.__module__}.{old.cls.__name__}) '
                f"and by plugin {self._plugin!r} ({cls.__module__}.{cls.__name__}); block one with SMEM_BLOCK_PLUGINS"
            )
        cls.schema()  # a bad parameter declaration fails here, at registration
        if isinstance(cls, type) and issubclass(cls, ModelFileSource):
            self._check_suffixes(cls)
        self._entries[kind][name] = Entry(kind, name, cls, self._plugin)

    def _check_suffixes(self, cls: type[ModelFileSource]) -> None:
        """A reader's suffixes are lower case with a dot, and no two readers (or writers) share one."""
        for attr, lookup in (("suffixes", self.model_reader), ("write_suffixes", self.model_writer)):
            for suffix in getattr(cls, attr):
                if not (isinstance(suffix, str) and suffix.startswith(".") and suffix == suffix.lower()):
                    raise PluginError(f"plugin {self._plugin!r}: {cls.__name__}.{attr} holds {suffix!r}; a suffix is "
                                      'lower case and starts with a dot, e.g. ".igs"')
                old = lookup(suffix)
                if old is not None:
                    e = self.entry("geometry", old.type)
                    raise PluginError(
                        f"model file suffix {suffix!r} is claimed twice ({attr}): by geometry {old.type!r} of plugin "
                        f"{e.plugin!r} and by geometry {cls.type!r} of plugin {self._plugin!r}; block one with "
                        "SMEM_BLOCK_PLUGINS"
                    )
