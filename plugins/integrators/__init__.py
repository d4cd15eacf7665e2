"""Built-in time integrators and the static solver (docs/design.md section 10.7).

- ``linearly_implicit_euler``: ``(M + h^2 K(q)) v+ = M v - h dV/dq(q)``,
  ``q+ = q + h v+``; one linear solve per step. With a constant stiffness
  (linear materials, terms with constant Hessians) and a constant step the
  factorisation is made once, and the elastic and coupling force is
  ``K (q - q0)`` with the K assembled once (no material kernel per step); with
  a varying one the solve is conjugate gradients preconditioned with the last
  factorisation, refactored when CG stops converging fast
  (:class:`~smem_core.linalg.LaggedSolver`). Dense or sparse factorisation is
  chosen by timing both on the first one (``factorization``: ``measure``).
- ``newton_euler``: backward Euler as the minimisation of
  ``1/(2 h^2) |q+ - q - h v|_M^2 + V(q+)``, Newton's method on PSD-projected
  Hessians with a backtracking line search, to a relative tolerance. Newton starts
  at the predictor ``q + h v``; where the scene's terms bound steps (contact) it is cut to the
  collision-free fraction of the way from q, and replaced by q where the residual is smaller there
  (both counted in ``predictor_truncations``); where it inverts points (the energy is +inf or not
  finite there) it starts at ``q`` instead (counted in ``predictor_fallbacks``).
- ``quasi_static``: equilibrium ``min V(q)`` with the loads applied in
  ``steps`` increments, each solved by the same Newton iteration.

Prescribed control points are eliminated: their positions at the end of the
step are known, so the unknowns are the free DOFs only.
"""
import numpy as np
import scipy.sparse as sp

from smem_core import hookimpl
from smem_core.energies.elastic import MaterialDomainError
from smem_core.errors import SmemError
from smem_core.linalg import (CachedSolver, LaggedSolver, SingularMatrixError, factorize, factorize_cheapest,
                              solve_at_rounding_floor)
from smem_core.params import Param
from smem_core.stages import Integrator
from smem_core.stages.integrator import State, StepError

_DT = Param("number", "time step", default=0.01, unit="s", exclusive_minimum=0)
_PROJECT = Param("boolean", "where the exact Hessian is not positive definite (or gives no descent), use the one "
                 "with each point's tangent projected onto the PSD cone (robust far from equilibrium); "
                 "false: always the exact Hessian", default=True)

_INVERTED = ("reduce dt, use more steps, or stiffen the material or the pins "
             "(an inverted point has det F <= 0, where the material is undefined)")


def _fixed_dofs(system) -> np.ndarray:
    return system.dofs_of(system.fixed)


def _finite_or_fail(step: int, q: np.ndarray, v: np.ndarray | None = None) -> None:
    if not np.all(np.isfinite(q)) or (v is not None and not np.all(np.isfinite(v))):
        raise StepError(step, "the state became NaN or infinite",
                        "reduce dt, stiffen the pins or the material, or check the loads")


