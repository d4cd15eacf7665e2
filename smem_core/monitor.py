"""The run monitor: checks of every step (or frame) against limits, so a run that blows up stops as "diverged".

Watched quantities (each limit is set in the scene's ``monitor`` section, ``null`` switches it off):

- the state: every entry of ``q`` and ``v`` finite (always checked);
- inversion: ``det F <= 0`` at a quadrature point (``monitor.inversion``);
- strain: the largest principal stretch, the largest singular value of ``F`` over the
  quadrature points (``monitor.max_stretch``, dimensionless);
- energy: the stored energy ``kinetic + elastic + coupling`` [J] against ``monitor.energy_factor``
  times the plausible scale ``S = |E(0)| + l sum_i |f_i| + sum |dW| + 1e-9 F_s l``: the initial
  total energy, what the loads can release over the model length ``l``, the work the prescribed
  motions have done (each step's reaction at the prescribed DOFs times their displacement), and a
  floor from the force scale ``F_s``. This is the stored-energy rule of the stability stress suite
  (``smem_core.bench.stress``), where a factor of 10 separates its stable runs from its blow-ups.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import Param

#: the scene's ``monitor`` section
MONITOR_PARAMS = {
    "every": Param("string", "how often the limits are checked: after every step, at every written frame only "
                   "(a NaN state is still caught at every step), or auto: every step while the checks cost at most "
                   "a tenth of the steps' time, else at the frames", default="auto", choices=("auto", "step", "frame")),
    "energy_factor": Param(
        "json", "stop when the stored energy (kinetic + elastic + coupling) exceeds this many times the plausible "
        "scale |E(0)| + l sum|f| + work of the prescribed motions (l: model length); null: not checked",
        default=10.0, schema={"type": ["number", "null"], "exclusiveMinimum": 0}),
    "max_stretch": Param(
        "json", "stop when the largest principal stretch (largest singular value of F) at a quadrature point "
        "exceeds this; null: not checked", default=10.0, unit="dimensionless",
        schema={"type": ["number", "null"], "exclusiveMinimum": 1}),
    "inversion": Param("boolean", "stop when det F <= 0 at a quadrature point (the model turned inside out)",
                       default=True),
}


@dataclass
class Trip:
    """A limit that a state broke: ``quantity`` (``state``, ``inversion``, ``stretch``, ``energy``) and a sentence."""

    quantity: str
    message: str


class RunMonitor:
    """Checks states of one run against the ``monitor`` limits; keeps the extremes reached.

    system: the :class:`~smem_core.dynamics.MechanicalSystem`; state: the initial state
    (SI units, ``q`` and ``v`` (N, 3)); static: load steps (``t`` is the load factor).
    """

    def __init__(self, system, state, static: bool, limits: dict | None = None):
        lim = {k: p.default for k, p in MONITOR_PARAMS.items()}
        lim.update(limits or {})
        self.every = lim["every"]
        self.energy_factor = lim["energy_factor"]
        self.max_stretch_limit = lim["max_stretch"]
        self.inversion = bool(lim["inversion"])
        self.system = system
        self.static = bool(static)
        self.cd = system.dofs_of(system.fixed)
        self.e_load = float(system.length * np.abs(system.external_force(1.0)).sum())
        self.floor = 1e-9 * float(system.force_scale) * float(system.length)
        q = np.asarray(state.q, dtype=float).reshape(-1)
        v = np.asarray(state.v, dtype=float).reshape(-1)
        e = system.energies(q, v, 0.0 if self.static else 1.0)
        self.e0 = float(e["total"])
        self.work_abs = 0.0
        self.max_stored_ratio = 0.0
        self.max_stretch = 1.0
        self.min_det = 1.0
        self.checks = 0
        self.seconds = 0.0
        self._step_s = 0.0
        self._steps = 0

    def scale(self) -> float:
        """The plausible energy scale S [J] (see the module docs)."""
        return abs(self.e0) + self.e_load + self.work_abs + self.floor

    def per_step(self, step_seconds: float) -> bool:
        """Whether to check after a step that took ``step_seconds`` (not at a frame: frames are always checked)."""
        if self.every != "auto":
            return self.every == "step"
        self._step_s += step_seconds
        self._steps += 1
        if self.checks < 2:  # measure the cost of a check first
            return True
        return self.seconds / self.checks <= 0.1 * self._step_s / self._steps

    def report(self) -> dict:
        """Limits and extremes reached, for ``summary.json``."""
        return {"every": self.every, "energy_factor": self.energy_factor, "max_stretch_limit": self.max_stretch_limit,
                "inversion": self.inversion, "checks": self.checks, "seconds": self.seconds,
                "max_stored_ratio": self.max_stored_ratio, "max_stretch": self.max_stretch, "min_det": self.min_det}

    def add_work(self, prev, new, h: float | None) -> None:
        """Add the work of the prescribed motions over one step (call after every step)."""
        if not self.cd.size:
            return
        import time

        t0 = time.perf_counter()
        try:
            self._add_work(prev, new, h)
        finally:
            self.seconds += time.perf_counter() - t0

    def _add_work(self, prev, new, h) -> None:
        s = self.system
        q = np.asarray(new.q, dtype=float).reshape(-1)
        qp = np.asarray(prev.q, dtype=float).reshape(-1)
        dq = q[self.cd] - qp[self.cd]
        if not np.any(dq) or not np.all(np.isfinite(q)):
            return
        lam = float(new.t) if self.static else 1.0
        r = s.potential_gradient(q, lam)[self.cd]
        if not self.static and h:
            dv = (np.asarray(new.v, dtype=float).reshape(-1) - np.asarray(prev.v, dtype=float).reshape(-1)) / h
            r = r + s.mass_apply(dv)[self.cd]
        self.work_abs += abs(float(r @ dq))

    def check(self, new, exact: bool = False) -> Trip | None:
        """None when the state ``new`` is within every limit, else the first limit it broke.

        exact: also compute the largest stretch at every point (for the report; the limit itself is
        always checked exactly)."""
        import time

        t0 = time.perf_counter()
        try:
            return self._check(new, exact)
        finally:
            self.checks += 1
            self.seconds += time.perf_counter() - t0

    def _check(self, new, exact: bool) -> Trip | None:
        q = np.asarray(new.q, dtype=float).reshape(-1)
        v = np.asarray(new.v, dtype=float).reshape(-1)
        bad = int(np.count_nonzero(~np.isfinite(q)) + np.count_nonzero(~np.isfinite(v)))
        if bad:
            return Trip("state", f"the state became NaN or infinite ({bad} non-finite entries)")
        F = self.system.elastic.state_gradients(q)
        if F.size:
            if not np.all(np.isfinite(F)):
                return Trip("state", "the deformation gradients became NaN or infinite")
            det = np.linalg.det(F)
            self.min_det = min(self.min_det, float(det.min()))
            if self.inversion and det.min() <= 0.0:
                n = int(np.count_nonzero(det <= 0.0))
                return Trip("inversion", f"inversion: det F <= 0 at {n} of {det.size} quadrature points "
                                         f"(smallest {float(det.min()):.3g}); the model turned inside out")
            # the largest principal stretch is sqrt(lambda_max(C)), C = F^T F, with C_ii <= lambda_max <= the largest
            # absolute row sum of C (Gershgorin), a tight bound near the identity and for rotations: the 3x3
            # eigenproblems are solved only at the points whose bound could break the limit (or, when ``exact``,
            # raise the largest stretch seen)
            limit = self.max_stretch_limit
            C = np.einsum("kji,kjl->kil", F, F)
            bound = np.abs(C).sum(axis=2).max(axis=1)
            if exact:
                low = float(np.einsum("kii->ki", C).max())
                self.max_stretch = max(self.max_stretch, float(np.sqrt(max(low, 0.0))))
                cut = max(self.max_stretch ** 2, low)
                if limit is not None:
                    cut = min(cut, limit * limit)
            else:
                cut = np.inf if limit is None else limit * limit
            idx = np.flatnonzero(bound > cut)
            if idx.size:
                stretch = np.sqrt(np.maximum(np.linalg.eigvalsh(C[idx])[:, -1], 0.0))
                smax = float(stretch.max())
                self.max_stretch = max(self.max_stretch, smax)
                if limit is not None and smax > limit:
                    n = int(np.count_nonzero(stretch > limit))
                    return Trip("stretch", f"strain: the largest principal stretch is {smax:.4g} (limit "
                                           f"monitor.max_stretch = {limit:g}) at {n} of {F.shape[0]} quadrature points")
        lam = float(new.t) if self.static else 1.0
        e = self.system.energies(q, v, lam)
        if not all(np.isfinite(float(x)) for x in e.values()):
            return Trip("energy", "the energy became NaN or infinite")
        stored = float(e["kinetic"] + e["elastic"] + e["coupling"])
        S = self.scale()
        self.max_stored_ratio = max(self.max_stored_ratio, stored / S)
        if self.energy_factor is not None and stored > self.energy_factor * S:
            return Trip("energy", f"energy: the stored energy {stored:.4g} J exceeds monitor.energy_factor = "
                                  f"{self.energy_factor:g} x the plausible {S:.4g} J ({stored / S:.3g} x)")
        return None
