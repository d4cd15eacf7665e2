"""The mechanics of a benchmark configuration: static deflection, reaction force, frequencies, twist energy, steps.

Built from the configuration's kinematic model through the same path as
``smem run`` (:func:`smem_core.simulation.build_system`, so the coupling,
units, materials, loads and conditions of the scene apply), timed as
``discretisation`` and ``system``. The measures:

- ``tip_deflection`` [m]: ``-u_y`` at the centre of the free end ``(L, 0, 0)``
  of a beam along x, evaluated with the deformation map. A scene whose
  integrator is static (``quasi_static``) is solved with it, all its load
  steps (timed ``static_solve``); any other scene by one linear solve
  ``K u = f`` at the rest state (small strain).
- ``end_deflection`` [m]: the area mean over the free end face of the displacement along the gravity
  (the surface samples of the flat parts free of the pin farthest from it, and of those in their plane),
  solved like ``tip_deflection``; for any cantilever whatever its section or the curve of its axis (the
  curved-model study's measure, and the curved FEM peer's).
- ``first_frequency``, ``second_frequency``, ``third_frequency`` [Hz]: the three lowest roots of
  ``det(K - omega^2 M) = 0`` on the free DOFs at the rest state, from one shift-invert Lanczos solve
  (``eigsh`` about 0 with k = 3, on a dense Cholesky or sparse LU factor of K; timed ``eigen_solve``) shared
  by the three measures. The error term's mass is part of M; a cantilever's bending pair is two of them.
- ``reaction_force`` [N]: after the scene's static solve, the force that the conditions which moved their
  control points (a plate pressed into the model) exert on the body along their mean displacement:
  ``sum dV/dq`` over those control points, projected on it (the generalised force conjugate to the plate's
  translation; positive where the plate pushes along its motion). None for a scene whose integrator is not static.
- ``twist_energy`` [J]: the potential energy after the scene's static solve
  (a prescribed end rotation, no loads), to compare with Saint-Venant
  torsion; None for a scene whose integrator is not static.
- steps: :meth:`Mechanics.step` advances the scene's (dynamic) integrator one step.

BLAS threads inside the solves: ``SMEM_BLAS_THREADS`` as in ``smem run`` (the
harness sets it from the suite's ``blas_threads``).
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..dynamics.time_loop import run_steps
from ..errors import SmemError
from ..linalg import FLOOR_SHIFT
from .references import Cantilever

#: the modal measures, lowest first (one eigen solve gives all three)
FREQUENCIES = ("first_frequency", "second_frequency", "third_frequency")


class Mechanics:
    """A configuration's mechanical system and what the measures ask of it (see the module docs).

    scene: the loaded :class:`~smem_core.scene.Scene` (defaults filled); kin: its kinematic model."""

    def __init__(self, scene, kin):
        from ..dynamics.discretisation import Discretisation
        from ..simulation import LENGTH_UNITS, build_system

        self.scene = scene
        self.kin = kin
        self.seconds: dict[str, float] = {}
        t0 = time.perf_counter()
        disc = Discretisation.from_kinematic_model(kin)
        self.seconds["discretisation"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.system, _ = build_system(scene, disc)
        self.seconds["system"] = time.perf_counter() - t0
        self.unit = LENGTH_UNITS[scene.get("length_unit")]
        cfg = scene.get("integrator")
        self.integrator = scene.stage("integrator") if cfg is not None else None
        self._values: dict = {}
        self._state = None
        self.measure_seconds: dict[str, float] = {}

    # ------------------------------------------------------------------ helpers
    def _threads(self):
        from ..linalg import blas_threads
        from ..simulation import _blas_threads_setting

        return blas_threads(_blas_threads_setting())

    def _static_state(self):
        """Control points (N, 3) [m] of the static solution (see the module docs)."""
        sysm = self.system
        t0 = time.perf_counter()
        with self._threads():
            if self.integrator is not None and self.integrator.static:
                steps = max(int(self.scene.get("steps")), 1)
                self.integrator.setup(sysm, steps)
                q = run_steps(self.integrator, sysm, self.integrator.initial_state(sysm), steps).state.q
            else:
                q0 = sysm.q0.reshape(-1)
                K = sysm.stiffness_free(q0)
                f = -sysm.potential_gradient(q0)[sysm.free_dofs]
                u = scipy.linalg.solve(K, f, assume_a="pos") if isinstance(K, np.ndarray) else spla.spsolve(
                    sp.csc_matrix(K), f)
                q = sysm.q0.copy().reshape(-1)
                q[sysm.free_dofs] += u
                q = q.reshape(-1, 3)
        self.measure_seconds["static_solve"] = time.perf_counter() - t0
        return q

    def values(self, name: str) -> dict:
        """The values of one measure (computed once per configuration build)."""
        if name in self._values:
            return self._values[name]
        if name == "tip_deflection":
            beam = Cantilever.from_scene(self.scene.data)
            q = self._static_state()
            tip = np.array([[beam.length, 0.0, 0.0]]) / self.unit  # rest position, model units (y = 0)
            x = self.kin.deform(q / self.unit, tip) * self.unit
            out = {"tip_deflection": float(-x[0, 1])}
        elif name == "end_deflection":
            q = self._static_state()
            out = {"end_deflection": self._end_deflection(q)}
        elif name in FREQUENCIES:
            out = dict(zip(FREQUENCIES, self._frequencies(len(FREQUENCIES))))
            for key in FREQUENCIES:  # one solve for the three measures
                self._values[key] = out
        elif name == "reaction_force":
            if self.integrator is None or not self.integrator.static:
                out = {"reaction_force": None}
            else:
                out = {"reaction_force": self._reaction_force(self._static_state())}
        elif name == "twist_energy":
            if self.integrator is None or not self.integrator.static:
                out = {"twist_energy": None}
            else:
                q = self._static_state()
                out = {"twist_energy": float(self.system.potential(q.reshape(-1), 1.0))}
        elif name == "steps":
            out = {}
        else:
            raise SmemError(f"mechanics: no measure {name!r}")
        self._values[name] = out
        return out

    def _end_deflection(self, q: np.ndarray) -> float:
        """Area mean [m] over the free end face of the displacement along the gravity, from the surface ``J q``.

        The free end face: the flat parts holding no pinned control point, the one farthest from the pinned
        control points, and those in its plane (a cantilever's end cap, whatever the beam's shape; the caps of
        a cylinder along z, of a torus arc at its far azimuth). The direction: the scene's gravity (summed;
        -y without one)."""
        kin = self.kin
        q0 = kin.q0
        counts = [len(s.points) for s in kin.samples]
        offsets = kin.model.offsets()
        fixed = np.ones(3 * kin.n_control_points, dtype=bool)
        fixed[np.asarray(self.system.free_dofs)] = False
        held = fixed.reshape(-1, 3).any(axis=1)
        if not held.any():
            raise SmemError("end_deflection: no control point is pinned; the measure needs a clamped cantilever "
                            "(a pin condition on one end)")
        from ..kinematics.rest import _plane_normal

        size = float(np.linalg.norm(np.ptp(q0, axis=0)))
        planes = []  # (part, unit normal, offset, centroid) of the flat parts holding no pinned control point
        for i, part in enumerate(kin.model.parts):
            n = None if held[offsets[i]:offsets[i + 1]].any() else _plane_normal(part, size)
            if n is not None:
                c = q0[offsets[i]:offsets[i + 1]].mean(axis=0)
                planes.append((i, n, float(n @ c), c))
        if not planes:
            raise SmemError("end_deflection: the model has no flat part free of the pin; the measure needs a flat "
                            "free end face (a cap)")
        root = q0[held].mean(axis=0)
        far = max(planes, key=lambda p: float(np.linalg.norm(p[3] - root)))
        face = [i for i, n, d, _ in planes if abs(abs(float(n @ far[1])) - 1.0) <= 1e-9
                and abs(float(far[1] @ q0[offsets[i]:offsets[i + 1]].mean(axis=0)) - far[2]) <= 1e-9 * size]
        on = np.isin(np.repeat(np.arange(len(counts)), counts), face)
        down = np.zeros(3)
        for load in self.scene.data.get("loads") or []:
            if load.get("type") == "gravity":
                down += np.asarray(load["acceleration"], dtype=float)
        down = down / np.linalg.norm(down) if np.linalg.norm(down) > 0 else np.array([0.0, -1.0, 0.0])
        a = kin.sample_areas()[on]
        u = (kin.sample_basis() @ (q / self.unit - q0))[on] * self.unit
        return float((a @ (u @ down)) / a.sum())

    def _reaction_force(self, q: np.ndarray) -> float:
        """The force [N] of the moved held control points on the body along their mean displacement (module docs)."""
        sysm = self.system
        fixed = np.asarray(sysm.fixed)
        d = q[fixed] - sysm.q0[fixed]
        moved = np.linalg.norm(d, axis=1) > 1e-12 * max(float(sysm.length), 1e-300)
        if not moved.any():
            raise SmemError("reaction_force: no held control point moves in the static solve; the measure needs a "
                            "condition that moves its control points (e.g. prescribed_translation)")
        direction = d[moved].mean(axis=0)
        direction /= np.linalg.norm(direction)
        g = sysm.potential_gradient(q.reshape(-1), 1.0).reshape(-1, 3)
        return float(g[fixed[moved]].sum(axis=0) @ direction)

    def _frequencies(self, count: int) -> list[float]:
        """The ``count`` lowest eigenfrequencies [Hz], ascending (shift-invert Lanczos about 0)."""
        sysm = self.system
        q0 = sysm.q0.reshape(-1)
        t0 = time.perf_counter()
        with self._threads():
            K = sysm.stiffness_free(q0)
            M = sysm.matrix_free(q0, 1.0, 0.0)
            try:
                if isinstance(K, np.ndarray):  # shift-invert Lanczos on a dense Cholesky factor of K
                    factor = scipy.linalg.cho_factor(K)
                    inv = spla.LinearOperator(K.shape, matvec=lambda x: scipy.linalg.cho_solve(factor, x),
                                              dtype=float)
                    lam = spla.eigsh(K, k=count, M=M, sigma=0.0, which="LM", OPinv=inv, return_eigenvectors=False)
                else:
                    lam = spla.eigsh(sp.csc_matrix(K), k=count, M=sp.csc_matrix(M), sigma=0.0, which="LM",
                                     return_eigenvectors=False)
            except (spla.ArpackNoConvergence, spla.ArpackError, np.linalg.LinAlgError) as exc:
                lam = _dense_lowest(K, M, count, exc)
        self.measure_seconds["eigen_solve"] = time.perf_counter() - t0
        lam = np.sort(lam)
        if lam[0] <= 0:
            raise SmemError(f"first_frequency: the stiffness has a non-positive eigenvalue ({lam[0]:.3g}); the model is "
                            "not held (check the boundary conditions)")
        return [math.sqrt(float(v)) / (2.0 * math.pi) for v in lam]

    # ------------------------------------------------------------------ time steps
    @property
    def steps_in_time(self) -> bool:
        """Whether the scene's integrator steps in time (not a static solver)."""
        return self.integrator is not None and not self.integrator.static

    def reset(self) -> None:
        if self.integrator is None:
            raise SmemError("steps: the scene has no integrator; add one to time steps")
        self.integrator.setup(self.system, 1 << 30)
        self._state = self.integrator.initial_state(self.system)

    def step(self) -> None:
        with self._threads():
            self._state = run_steps(self.integrator, self.system, self._state, self._state.step + 1).state
        if not self._state.is_finite():
            raise SmemError(f"steps: the state became NaN at step {self._state.step}; reduce dt")

    def info(self) -> dict:
        return self.integrator.info(self.system) if self.integrator is not None else {}