class LinearlyImplicitEuler(Integrator):
    """Linearly implicit backward Euler: one linear solve per step."""

    type = "linearly_implicit_euler"
    params = {
        "dt": _DT,
        "solver": Param(
            "string",
            "auto: factor once for a constant stiffness, else lagged; direct: factor every new matrix; "
            "lagged: conjugate gradients preconditioned with the last factorisation",
            default="auto", choices=("auto", "direct", "lagged"),
        ),
        "factorization": Param(
            "string",
            "how M + dt^2 K is factored: measure: on the first factorisation time a dense (LAPACK) and a sparse "
            "one (CHOLMOD where scikit-sparse is installed, else SuperLU) and keep the cheaper over the "
            "factorisation's life (its assembly, factorisation and expected solves; recorded in the integrator's "
            "info as solver_choice); dense; sparse",
            default="measure", choices=("measure", "dense", "sparse"),
        ),
        "cg_iterations": Param("integer", "lagged solver: CG iterations after which the matrix is refactored",
                               default=30, minimum=1),
        "cg_tolerance": Param("number", "lagged solver: relative residual of CG", default=1e-10,
                              exclusive_minimum=0, maximum=1e-3),
    }

    def _mode(self, system) -> str:
        mode = self.config["solver"]
        if mode == "auto":
            return "direct" if system.constant_hessian else "lagged"
        return mode

    def setup(self, system, steps: int) -> None:
        super().setup(system, steps)
        for i, term in enumerate(system.terms.terms):
            if type(term).bounds_steps:
                raise SmemError(
                    f'$.terms[{i}]: term "{term.type}" bounds the steps a solver may take (e.g. a contact barrier '
                    "with collision detection), and the linearly implicit Euler takes its one step whole: use "
                    '"newton_euler" (or "quasi_static"), or a penalty term')

    def step(self, system, state: State, dt: float | None = None) -> State:
        h = float(self.config["dt"] if dt is None else dt)
        ws = self.workspace(system).data
        n = system.n_dofs
        fd, cd = system.free_dofs, _fixed_dofs(system)
        q = np.asarray(state.q, dtype=float).reshape(-1)
        v = np.asarray(state.v, dtype=float).reshape(-1)
        k1 = state.step + 1
        t1 = k1 * h if dt is None else state.t + h  # a whole number of config steps: no drift
        constant = system.constant_hessian
        mode = self._mode(system)
        system.begin_step(q, v, state.t, h)
        Qc = vc = None
        if cd.size:
            Qc, _ = system.prescribed(t1)
            Qc = Qc.reshape(-1)
            vc = (Qc - q[cd]) / h
        try:
            if constant:
                # K (q - q0) with the K assembled once: no F, material kernel or G^T P per step
                b = system.mass_apply(v)[fd] - h * system.linear_gradient_free(q)
                T = None if mode == "direct" else system.tangents(q)
            else:
                system.linearise(q, 2)  # psi, P and dP/dF in one launch for this step
                b = (system.mass_apply(v) - h * system.potential_gradient(q))[fd]
                T = system.tangents(q)
        except MaterialDomainError as exc:
            raise StepError(k1, str(exc), _INVERTED) from None
        if vc is not None and np.any(vc):
            u = np.zeros(n)
            u[cd] = vc
            b = b - (system.linear_apply_free(u, 1.0, h * h) if constant
                     else system.apply_full(q, u, 1.0, h * h, tangents=T)[fd])
        try:
            if mode == "direct":
                x = self._direct(system, ws, q, h, b, constant)
            else:
                x = self._lagged(system, ws, q, h, b, T)
        except SingularMatrixError as exc:
            raise StepError(k1, f"the step's matrix M + dt^2 K cannot be factored: {exc}",
                            "reduce dt, or check that every part has mass (density > 0) and that the "
                            "material is not inverted") from None
        v1 = np.zeros(n)
        v1[fd] = x
        q1 = q + h * v1
        if cd.size:
            v1[cd] = vc
            q1[cd] = Qc
        _finite_or_fail(k1, q1, v1)
        if not constant:
            system.linearise(q1, 2)  # the next step's material evaluation, done now
        # a step that inverts a point (or leaves a term's domain) fails here, before its state is written
        bad = system.invalid(q1, elastic=not constant) if not constant or system.terms else None
        if bad is not None:
            raise StepError(k1, f"the step left the admissible states: {bad}", _INVERTED)
        return State(q=q1.reshape(-1, 3), v=v1.reshape(-1, 3), t=t1, step=k1)

    def _direct(self, system, ws, q, h, b, constant):
        info = ws.setdefault("info", {"factorizations": 0, "solves": 0})
        kept = ws.get("direct")
        if constant and kept is not None and kept[0] == h:
            f = kept[1]  # the constant matrix of this dt, factored before
        else:
            fmt = self.config["factorization"]
            choice = ws.get("solver_choice")

            def assemble(fm):
                return system.matrix_free(q, 1.0, h * h, fmt=fm)

            if fmt == "measure" and choice is None:
                # a constant matrix is solved with for the rest of the run, a varying one once
                life = max(int(ws.get("steps") or 1) - int(info["solves"]), 1) if constant else 1
                f, choice = factorize_cheapest(assemble, b, solves_per_factorization=life, spd="try",
                                               what="M + dt^2 K")
                ws["solver_choice"] = info["solver_choice"] = choice
            else:
                fm = choice["chosen"] if fmt == "measure" else fmt
                f = factorize(assemble(fm), spd="try", method=fm, what="M + dt^2 K")
            info["factorizations"] += 1
            ws["direct"] = (h, f) if constant else None
        info["solves"] += 1
        info["solver"] = f.kind
        return f.solve(b)

    def _lagged(self, system, ws, q, h, b, T):
        solver = ws.get("lagged")
        if solver is None:
            solver = ws["lagged"] = LaggedSolver(max_iterations=int(self.config["cg_iterations"]),
                                                 rtol=float(self.config["cg_tolerance"]), spd="try",
                                                 method=self.config["factorization"], what="M + dt^2 K")
        n = system.n_dofs
        fd = system.free_dofs

        def apply(xf):
            u = np.zeros(n)
            u[fd] = xf
            return system.apply_full(q, u, 1.0, h * h, tangents=T)[fd]

        x = solver.solve(apply, b, lambda fmt=None: system.matrix_free(q, 1.0, h * h, fmt=fmt))
        info = ws.setdefault("info", {})
        info.update(factorizations=solver.factorizations, cg_iterations=solver.iterations,
                    last_cg_iterations=solver.last_iterations, refactored=solver.last_refactored,
                    solver=solver.factor.kind if solver.factor else None)
        if solver.choice is not None:
            info["solver_choice"] = solver.choice
        info["solves"] = info.get("solves", 0) + 1
        return x


