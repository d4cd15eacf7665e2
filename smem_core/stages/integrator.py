"""Time integrators and static solvers, on a Model / State split.

The *system* (:class:`~smem_core.dynamics.system.MechanicalSystem`) is the
immutable mechanics of a scene; a :class:`State` holds what changes: control
points ``q`` and their velocities ``v`` (both (N, 3), metres and m/s), the
time ``t`` [s] and the step counter. ``integrator.step(system, state)``
returns the next state and never changes its arguments; what an integrator
keeps between steps (factorisations) lives in a per-system workspace and only
changes how fast a step is, never its result beyond the solver tolerance.

A static solver (``static = True``) runs on a pseudo-time ``t`` in [0, 1]
over the scene's ``steps``: the loads are scaled by ``t`` (load stepping) and
prescribed motions are evaluated at ``t``.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from ..errors import SmemError
from .base import Stage

if TYPE_CHECKING:
    from ..dynamics.system import MechanicalSystem


@dataclass(frozen=True)
class State:
    """The time-varying state: q, v (N, 3) [m, m/s], time t [s] and the number of steps taken."""

    q: np.ndarray
    v: np.ndarray
    t: float = 0.0
    step: int = 0

    def arrays(self) -> dict[str, np.ndarray]:
        """The state as arrays (for checkpoints)."""
        return {"state_q": np.asarray(self.q), "state_v": np.asarray(self.v), "t": np.asarray(float(self.t)),
                "step": np.asarray(int(self.step))}

    @classmethod
    def from_arrays(cls, data: dict) -> "State":
        return cls(q=np.array(data["state_q"], dtype=float), v=np.array(data["state_v"], dtype=float),
                   t=float(data["t"]), step=int(data["step"]))

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.v)) and np.isfinite(self.t))


class StepError(SmemError):
    """A step that failed: names the step, the cause and what to change."""

    def __init__(self, step: int, cause: str, advice: str):
        self.step = int(step)
        self.cause = cause
        self.advice = advice
        super().__init__(f"step {self.step}: {cause}; {advice}")


@dataclass
class Workspace:
    """What an integrator keeps for one system between steps (solvers, counters)."""

    data: dict = field(default_factory=dict)


class Integrator(Stage):
    """Advances the state by one step (or solves for equilibrium)."""

    kind = "integrator"
    #: True for a static solver (pseudo-time in [0, 1], no inertia)
    static: ClassVar[bool] = False

    def time_step(self, steps: int) -> float:
        """The step size [s] (a static solver: ``1 / steps`` of pseudo-time)."""
        if self.static:
            return 1.0 / max(int(steps), 1)
        return float(self.config["dt"])

    def initial_state(self, system: "MechanicalSystem") -> State:
        """The rest state, with prescribed points where their motion puts them at t = 0."""
        q, v = system.initial_state_arrays(0.0)
        return State(q=q, v=v, t=0.0, step=0)

    def setup(self, system: "MechanicalSystem", steps: int) -> None:
        """Prepare for a run of ``steps`` steps on ``system`` (checks; the static solvers need ``steps``)."""
        self.workspace(system).data["steps"] = int(steps)

    def workspace(self, system: "MechanicalSystem") -> Workspace:
        """The workspace of ``system`` (a fresh one for a system not seen before)."""
        store = self.__dict__.setdefault("_workspaces", weakref.WeakKeyDictionary())
        ws = store.get(system)
        if ws is None:
            ws = store[system] = Workspace()
        return ws

    def step(self, system: "MechanicalSystem", state: State, dt: float | None = None) -> State:
        """The state one step of ``dt`` [s] later (None: the configured ``dt``; a static solver takes its
        next load step); raises :class:`StepError` when the step cannot be taken."""
        raise NotImplementedError(f'integrator "{self.type}" does not implement step')

    def info(self, system: "MechanicalSystem") -> dict:
        """JSON-ready facts about the last step and the run so far (iterations, factorisations)."""
        return dict(self.workspace(system).data.get("info", {}))
