"""What a scene's energy terms see of the model, and their sum (see :mod:`smem_core.stages.term`).

The built-in terms (elasticity, the coupling error, the loads) live in the
:class:`~smem_core.dynamics.system.MechanicalSystem`, which keeps their fast
paths (a dense stencil assembly, a constant scalar matrix); the scene's
``terms`` are summed on top of them by :class:`TermSum`. Every quantity is
in metres, joules and newtons, on flat DOF vectors q (3N,).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import SmemError
from .discretisation import Discretisation


@dataclass(frozen=True, eq=False)
class TermContext:
    """What a term may use when it is bound.

    disc:         the discretisation in metres (``disc.q0`` (N, 3) the rest control points [m])
    disc_model:   the same in model units (for selections the scene gives in model units)
    unit:         metres per model length unit (a term's lengths in the scene are in model units)
    length:       the model length l [m] (the bounding-box diagonal unless the scene gives one)
    force_scale:  a characteristic elastic force [N] (E times volume over l): a scale for stiffnesses
    youngs_modulus: the volume-weighted mean Young's modulus [Pa]
    mass_kg:      the model's mass [kg]
    fixed:        (c,) sorted indices of the prescribed control points
    load_model:   returns the model (:class:`~smem_core.geometry.Model`, model units) the
                  discretisation was built from; called only by terms that need the surfaces
    base_dir:     the scene file's folder (relative file paths in a term's parameters are relative to it)
    surface_operator: returns R (N, N) sparse, the control points ``R q`` of the body's surface
                  (``coupling.surface`` "map": each part's NURBS fit of the deformation map), or None for q
                  itself; :meth:`surface_mesh` applies it
    """

    disc: Discretisation
    disc_model: Discretisation
    unit: float
    length: float
    force_scale: float
    youngs_modulus: float
    mass_kg: float
    fixed: np.ndarray
    load_model: Callable[[], object] | None = None
    base_dir: str | None = None
    surface_operator: Callable[[], object] | None = None

    @property
    def n_dofs(self) -> int:
        return 3 * self.disc.n_control_points

    @property
    def q0(self) -> np.ndarray:
        """(3N,) rest control points [m]."""
        return self.disc.q0.reshape(-1)

    @cached_property
    def model(self):
        """The model in model units (loaded on first use)."""
        if self.load_model is None:
            raise SmemError("this term needs the model's surfaces, but the system was built from a "
                            "discretisation alone; build it from a scene (smem_core.simulation.build_system)")
        return self.load_model()

    def surface_mesh(self, resolution: int = 4):
        """The body's surface tessellated, as a fixed linear map of the control points:
        ``(basis (nv, N) CSR, triangles (nt, 3) int, rest vertices (nv, 3) [m])``, vertices ``= basis @ Q``
        for control points Q (N, 3) in metres: the NURBS basis at the tessellation's parameters (rational
        weights stay fixed), times R where the system's surface is the fit of the map (``surface_operator``).
        ``resolution``: subdivisions per knot span."""
        from ..geometry import ModelMesh

        mesh = ModelMesh(self.model, int(resolution))
        if mesh.basis.shape[1] != self.disc.n_control_points:
            raise SmemError(f"the model has {mesh.basis.shape[1]} control points but the discretisation "
                            f"{self.disc.n_control_points}: they do not belong together")
        R = None if self.surface_operator is None else self.surface_operator()
        B = mesh.basis if R is None else sp.csr_matrix(mesh.basis @ R)
        return B, mesh.triangles, np.asarray(mesh.basis @ self.disc.q0)


class TermSum:
    """The scene's terms, summed: value, gradient, Hessian, validity and the step bound (flat q (3N,) [m])."""

    def __init__(self, terms: Sequence, n_dofs: int):
        self.terms = list(terms)
        self.n = int(n_dofs)

    def __bool__(self) -> bool:
        return bool(self.terms)

    @property
    def constant_hessian(self) -> bool:
        return all(type(t).constant_hessian for t in self.terms)

    @property
    def bounds_steps(self) -> bool:
        return any(type(t).bounds_steps for t in self.terms)

    def begin_step(self, q, v, t, dt, t_end) -> None:
        for term in self.terms:
            term.set_time(t_end)
            term.begin_step(q, v, t, dt)

    def value(self, q: np.ndarray) -> float:
        return float(sum(float(t.value(q)) for t in self.terms))

    def values(self, q: np.ndarray) -> dict[str, float]:
        """Each term's energy [J], keyed ``term:<type>`` (numbered when a type repeats)."""
        out: dict[str, float] = {}
        for t in self.terms:
            key = f"term:{t.type}"
            i = 2
            while key in out:
                key, i = f"term:{t.type}#{i}", i + 1
            out[key] = float(t.value(q))
        return out

    def gradient(self, q: np.ndarray) -> np.ndarray:
        g = np.zeros(self.n)
        for t in self.terms:
            g += np.asarray(t.gradient(q), dtype=float).reshape(-1)
        return g

    def hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        H = sp.csr_matrix((self.n, self.n))
        for t in self.terms:
            H = H + sp.csr_matrix(t.hessian(q, project))
        return sp.csr_matrix(H)

    def valid(self, q: np.ndarray) -> bool:
        return all(t.valid(q) for t in self.terms)

    def max_step(self, q: np.ndarray, dq: np.ndarray) -> float:
        a = 1.0
        for t in self.terms:
            if type(t).bounds_steps:
                a = min(a, float(t.max_step(q, dq)))
        return a

    def lagged_arrays(self) -> dict[str, np.ndarray]:
        """Every term's lagged state, keyed ``term<i>_<name>`` (for checkpoints)."""
        return {f"term{i}_{k}": np.asarray(v) for i, t in enumerate(self.terms) for k, v in t.lagged_state().items()}

    def restore_lagged(self, data: dict) -> None:
        """Give each term back its lagged state from checkpoint arrays (:meth:`lagged_arrays`)."""
        for i, t in enumerate(self.terms):
            prefix = f"term{i}_"
            mine = {k[len(prefix):]: data[k] for k in data if k.startswith(prefix)}
            if mine:
                t.restore_lagged_state(mine)

    def surface_forces(self, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Every term's :meth:`~smem_core.stages.term.Term.surface_forces` at q that is not None."""
        out = []
        for t in self.terms:
            r = t.surface_forces(q)
            if r is not None:
                out.append(r)
        return out

    def reports(self, q: np.ndarray) -> dict:
        out = {}
        for i, t in enumerate(self.terms):
            r = t.report(q)
            if r:
                out[f"{i}:{t.type}"] = r
        return out