# ---------------------------------------------------------------------- Newton
def _residual_noise(gradient, x, fd, gf) -> float:
    """The round-off of the residual at x [N]: how much it changes when the free DOFs move by a few units in
    their last place (the true change, stiffness times 1e-16 of the positions, is far smaller). Cancellation
    in F = I + G Pi u and in the forces G^T P makes it grow with the conditioning of the fits (the teapot:
    3e-8 N, 30 times 1e-12 of its force scale), so no fixed fraction of a force scale bounds it."""
    y = x.copy()
    y[fd] = x[fd] + 4.0 * np.spacing(np.abs(x[fd]) + np.finfo(float).tiny) * np.where(np.arange(fd.size) % 2, 1.0, -1.0)
    try:
        g2, _ = gradient(y)
    except MaterialDomainError:
        return 0.0
    return float(np.linalg.norm(g2[fd] - gf))


def _solve_or_at_floor(solver, H, gf, what: str) -> tuple[np.ndarray, int]:
    """``(-H^-1 gf, 0)`` by the cached Cholesky solver, or where its factorisation fails ``(d, 1)`` from the
    rounding-floor solve: round-off at the matrix's floor (motions no term resists and no load drives, e.g.
    fits that cancel in the blend) is solved, a truly free motion under load is still refused (by the floor
    solve's residual: :func:`smem_core.linalg.solve_at_rounding_floor`)."""
    try:
        return -solver.solve(H, gf), 0
    except SingularMatrixError as exc:
        try:
            return -solve_at_rounding_floor(H, gf, what=what), 1
        except SingularMatrixError:
            raise exc from None


