"""smem: animate NURBS models as elastic solids with the Shape Matching Element Method.

Python API::

    import smem
    scene = smem.load_scene("scenes/cantilever.json")   # validated, defaults filled
    model = smem.load_model("part.igs")              # the parts of a model file
    km = smem.build(scene)                           # preprocessing: quadrature, weights, fits
    result = smem.run("scenes/cantilever.json", "out/cantilever")   # simulate into a folder
    system = smem.system("scenes/cantilever.json")   # the mechanics, for a loop of your own
"""
from __future__ import annotations

from pathlib import Path

from smem_core import __version__
from smem_core.errors import GeometryError, NotAvailableError, PluginError, SceneError, SmemError
from smem_core.geometry import Model
from smem_core.scene import Scene, load_scene


def load_model(path: str | Path) -> Model:
    """The parts of a model file, read by the registered reader of its suffix (built in: .igs/.iges, .3dm,
    smem .json, .obj/.stl/.ply/.vtu; a plugin's reader works the same); ``Model.length_unit`` is the unit
    the file declares (None where it declares none)."""
    from smem_core.plugin_host import get_registry

    return get_registry().read_model(path)


def write_model(model: Model, path: str | Path) -> None:
    """Write ``model`` with the registered writer of the suffix of ``path`` (built in: .3dm, smem .json,
    .igs/.iges; a plugin's writer works the same), in scene coordinates."""
    from smem_core.plugin_host import get_registry

    get_registry().write_model(model, path)


def build(scene):
    """Preprocess a scene (file, dict or :class:`Scene`) into a
    :class:`~smem_core.pipeline.KinematicModel`: ``n_dofs``, ``q0`` (n, 3),
    ``quadrature_points`` (k, 3), ``quadrature_volumes`` (k,), ``deform(q, X)`` -> (m, 3),
    ``deformation_gradient(q, X)`` -> (m, 3, 3)."""
    from smem_core.pipeline import build as _build
    from smem_core.runtime import ensure_taichi

    ensure_taichi()
    return _build(scene)


def run(scene, out: str | Path, *, resume: bool = False, overwrite: bool = False, progress: bool | None = None,
        **kwargs):
    """Simulate a scene (file, dict or :class:`Scene`) into the folder ``out``; returns a
    :class:`~smem_core.simulation.RunResult` (status, frames, final state, summary).
    Other options: see :func:`smem_core.simulation.simulate`."""
    from smem_core.runtime import ensure_taichi
    from smem_core.simulation import simulate as _simulate

    ensure_taichi()
    return _simulate(scene, out, resume=resume, overwrite=overwrite, progress=progress, **kwargs)


#: the same as :func:`run`
simulate = run


def system(scene):
    """The :class:`~smem_core.dynamics.MechanicalSystem` of a scene (preprocessing cached on disk);
    step it with ``integrator = smem.load_scene(scene).stage("integrator")``,
    ``integrator.setup(system, steps)``, ``state = integrator.step(system, state)``."""
    from smem_core.runtime import ensure_taichi
    from smem_core.simulation import build_system

    ensure_taichi()
    return build_system(scene)[0]


def registry():
    """The registry of every loaded stage (built-in and third-party)."""
    from smem_core.plugin_host import get_registry

    return get_registry()


__all__ = [
    "__version__", "load_scene", "load_model", "write_model", "build", "registry", "run", "simulate", "system", "Scene", "Model",
    "SmemError", "SceneError", "GeometryError", "PluginError", "NotAvailableError",
]
