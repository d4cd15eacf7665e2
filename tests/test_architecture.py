"""The layering of docs/architecture.md holds, and no file cites documents outside the repository.

Imports are read with ``ast`` from every module of ``smem_core/``, ``plugins/`` (``smem_plugins``)
and ``smem/``, at any depth (function bodies and ``if TYPE_CHECKING:`` blocks count too: a
dependency the design has is one the layering must allow). The places that break a rule today
are listed with their reason; a new one fails, and so does a listed one that has gone (remove it
here and in docs/architecture.md).
"""
from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"smem_core": ROOT / "smem_core", "smem_plugins": ROOT / "plugins", "smem": ROOT / "smem"}

#: the layers of docs/architecture.md, lowest first: (name, module prefixes). A module may import
#: its own layer and lower ones. The longest matching prefix decides a module's layer.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("base", ("smem_core", "smem_core.errors", "smem_core.params", "smem_core.runtime", "smem_core.hookspecs",
              "smem_core.geometry", "smem_core.refinement", "smem_core.formulations", "smem_core.linalg",
              "smem_core.output", "smem_core.timing")),
    ("kernels", ("smem_core.kernels",)),
    ("kinematics", ("smem_core.kinematics",)),
    ("energies", ("smem_core.energies",)),
    ("dynamics", ("smem_core.dynamics", "smem_core.monitor")),
    ("stages", ("smem_core.stages", "smem_core.preflight")),
    ("registry", ("smem_core.registry", "smem_core.plugin_host", "smem_core.scene_spec", "smem_core.scene",
                  "smem_core.scene_docs")),
    ("pipeline", ("smem_core.pipeline",)),
    ("simulation", ("smem_core.simulation", "smem_core.testing", "smem_core.cache")),
    ("bench", ("smem_core.bench", "smem_core.batch")),
    ("entry", ("smem_core.cli", "smem")),
)
#: plugins sit beside the core, above it through the registry: they may import each other and the
#: core up to this layer (the stage interfaces and what they are built from), never the pipeline,
#: the simulation, the benchmarks, the CLI or the API
PLUGIN_CEILING = "stages"

#: (importer, imported): core or API modules that import a plugin module today, and why
KNOWN_PLUGIN_IMPORTS: dict[tuple[str, str], str] = {}

#: (importer, imported): imports from a lower layer into a higher one today, and why
KNOWN_UPWARD_IMPORTS: dict[tuple[str, str], str] = {
    ("smem_core.preflight", "smem_core.scene"):
        "only under TYPE_CHECKING: the estimates are annotated with the Scene they read",
    ("smem_core.stages.writer", "smem_core.scene"):
        "only under TYPE_CHECKING: Writer.open is annotated with the Scene it receives",
}