def _newton(system, x, fd, objective, gradient, hessian, *, tol, max_iter, step, what, singular_advice,
            line_search=True, project_fallback=True, step_bound=None):
    """Minimise ``objective`` over the free DOFs ``fd`` of x (others held), from x.

    gradient(x) -> (g full (3N,), scale): scale is the size of the terms summed in g
    (for the round-off floor). hessian(x, project) -> reduced matrix, with the points'
    tangents PSD-projected when ``project``. With ``project_fallback`` the exact Hessian
    is tried first and the projected one used only where the exact one is not positive
    definite or gives no descent: projecting everywhere turns Newton linear once points
    are compressed (their tangents are indefinite). ``step_bound(x, dx)``: the largest admissible
    fraction of a step dx (full DOFs) from x, where the line search starts (None: 1).
    Returns ``(x, info)``.
    """
    solver = CachedSolver(spd=True, what=f"the Hessian of {what}")
    projected_solver = CachedSolver(spd=True, what=f"the projected Hessian of {what}")
    projected_iterations = 0
    floor_solves = 0
    residuals = []
    try:
        g, scale = gradient(x)
    except MaterialDomainError as exc:
        raise StepError(step, f"{what}: {exc}", _INVERTED) from None
    gf = g[fd]
    r0 = float(np.linalg.norm(gf))
    ref = r0  # relative to the residual at the start of the step
    floor = 1e-12 * system.force_scale  # forces this small are round-off of the stresses
    e_floor = 1e-12 * system.force_scale * system.length
    noise = None  # the measured round-off of the residual, once Newton stagnates
    residuals.append(r0)
    f = objective(x)
    it = 0
    while True:
        r = residuals[-1]
        if r <= tol * ref or r <= 1e-13 * scale or r <= floor:
            break
        if it >= 2 and r > 0.5 * residuals[-2]:
            if r <= 1e-10 * scale:
                break  # stagnated within a few digits of the round-off of the forces: as converged as it gets
            if noise is None:
                noise = _residual_noise(gradient, x, fd, gf)
            if r <= 10.0 * noise:
                break  # stagnated at the measured round-off of the residual
        if it >= max_iter:
            raise StepError(step, f"{what}: Newton did not converge in {max_iter} iterations (relative residual "
                            f"{r / ref:.3g}, tolerance {tol:g})",
                            "reduce dt (or use more load steps), raise max_iterations, or loosen the tolerance")
        try:
            d = None
            try:
                d, at_floor = _solve_or_at_floor(solver, hessian(x, False), gf, f"the Hessian of {what}")
                floor_solves += at_floor
            except SingularMatrixError:
                if not project_fallback:
                    raise
            if d is not None and not float(gf @ d) < 0:
                d = None  # the exact Hessian is indefinite along its own step
            if d is None:
                if not project_fallback:
                    raise SingularMatrixError(f"the Hessian of {what} gives no descent direction (indefinite)")
                d, at_floor = _solve_or_at_floor(projected_solver, hessian(x, True), gf,
                                                 f"the projected Hessian of {what}")
                floor_solves += at_floor
                projected_iterations += 1
        except SingularMatrixError as exc:
            raise StepError(step, f"{what}: {exc}", singular_advice) from None
        except MaterialDomainError as exc:
            raise StepError(step, f"{what}: {exc}", _INVERTED) from None
        slope = float(gf @ d)
        alpha = 1.0
        if step_bound is not None:  # the collision-free fraction of the step
            dfull = np.zeros_like(x)
            dfull[fd] = d
            alpha = min(1.0, float(step_bound(x, dfull)))
        if not alpha > 0:
            raise StepError(step, f"{what}: the energy terms allow no step along the Newton direction",
                            "reduce dt or use more load steps (the surfaces may already touch)")
        accepted = False
        for _ in range(40):
            xt = x.copy()
            xt[fd] += alpha * d
            ft = objective(xt)
            if np.isfinite(ft) and (ft <= f + 1e-4 * alpha * slope
                                    or abs(ft - f) <= 1e-12 * abs(f) + e_floor or not line_search):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            raise StepError(step, f"{what}: the line search found no decrease (residual {r:.3g})",
                            "reduce dt or use more load steps; " + _INVERTED)
        x, f = xt, ft
        try:
            g, scale = gradient(x)
        except MaterialDomainError as exc:
            raise StepError(step, f"{what}: {exc}", _INVERTED) from None
        gf = g[fd]
        residuals.append(float(np.linalg.norm(gf)))
        it += 1
    return x, {"iterations": it, "residuals": residuals,
               "factorizations": solver.factorizations + projected_solver.factorizations,
               "projected_iterations": projected_iterations, "floor_solves": floor_solves,
               "solver": solver.kind or projected_solver.kind}


