"""Energy terms: potentials of the control points that every integrator sums (stage kind ``term``).

A term is a scalar energy ``V(q)`` [J] of the flat DOF vector q (3N,) [m]
(the N control points, x, y, z interleaved, in metres), with its gradient
(3N,) [N] and Hessian (3N, 3N) [N/m]. The mechanics of a scene is the sum of
its terms: the elastic energy, the coupling error and the external loads
are built from the ``materials``, ``coupling`` and ``loads`` sections; the
scene's ``terms`` list adds more (contact, springs, damping), and a
third-party package adds term types through the registry like any stage.

The life of a term:

1. :meth:`Term.bind` once, when the system is built, with a
   :class:`~smem_core.dynamics.terms.TermContext` (the discretisation in
   metres, the rest control points, the model, the time step); a term
   checks its configuration against the model there.
2. :meth:`Term.begin_step` at the start of every step with the state the
   step starts from: what a term lags over a step (friction's tangent
   basis, an adaptive barrier stiffness, the previous positions of a
   damping term) is updated here, never inside a Newton iteration.
3. :meth:`value`, :meth:`gradient`, :meth:`hessian` at any q inside a
   step; :meth:`valid` says whether q is admissible (a barrier is +inf
   at contact) and :meth:`max_step` how far along a search direction the
   line search may go (continuous collision detection).

``smem_core.testing.check_term`` checks every one of these against finite
differences; every registered term type must pass it.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
import scipy.sparse as sp

from .base import Stage

if TYPE_CHECKING:
    from ..dynamics.terms import TermContext


class Term(Stage):
    """An energy term of the control points, summed by the integrators."""

    kind = "term"
    #: True when the Hessian does not depend on q (a linear solver may factor it once)
    constant_hessian: ClassVar[bool] = False
    #: True when the term limits line-search steps (:meth:`max_step` is not always 1)
    bounds_steps: ClassVar[bool] = False

    def bind(self, ctx: "TermContext", where: str) -> None:
        """Prepare for the model of ``ctx``; raise :class:`~smem_core.errors.SmemError` naming ``where``
        (the term's JSON path) when the configuration does not fit the model."""
        self.ctx = ctx

    def begin_step(self, q: np.ndarray, v: np.ndarray, t: float, dt: float | None) -> None:
        """Update what the term lags over a step: the step starts at q, v (3N,) [m, m/s], time t [s];
        ``dt`` [s] is None for a static solve. :meth:`set_time` has already been told where the step ends."""

    def set_time(self, t_end: float) -> None:
        """The time [s] at the end of the step being solved (a static solve: its load factor in [0, 1]):
        what moves by a prescribed motion (an obstacle) is placed there, like the prescribed control points."""

    def value(self, q: np.ndarray) -> float:
        """The energy at q [J]; ``+inf`` where q is outside the term's domain."""
        raise NotImplementedError(f'term "{self.type}" does not implement value')

    def gradient(self, q: np.ndarray) -> np.ndarray:
        """dV/dq (3N,) [N]."""
        raise NotImplementedError(f'term "{self.type}" does not implement gradient')

    def hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        """d2V/dq2 as (3N, 3N) CSR [N/m]; ``project``: a positive semi-definite approximation."""
        raise NotImplementedError(f'term "{self.type}" does not implement hessian')

    def valid(self, q: np.ndarray) -> bool:
        """Whether q is inside the term's domain (the energy is finite there)."""
        return bool(np.isfinite(self.value(q)))

    def invalid(self, q: np.ndarray) -> str | None:
        """None where q is valid, else what is wrong there (for the message of a step that fails)."""
        return None if self.valid(q) else "is outside its domain (its energy is not finite there)"

    def contact_audit(self, q: np.ndarray) -> dict | None:
        """For a contact term, a check of q that does not rely on the term's own bookkeeping (for stress tests):
        ``{"crossing": what passes through what (str), or None, "min_distance_m": the smallest gap [m] of any
        pair closer than the barrier's reach (inf when none)}``; None for a term that is not a contact."""
        return None

    def max_step(self, q: np.ndarray, dq: np.ndarray) -> float:
        """The largest alpha in (0, 1] such that every point of ``q + s dq``, s in [0, alpha], is valid."""
        return 1.0

    def surface_forces(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Forces the term applies at points of the model's surface at q, for output: ``(points (m, 3) [m] at
        rest, about the model-local origin, forces (m, 3) [N])``; None for a term without such forces."""
        return None

    def lagged_state(self) -> dict[str, np.ndarray]:
        """What :meth:`begin_step` keeps between steps, as arrays (written with every checkpoint, so that a
        resumed run continues exactly as an uninterrupted one)."""
        return {}

    def restore_lagged_state(self, data: dict[str, np.ndarray]) -> None:
        """Take back what :meth:`lagged_state` gave (on resume)."""

    def report(self, q: np.ndarray) -> dict:
        """JSON-ready facts about the term at q (e.g. contact pairs, forces), written per frame."""
        return {}