#: free DOFs up to which a failed Lanczos solve is redone densely
DENSE_EIGEN_LIMIT = 6000


def _dense_lowest(K, M, count: int, failure: Exception) -> np.ndarray:
    """The ``count`` lowest eigenvalues of ``K x = lam M x`` by a dense solve of ``M x = mu K x`` (its largest
    ``mu = 1 / lam``; needs K positive definite, not M), where shift-invert Lanczos failed (``failure``): ARPACK
    does not converge when M is nearly singular (the paper's formulation on a ball: measured)."""
    n = K.shape[0]
    if n > DENSE_EIGEN_LIMIT:
        raise SmemError(f"first_frequency: the eigen solve failed ({failure}) and {n} free DOFs are too many for the "
                        f"dense fallback (up to {DENSE_EIGEN_LIMIT})") from None
    Kd = K if isinstance(K, np.ndarray) else K.toarray()
    Md = M if isinstance(M, np.ndarray) else M.toarray()

    def largest_mu(shift: float) -> np.ndarray:
        Ks = Kd + shift * np.eye(n) if shift else Kd
        return scipy.linalg.eigh(Md, Ks, eigvals_only=True, subset_by_index=[n - count, n - 1])

    try:
        mu = largest_mu(0.0)
    except np.linalg.LinAlgError:
        # K at its rounding floor (motions that neither the stiffness nor the mass sees, as in the static solve's
        # linalg.solve_at_rounding_floor) or a model that is not held. Shifted by delta, a mode of the model
        # moves a little with the shift (it mixes in those motions; on the squeezed ball at 8 x 2, where the
        # unshifted solve works, the first frequency moves by +0.07 % at 1e-14 of the diagonal and +0.31 % at
        # 1e-13), so the smallest shift the factorisation takes is used, at delta and 2 delta, and
        # 2 lam(delta) - lam(2 delta) removes the first-order part; a mode the shift makes (a free motion,
        # lam = delta / m) doubles instead
        scale = float(np.max(np.abs(np.diag(Kd))))
        lam1 = lam2 = None
        for relative in (1e-15, 1e-14, FLOOR_SHIFT):
            try:
                lam1, lam2 = 1.0 / largest_mu(relative * scale), 1.0 / largest_mu(2.0 * relative * scale)
                break
            except np.linalg.LinAlgError:
                continue
        if lam1 is None or not np.all(np.abs(lam2 - lam1) <= 1e-2 * np.abs(lam1)):
            raise SmemError("first_frequency: the stiffness is not positive definite; the model is not held (check "
                            f"the boundary conditions); the Lanczos solve had failed too ({failure})") from None
        mu = 1.0 / (2.0 * lam1 - lam2)
    mu = mu[mu > 0]
    if mu.size < count:
        raise SmemError(f"first_frequency: fewer than {count} positive eigenvalues of the free system")
    return 1.0 / mu


def prepare(scene, kin) -> Mechanics:
    """The :class:`Mechanics` of a loaded scene and its kinematic model."""
    return Mechanics(scene, kin)