class NewtonEuler(Integrator):
    """Backward Euler solved by Newton's method with a line search, to a tolerance."""

    type = "newton_euler"
    params = {
        "dt": _DT,
        "tolerance": Param("number", "relative residual at which Newton stops", default=1e-8, exclusive_minimum=0),
        "max_iterations": Param("integer", "Newton iterations per step before reporting failure", default=50, minimum=1),
        "project_hessian": _PROJECT,
    }

    def step(self, system, state: State, dt: float | None = None) -> State:
        h = float(self.config["dt"] if dt is None else dt)
        ws = self.workspace(system).data
        fd, cd = system.free_dofs, _fixed_dofs(system)
        q = np.asarray(state.q, dtype=float).reshape(-1)
        v = np.asarray(state.v, dtype=float).reshape(-1)
        k1 = state.step + 1
        t1 = k1 * h if dt is None else state.t + h  # a whole number of config steps: no drift
        system.begin_step(q, v, state.t, h)
        pred = q + h * v
        x = pred.copy()
        if cd.size:
            Qc, _ = system.prescribed(t1)
            x[cd] = Qc.reshape(-1)
        project = bool(self.config["project_hessian"])
        ih2 = 1.0 / (h * h)

        def objective(y):
            d = y - pred
            return 0.5 * ih2 * float(d @ system.mass_apply(d)) + system.potential(y)

        def gradient(y):
            system.linearise(y, 1)
            inert = ih2 * system.mass_apply(y - pred)
            pot = system.potential_gradient(y)
            return inert + pot, float(np.linalg.norm(inert[fd]) + np.linalg.norm(pot[fd])
                                      + np.linalg.norm(system.external_force()[fd]))

        truncated = False
        if system.terms.bounds_steps:
            # energy terms that bound steps (contact): the predictor only as far as the way from q to it is free
            # (a predictor past a thin obstacle is no start), and q instead where its residual is smaller (a
            # predictor at round-off from touching has a barrier force of 1e13 N there, whose own round-off ends
            # Newton early)
            start = q.copy()
            if cd.size:
                start[cd] = Qc.reshape(-1)
            a = float(system.max_step(start, x - start))
            if a < 1.0:
                x, truncated = start + max(a, 0.0) * (x - start), True
            # the residuals compared only where the terms act at the predictor (none in free flight)
            if _valid_start(system, x) and system.terms.value(x) > 0.0 and _valid_start(system, start) and \
                    np.linalg.norm(gradient(start)[0][fd]) < np.linalg.norm(gradient(x)[0][fd]):
                x, truncated = start, True
        fallback = not _valid_start(system, x)  # a repeat at the same x reuses the materials' evaluation
        if fallback:
            # the predictor q + dt v inverts points (energy +inf there): start from the previous
            # positions, which the last step left valid, the prescribed DOFs where they go
            x = q.copy()
            if cd.size:
                x[cd] = Qc.reshape(-1)
            if not _valid_start(system, x):
                raise StepError(k1, "backward Euler: both the predictor q + dt v and the previous positions q "
                                "(with the prescribed points moved) are outside the material's domain "
                                "(det F <= 0 or a non-finite energy): no valid start for Newton", _INVERTED)
        totals = _totals(ws)
        totals["predictor_fallbacks"] = totals.get("predictor_fallbacks", 0) + int(fallback)
        totals["last_predictor_fallback"] = fallback
        totals["predictor_truncations"] = totals.get("predictor_truncations", 0) + int(truncated)
        x, info = _newton(system, x, fd, objective, gradient, lambda y, p: system.matrix_free(y, ih2, 1.0, p),
                          tol=float(self.config["tolerance"]), max_iter=int(self.config["max_iterations"]), step=k1,
                          what="backward Euler", project_fallback=project, step_bound=system.max_step,
                          singular_advice="reduce dt, or set project_hessian to true (an indefinite Hessian)")
        v1 = (x - q) / h
        _finite_or_fail(k1, x, v1)
        _record(ws, info)
        return State(q=x.reshape(-1, 3), v=v1.reshape(-1, 3), t=t1, step=k1)


def _valid_start(system, x: np.ndarray) -> bool:
    """Whether Newton can start at x: finite, every point in its material's domain with a finite psi and P,
    every energy term in its domain (the material evaluation is kept: the first gradient reuses it)."""
    return system.invalid(x) is None


def _totals(ws: dict) -> dict:
    """The run's counters in the workspace (what :meth:`Integrator.info` reports)."""
    return ws.setdefault("info", {"newton_iterations": 0, "factorizations": 0})


def _record(ws: dict, info: dict) -> None:
    total = _totals(ws)
    total["newton_iterations"] += info["iterations"]
    total["factorizations"] += info["factorizations"]
    total["last_iterations"] = info["iterations"]
    total["last_residuals"] = info["residuals"]
    total["solver"] = info["solver"]