# ---------------------------------------------------------------------- reading the imports
def _modules() -> dict[str, Path]:
    out = {}
    for pkg, base in PACKAGES.items():
        for path in sorted(base.rglob("*.py")):
            parts = [pkg, *path.relative_to(base).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _project(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def imports_of(module: str, path: Path, modules=None) -> set[tuple[str, int]]:
    """(imported project module, line) of every import statement in the file, relative ones resolved.

    ``from a import b`` counts as module ``a.b`` where that is a module of the project, else as ``a``."""
    modules = MODULES if modules is None else modules
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update((a.name, node.lineno) for a in node.names if _project(a.name))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module
            if not _project(name):
                continue
            for a in node.names:
                sub = f"{name}.{a.name}"
                found.add((sub if sub in modules else name, node.lineno))
    return found


def layer_of(module: str) -> int:
    """Index in :data:`LAYERS` of the longest matching prefix; -1 for a module no layer names.

    A top-level package name (``smem_core``, ``smem``) names that module only, not its submodules."""
    best, rank = -1, -1
    for i, (_name, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or (p not in PACKAGES and module.startswith(p + "."))) and len(p) > best:
                best, rank = len(p), i
    return rank


def _rank(name: str) -> int:
    return [n for n, _ in LAYERS].index(name)


def plugin_violations(modules=None) -> dict[tuple[str, str], int]:
    """(core or API module, plugin module) -> line, for every import of a plugin by the core or the API."""
    modules = MODULES if modules is None else modules
    out = {}
    for mod, path in modules.items():
        if mod.split(".")[0] == "smem_plugins":
            continue
        for name, line in imports_of(mod, path, modules):
            if name.split(".")[0] == "smem_plugins":
                out.setdefault((mod, name), line)
    return out


def layer_violations(modules=None) -> dict[tuple[str, str], int]:
    """(importer, imported) -> line, for every import of a higher layer (plugins: above PLUGIN_CEILING)."""
    modules = MODULES if modules is None else modules
    out = {}
    for mod, path in modules.items():
        plugin = mod.split(".")[0] == "smem_plugins"
        own = _rank(PLUGIN_CEILING) if plugin else layer_of(mod)
        for name, line in imports_of(mod, path, modules):
            if name.split(".")[0] == "smem_plugins":
                continue  # plugins among themselves; the core importing a plugin is the other test's
            if layer_of(name) > own:
                out.setdefault((mod, name), line)
    return out


# ---------------------------------------------------------------------- the layering
def test_every_core_and_api_module_has_a_layer():
    missing = [m for m in MODULES if m.split(".")[0] != "smem_plugins" and layer_of(m) < 0]
    assert not missing, f"add these modules to a layer of docs/architecture.md and LAYERS here: {missing}"


def test_the_core_imports_no_plugin_module():
    found = plugin_violations()
    new = {k: v for k, v in found.items() if k not in KNOWN_PLUGIN_IMPORTS}
    assert not new, ("the core or the API imports a plugin module (use the registry instead): "
                     + "; ".join(f"{a} line {line} imports {b}" for (a, b), line in sorted(new.items())))


def test_no_lower_layer_imports_a_higher_one():
    found = layer_violations()
    new = {k: v for k, v in found.items() if k not in KNOWN_UPWARD_IMPORTS}
    names = [n for n, _ in LAYERS]
    assert not new, ("imports against the layering of docs/architecture.md: " + "; ".join(
        f"{a} ({names[layer_of(a)] if not a.startswith('smem_plugins') else 'plugins'}) line {line} imports "
        f"{b} ({names[layer_of(b)]})" for (a, b), line in sorted(new.items())))


def test_known_exceptions_still_exist():
    gone = [k for k in KNOWN_PLUGIN_IMPORTS if k not in plugin_violations()]
    gone += [k for k in KNOWN_UPWARD_IMPORTS if k not in layer_violations()]
    assert not gone, f"fixed: remove {gone} from the known exceptions here and in docs/architecture.md"


def test_known_exceptions_are_documented():
    text = " ".join((ROOT / "docs" / "architecture.md").read_text(encoding="utf-8").split())
    for importer, imported in [*KNOWN_PLUGIN_IMPORTS, *KNOWN_UPWARD_IMPORTS]:
        assert f"`{importer}` → `{imported}`" in text, f"docs/architecture.md does not list {importer} -> {imported}"


def test_the_checks_see_violations(tmp_path):
    """The rules catch an import in a function body, a relative one and a plugin import."""
    core = tmp_path / "smem_core"
    (core / "kinematics").mkdir(parents=True)
    (core / "__init__.py").write_text("")
    (core / "kinematics" / "__init__.py").write_text("")
    (core / "kinematics" / "bad.py").write_text(
        "def f():\n    from ..pipeline import build\n    import smem_plugins.writers\n")
    (core / "pipeline.py").write_text("")
    mods = {"smem_core": core / "__init__.py", "smem_core.kinematics": core / "kinematics" / "__init__.py",
            "smem_core.kinematics.bad": core / "kinematics" / "bad.py", "smem_core.pipeline": core / "pipeline.py",
            "smem_plugins.writers": core / "pipeline.py"}
    assert layer_violations(mods) == {("smem_core.kinematics.bad", "smem_core.pipeline"): 2}
    assert plugin_violations(mods) == {("smem_core.kinematics.bad", "smem_plugins.writers"): 3}


# ---------------------------------------------------------------------- references to outside files
#: names of documents outside the repository (spelt in pieces so that this file does not match)
FORBIDDEN = ("DESIGN" + ".md", "STYLE" + ".md", ".." + "/shared")


def repository_files() -> list[Path]:
    """Tracked and untracked, not ignored files (git), or every file outside .git and build outputs."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, check=True, timeout=60).stdout
        return [ROOT / p for p in out.decode().split("\0") if p and (ROOT / p).is_file()]
    except (OSError, subprocess.SubprocessError):
        skip = {".git", "__pycache__", "build", "dist"}
        return [p for p in ROOT.rglob("*") if p.is_file() and not skip.intersection(p.relative_to(ROOT).parts)
                and not any(s.endswith(".egg-info") for s in p.relative_to(ROOT).parts)]


def test_no_file_cites_documents_outside_the_repository():
    hits = []
    for path in repository_files():
        data = path.read_bytes()
        hits += [f"{path.relative_to(ROOT)}: {name}" for name in FORBIDDEN if name.encode() in data]
    assert not hits, "cite docs/design.md (or drop the reference): " + "; ".join(hits)


_SECTION = re.compile(r"docs/design\.md,? sections? (\d+(?:\.\d+)?)(?:(?:, | to | and )(\d+(?:\.\d+)?))*")


def test_every_cited_design_section_exists():
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    sections = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", text, flags=re.M))
    assert {"1", "10.2", "15"} <= sections
    missing = []
    for path in repository_files():
        if path.suffix not in (".py", ".md", ".json", ".txt", ".toml"):
            continue
        for m in _SECTION.finditer(path.read_text(encoding="utf-8", errors="replace")):
            for num in re.findall(r"\d+(?:\.\d+)?", m.group(0)):
                if num not in sections:
                    missing.append(f"{path.relative_to(ROOT)}: section {num}")
    assert not missing, "docs/design.md has no such section: " + "; ".join(missing)


@pytest.mark.parametrize("module", ["smem_core.pipeline", "smem_core.kinematics.fitting"])
def test_the_import_reader_resolves_relative_imports(module):
    names = {n for n, _ in imports_of(module, MODULES[module])}
    assert "smem_core.errors" in names