class QuasiStatic(Integrator):
    """Static equilibrium, the load applied in ``steps`` increments."""

    type = "quasi_static"
    static = True
    params = {
        "tolerance": Param("number", "relative residual at which Newton stops", default=1e-10, exclusive_minimum=0),
        "max_iterations": Param("integer", "Newton iterations per load step", default=50, minimum=1),
        "project_hessian": _PROJECT,
    }

    def setup(self, system, steps: int) -> None:
        super().setup(system, steps)
        if int(steps) < 1:
            raise SmemError("$.steps: a quasi-static solve needs at least one load step")
        free = system.free_rigid_modes()
        if free:
            raise SmemError(
                f"$.boundary_conditions: the static problem is singular: the pins leave {free} rigid motion"
                f"{'s' if free > 1 else ''} of the model free (a static solve has no inertia to hold it); "
                "pin more control points (e.g. a whole end face), or use a dynamic integrator")
        if system.kappa == 0:
            _refuse_unheld_motions(system)

    def step(self, system, state: State, dt: float | None = None) -> State:
        ws = self.workspace(system).data
        steps = int(ws.get("steps") or 0)
        if steps < 1:
            raise SmemError('integrator "quasi_static": call setup(system, steps) before step')
        fd, cd = system.free_dofs, _fixed_dofs(system)
        k1 = state.step + 1
        lam = min(k1 / steps, 1.0)
        x = np.asarray(state.q, dtype=float).reshape(-1).copy()
        system.begin_step(x, np.zeros_like(x), state.t, None, t_end=lam)
        if cd.size:
            Qc, _ = system.prescribed(lam)
            x[cd] = Qc.reshape(-1)
        project = bool(self.config["project_hessian"])
        if not _valid_start(system, x):
            raise StepError(k1, f"load step {k1} of {steps}: the start of the load step is not admissible "
                            f"({system.invalid(x)})", "use more load steps; " + _INVERTED)

        def gradient(y):
            system.linearise(y, 1)
            g = system.potential_gradient(y, lam)
            f = system.external_force(lam)[fd]
            return g, float(np.linalg.norm(g[fd] + f) + np.linalg.norm(f))

        x, info = _newton(system, x, fd, lambda y: system.potential(y, lam), gradient,
                          lambda y, p: system.matrix_free(y, 0.0, 1.0, p), project_fallback=project,
                          tol=float(self.config["tolerance"]), max_iter=int(self.config["max_iterations"]), step=k1,
                          what=f"load step {k1} of {steps}", step_bound=system.max_step,
                          singular_advice="pin the model so that no rigid motion is left free (a static solve has "
                                          "no inertia to hold it), use more load steps, or set project_hessian")
        _finite_or_fail(k1, x)
        _record(ws, info)
        return State(q=x.reshape(-1, 3), v=np.zeros_like(x).reshape(-1, 3), t=lam, step=k1)


def _refuse_unheld_motions(system) -> None:
    """With ``coupling.kappa`` 0 only the fits (Pi) and the held parts' error term give the free control points
    stiffness; a motion that neither sees makes every static solve singular. Checked by the rank of both on the
    free control points (dense SVD: paid only for this unusual setting)."""
    free = np.asarray(system.free)
    Pi = system.disc.Pi
    Pi = (Pi.toarray() if sp.issparse(Pi) else np.asarray(Pi))[:, free]
    Eg = system.E_gamma[free][:, free].toarray()
    seen = int(np.linalg.matrix_rank(np.vstack([Pi, Eg])))
    if seen < free.size:
        raise SmemError(
            f"$.coupling.kappa: 0, but the fits and the held parts' error term see only {seen} of the {free.size} "
            "free control-point motions per coordinate; a static solve has no stiffness for the others (the error "
            "term is what holds them). Set coupling.kappa > 0 (default 1), or use a dynamic integrator "
            "(coupling.kappa_mass gives them mass)")


INTEGRATORS = (LinearlyImplicitEuler, NewtonEuler, QuasiStatic)


@hookimpl
def smem_register(registry):
    for cls in INTEGRATORS:
        registry.add_integrator(cls)
