"""The mechanical system of one scene: mass, energies, loads and constraints (docs/design.md section 10).

With control points ``Q`` (N, 3) (flat ``q = Q.reshape(-1)``), all in metres:

- kinetic energy ``T = 1/2 v^T M_rho v + mu_E eps(v)``, so the mass matrix is
  ``M = (M_rho + 2 E_mu) (x) I3`` with ``M_rho = Pi^T (sum_k rho_k v_k Gamma_k^T Gamma_k) Pi``;
- potential ``V(q) = sum_k v_k psi(F_k) + gamma eps(q) - f^T (q - q0)``;
- the error ``eps(q) = sum_s a_s |Gamma(X_s) Pi q - J_s q|^2``, zero for every
  affine motion. Its coefficients are ``gamma = kappa E / l`` and
  ``mu_E = kappa_m rho l`` with the model length ``l`` (the bounding-box
  diagonal unless the scene gives one) and dimensionless ``kappa``,
  ``kappa_m``, so a scene behaves the same in millimetres and in metres.
  E and rho are those of each sample's part (the volume-weighted mean over
  the quadrature points the part dominates), so nested parts of different
  materials get their own coefficients. As a matrix:
  ``gamma eps(q) = sum_s gamma_s a_s |D_s Q|^2 = tr(Q^T E_gamma Q)``.
- constraints: prescribed control points (pins, prescribed motions) are
  eliminated; the free control points are the unknowns.

The system is built once (:meth:`MechanicalSystem.build`) and not changed by
the integrators; it caches what does not depend on the
state (constant stiffness of linear materials, reduced mass matrices).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import SmemError
from ..linalg import DENSE_LIMIT
from ..timing import stage
from .assembly import weighted_gram
from .discretisation import Discretisation
from .load_context import LoadContext
from .energies import ElasticTerm, QuadraticTerm, kron3
from .materials import assign_materials, point_densities
from .terms import TermContext, TermSum

#: default error-term coefficients (dimensionless): kappa, and kappa_mass per unit kappa where kappa_mass is not
#: given (the error term's mass then follows its stiffness, so the frequencies of the motions it alone holds,
#: sqrt(gamma / mu) = sqrt(kappa E / (kappa_mass rho)) / l, do not move with kappa). KAPPA_MASS: with the
#: ``blend`` and ``own`` error terms (the paper's value). KAPPA_MASS_KERNEL: with ``kernel``, whose motions are
#: the fits' kernel, which neither the map's mass nor elasticity sees: their frequencies are then
#: sqrt(1000 E / rho) / l, above a stocky body's first modes (at 0.1 they were sqrt(10 E / rho) / l, and a ball
#: squeezed between plates had them at 1036 Hz, below its first physical mode, 1296 Hz)
KAPPA = 1.0
KAPPA_MASS = 0.1
#: the choices of ``coupling.surface`` (:meth:`MechanicalSystem.surface_points`)
SURFACES = ("map", "control_points")
KAPPA_MASS_KERNEL = 1e-3


def default_kappa_mass(kappa: float, error: str) -> float:
    """``coupling.kappa_mass`` where the scene leaves it null: ``KAPPA_MASS_KERNEL kappa`` for the ``kernel``
    error term, ``KAPPA_MASS kappa`` otherwise."""
    return (KAPPA_MASS_KERNEL if error == "kernel" else KAPPA_MASS) * float(kappa)

#: a constant stiffness (:meth:`MechanicalSystem.linear_stiffness`) more than this fraction stored is kept dense
DENSE_APPLY_FILL = 0.5


@dataclass(frozen=True)
class BodySetup:
    """What one body of a multi-body system brings to :meth:`MechanicalSystem.build`: its material and
    condition stages (selections and part indices of the body's own discretisation, regions and centres in
    scene coordinates), its rigid initial motion [m/s, rad/s] (3,) and ``where``, the JSON path of the body
    (``"$.bodies[1]"``) that its errors name."""

    materials: Sequence = ()
    conditions: Sequence = ()
    initial_velocity: Sequence | None = None
    initial_angular_velocity: Sequence | None = None
    where: str | None = None


@dataclass(eq=False)
class MechanicalSystem:
    """Everything an integrator needs about the mechanics (see the module docs). Use :meth:`build`.

    disc:          the discretisation in metres; disc_model: the same in model units
    unit:          metres per model length unit
    assignments:   ``[(material, point_indices)]``; densities: (k,) [kg/m^3]
    elastic:       :class:`ElasticTerm`; coupling: :class:`QuadraticTerm` (``gamma eps``)
    mass_rho, E_gamma, E_mu: scalar (N, N) matrices (see the module docs)
    mass_scalar:   ``M_rho + 2 E_mu``; the mass matrix is ``mass_scalar (x) I3``
    f_ext:         (N, 3) external force [N] (dead loads, summed)
    prescriptions: the constraints; fixed / free: sorted control point indices
    gamma, mu:     (P,) per-part coefficients; kappa, kappa_mass, length [m]
    """

    disc: Discretisation
    disc_model: Discretisation
    unit: float
    assignments: list
    densities: np.ndarray
    elastic: ElasticTerm
    coupling: QuadraticTerm
    mass_rho: sp.csr_matrix
    E_gamma: sp.csr_matrix
    E_mu: sp.csr_matrix
    mass_scalar: sp.csr_matrix
    f_ext: np.ndarray
    prescriptions: list
    fixed: np.ndarray
    free: np.ndarray
    gamma: np.ndarray
    mu: np.ndarray
    kappa: float
    kappa_mass: float
    length: float
    report: dict = field(default_factory=dict)
    #: the scene's energy terms beyond elasticity, coupling and loads (:mod:`smem_core.stages.term`)
    terms: TermSum = field(default_factory=lambda: TermSum([], 0))
    #: (N, 3) velocities of the control points at t = 0 [m/s] (zero unless the scene gives an initial motion)
    v0: np.ndarray | None = None
    #: what :meth:`surface_points` gives: "map" (the NURBS fit of the deformation map) or "control_points"
    surface: str = "control_points"
    _cache: dict = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ building
    @classmethod
    def build(cls, disc: Discretisation, materials: Sequence, loads: Sequence = (), conditions: Sequence = (), *,
              kappa: float = KAPPA, kappa_mass: float | None = None, length: float | None = None,
              error: str = "blend", kappa_held: float = 1e4, held: str = "moments", surface: str = "control_points",
              where: dict | None = None, terms: Sequence = (),
              load_model=None, base_dir: str | None = None, initial_velocity=None,
              initial_angular_velocity=None, bodies: Sequence[BodySetup] | None = None) -> "MechanicalSystem":
        """Assemble the system of a discretisation (in model units, ``disc.unit`` metres each).

        materials / loads / conditions: stage instances; ``length``: the model length ``l`` in
        model units (default: the bounding-box diagonal); ``kappa_mass``: None for :func:`default_kappa_mass`. ``where``: JSON paths of the stage
        lists for messages (defaults ``$.materials``, ``$.loads``, ``$.boundary_conditions``, ``$.terms``).
        terms: the scene's :class:`~smem_core.stages.term.Term` stages, bound here; ``load_model``: a
        callable returning the model (for terms that need its surfaces); ``base_dir``: the scene's folder.
        surface: what :meth:`surface_points` gives the writers and the contact terms: ``"map"`` (each part's
        least-squares NURBS fit of the deformation map, :mod:`smem_core.kinematics.surface_fit`) or
        ``"control_points"`` (q as solved).
        initial_velocity [m/s] / initial_angular_velocity [rad/s] (3,): the rigid motion of the model at t = 0
        (about its centre of mass): the free control points' velocities at t = 0 (an affine map of the control
        points is the same map of the surfaces).

        bodies: for a multi-body discretisation (:meth:`Discretisation.concatenate`), one :class:`BodySetup` per
        body, in order (then ``materials``, ``conditions`` and the initial motion are not given here): materials
        are assigned and conditions prescribed on each body's own discretisation, the initial motion is each
        body's about its own centre of mass, and the error term's ``l`` is each body's bounding-box diagonal
        (unless ``length`` is given); loads and terms act on all bodies.
        """
        where = {"materials": "$.materials", "loads": "$.loads", "boundary_conditions": "$.boundary_conditions",
                 "coupling": "$.coupling", "terms": "$.terms", **(where or {})}
        if kappa_mass is None:
            kappa_mass = default_kappa_mass(kappa, error)
        for name, val in (("kappa", kappa), ("kappa_mass", kappa_mass)):
            if not (np.isfinite(val) and val >= 0):
                raise SmemError(f"{where['coupling']}.{name}: must be a finite number >= 0, got {val!r}")
        if surface not in SURFACES:
            raise SmemError(f"{where['coupling']}.surface: {surface!r} is not one of {', '.join(map(repr, SURFACES))}")
        unit = float(disc.unit)
        dm = disc.in_metres()
        N, k = dm.n_control_points, dm.n_points
        if kappa == 0 and kappa_mass == 0:
            # only this (unusual) setting pays for the rank of Pi
            seen = int(np.linalg.matrix_rank(dm.Pi.toarray())) if sp.issparse(dm.Pi) else int(np.linalg.matrix_rank(dm.Pi))
            if seen < N:
                raise SmemError(
                    f"{where['coupling']}: kappa and kappa_mass are both 0, but the fits see only {seen} of the {N} "
                    "control-point motions per coordinate: the others would have neither mass nor stiffness and "
                    "every solve would be singular; give both a positive value (defaults: kappa 1, kappa_mass 0.001 kappa with the kernel error term, 0.1 kappa otherwise)")
        if k == 0:
            raise SmemError("quadrature: the model has no quadrature point; refine the quadrature grid")
        n_bodies = max(1, len(disc.bodies))
        if bodies is None:
            if disc.bodies:
                raise SmemError(f"the discretisation has {n_bodies} bodies: give one BodySetup per body (bodies=...)")
            bodies = [BodySetup(materials, conditions, initial_velocity, initial_angular_velocity)]
        else:
            bodies = list(bodies)
            if len(bodies) != n_bodies:
                raise SmemError(f"{len(bodies)} body setups for a discretisation of {n_bodies} bodies")
            if list(materials) or list(conditions):
                raise SmemError("with bodies, materials and conditions are given per body (BodySetup)")

        def at(b: int, key: str) -> str:
            w = bodies[b].where
            return where[key] if w is None else f"{w}.{key}"

        # per body: its range of control points, parts and points in the whole, and its own discretisation
        ranges = [(slice(0, N), slice(0, dm.n_parts), slice(0, k))] if not disc.bodies else \
            [(r.slice("control_points"), r.slice("parts"), r.slice("points")) for r in disc.bodies]
        assignments = []
        for b in range(n_bodies):
            sub = disc.body(b)
            assignments += [(m, idx + ranges[b][2].start)
                            for m, idx in assign_materials(sub, list(bodies[b].materials), at(b, "materials"))]
        rho = point_densities(assignments, k)
        l_m = float(dm.length if length is None else float(length) * unit)
        if not (np.isfinite(l_m) and l_m > 0):
            raise SmemError(f"{where['coupling']}.length: must be a positive length, got {length!r}")
        # l of the error term per part: each body's own diagonal (one body: the model's)
        l_part = np.full(dm.n_parts, l_m)
        if disc.bodies and length is None:
            for r, (_c, p, _k) in zip(dm.bodies, ranges):
                l_part[p] = float(r.length)
        # per-part E and rho: volume-weighted over the points each part dominates
        E_pt = np.empty(k)
        for m, idx in assignments:
            E_pt[idx] = float(m.youngs_modulus)
        v = dm.volumes
        P = dm.n_parts
        wsum = np.bincount(dm.dominant_part, weights=v, minlength=P)
        E_part = np.bincount(dm.dominant_part, weights=v * E_pt, minlength=P)
        r_part = np.bincount(dm.dominant_part, weights=v * rho, minlength=P)
        E_mean, r_mean = float(v @ E_pt / v.sum()), float(v @ rho / v.sum())
        has = wsum > 0
        E_part = np.where(has, E_part / np.where(has, wsum, 1.0), E_mean)
        r_part = np.where(has, r_part / np.where(has, wsum, 1.0), r_mean)
        gamma = kappa * E_part / l_part
        mu = kappa_mass * r_part * l_part
        # loads
        ctx = LoadContext(disc=dm, disc_model=disc, densities=rho)
        f_ext = np.zeros((N, 3))
        for i, load in enumerate(loads):
            f = np.asarray(load.force(ctx, f"{where['loads']}[{i}]"), dtype=float).reshape(N, 3)
            if not np.all(np.isfinite(f)):
                raise SmemError(f"{where['loads']}[{i}]: the load gives non-finite forces; check its parameters")
            f_ext += f
        # constraints
        prescriptions = []
        owner = np.full(N, -1, dtype=np.int64)
        for b in range(n_bodies):
            sub, start = disc.body(b), ranges[b][0].start
            for i, bc in enumerate(bodies[b].conditions):
                label = f"{at(b, 'boundary_conditions')}[{i}]"
                p = bc.prescribe(sub, label)  # positions about the common origin, as the body's are
                p = replace(p, points=p.points + start)
                clash = owner[p.points] >= 0
                if clash.any():
                    j = int(owner[p.points[clash][0]])
                    raise SmemError(f"{label}: {int(clash.sum())} control points are already held by "
                                    f"{prescriptions[j].label}; a control point can have one condition "
                                    "only - make the regions disjoint")
                owner[p.points] = len(prescriptions)
                prescriptions.append(p)
        fixed = np.flatnonzero(owner >= 0)
        free = np.flatnonzero(owner < 0)
        if free.size == 0:
            raise SmemError(f"{where['boundary_conditions']}: every control point is constrained; nothing is left "
                            "to simulate - shrink the regions")
        # error matrices
        L_held = None  # the held parts' term as its factor, where it has one (E_gamma = rest + L^T L)
        a = dm.sample_areas
        sp_part = dm.sample_parts
        if error in ("own", "kernel"):
            from ..kinematics.coupling import (gamma_matrix, held_moment_factor, held_parts, kernel_basis,
                                               kernel_complement, part_diagonals)

            held_mask = held_parts(dm.part_offsets, fixed)
            gamma_held = float(kappa_held) * E_part / part_diagonals(dm.q0, dm.part_offsets)
            zero = np.zeros_like(gamma)
            if held == "moments":
                L_held = held_moment_factor(dm.Sq, dm.J, a, dm.sample_points, sp_part, gamma_held, held_mask,
                                            dm.order)
                A_held = sp.csr_matrix(L_held.T @ L_held)
            elif held == "samples":
                A_held = gamma_matrix(dm.So, dm.Sq, dm.J, a, sp_part, zero, gamma_held, held_mask)
            else:
                raise SmemError(f"{where['coupling']}.held: {held!r} is not one of 'moments', 'samples'")
            D = sp.csr_matrix(dm.So - dm.J)
            if error == "own":
                E_free = sp.csr_matrix(gamma_matrix(dm.So, dm.Sq, dm.J, a, sp_part, gamma, zero, held_mask))
                E_mu = sp.csr_matrix(D.T @ sp.diags(a * mu[sp_part]) @ D)
            else:
                A_free = gamma_matrix(dm.So, dm.Sq, dm.J, a, sp_part, gamma, zero, held_mask)
                M_free = gamma_matrix(dm.So, dm.Sq, dm.J, a, sp_part, mu, zero, held_mask)
                if not disc.bodies:
                    # one SVD for both the stiffness and the mass term, over the free control points: a kernel
                    # motion that needs a pinned point is not one a solve can use (with it the answer moved with kappa)
                    K = kernel_basis(dm.Pi, fixed)
                    E_free = sp.csr_matrix(kernel_complement(A_free, K=K))
                    # the error's mass acts on the surface modes alone too (gamma / mu is one number per part)
                    E_mu = sp.csr_matrix(kernel_complement(M_free, K=K))
                else:
                    # per body (its own SVD): the kernel of a block-diagonal Pi is the sum of the bodies', but an
                    # SVD of the whole may mix its directions across bodies and fill the coupling blocks
                    Eg, Em = [], []
                    for r, (c, _p, _k) in zip(dm.bodies, ranges):
                        own = fixed[(fixed >= c.start) & (fixed < c.stop)] - c.start
                        K = kernel_basis(dm.Pi[r.slice("coefficients"), c], own)
                        Eg.append(sp.csr_matrix(kernel_complement(A_free[c, c], K=K)))
                        Em.append(sp.csr_matrix(kernel_complement(M_free[c, c], K=K)))
                    E_free = sp.csr_matrix(sp.block_diag(Eg, format="csr"))
                    E_mu = sp.csr_matrix(sp.block_diag(Em, format="csr"))
            E_gamma = sp.csr_matrix(E_free + A_held)
        elif error == "blend":
            D = sp.csr_matrix(dm.Sq - dm.J)
            E_gamma = sp.csr_matrix(D.T @ sp.diags(a * gamma[sp_part]) @ D)
            E_mu = sp.csr_matrix(D.T @ sp.diags(a * mu[sp_part]) @ D)
        else:
            raise SmemError(f"{where['coupling']}.error: {error!r} is not one of 'blend', 'own', 'kernel'")
        # on the fits' coefficients, then mapped: Gamma has fewer entries per row than Gq = Gamma Pi (240 against
        # 393 on the 72-part creature; the products go as their square)
        mass_rho = sp.csr_matrix(dm.Pi.T @ weighted_gram(dm.Gamma, rho * v) @ dm.Pi)
        mass_scalar = sp.csr_matrix(mass_rho + 2.0 * E_mu)
        elastic = ElasticTerm(dm.G, dm.Pi, v, assignments, q0=dm.q0)
        if L_held is not None and L_held.shape[0]:
            coupling = QuadraticTerm(2.0 * E_gamma, dm.q0, factor=np.sqrt(2.0) * L_held, rest=2.0 * E_free)
        else:
            coupling = QuadraticTerm(2.0 * E_gamma, dm.q0)
        report = {
            "control_points": N, "dofs": 3 * N, "free_dofs": 3 * int(free.size), "fixed_control_points": int(fixed.size),
            "quadrature_points": k, "samples": int(dm.sample_points.shape[0]), "length_m": l_m,
            "kappa": float(kappa), "kappa_mass": float(kappa_mass), "error": error,
            "gamma": [float(gamma.min()), float(gamma.max())], "mu_E": [float(mu.min()), float(mu.max())],
            "mass_kg": float(rho @ v), "volume_m3": float(v.sum()),
            "materials": [{"type": m.type, "points": int(idx.size), "volume_m3": float(v[idx].sum())}
                          for m, idx in assignments],
            "external_force_N": f_ext.sum(axis=0).tolist(),
        }
        if disc.bodies:
            report["bodies"] = [
                {"name": r.name, "control_points": c.stop - c.start, "parts": p.stop - p.start,
                 "quadrature_points": kk.stop - kk.start, "mass_kg": float(rho[kk] @ v[kk]),
                 "volume_m3": float(v[kk].sum()), "length_m": float(l_part[p][0]) if p.stop > p.start else l_m}
                for r, (c, p, kk) in zip(dm.bodies, ranges)]
        v0 = np.zeros((N, 3))
        for b, (c, _p, kk) in enumerate(ranges):
            setup = bodies[b]
            v_lin = np.zeros(3) if setup.initial_velocity is None else \
                np.asarray(setup.initial_velocity, dtype=float).reshape(3)
            w_ang = np.zeros(3) if setup.initial_angular_velocity is None else \
                np.asarray(setup.initial_angular_velocity, dtype=float).reshape(3)
            for name, val in (("initial_velocity", v_lin), ("initial_angular_velocity", w_ang)):
                if not np.all(np.isfinite(val)):
                    raise SmemError(f"{setup.where or '$'}.{name}: must be finite, got {val.tolist()}")
            m_b, pts = rho[kk] * v[kk], dm.points[kk]
            centre = m_b @ pts / float(m_b.sum()) if float(m_b.sum()) > 0 else pts.mean(axis=0)
            v0[c] = v_lin + np.cross(w_ang, dm.q0[c] - centre)
        system = cls(disc=dm, disc_model=disc, unit=unit, assignments=assignments, densities=rho, elastic=elastic,
                     coupling=coupling, mass_rho=mass_rho, E_gamma=E_gamma, E_mu=E_mu, mass_scalar=mass_scalar,
                     f_ext=f_ext, prescriptions=prescriptions, fixed=fixed, free=free, gamma=gamma, mu=mu,
                     kappa=float(kappa), kappa_mass=float(kappa_mass), length=l_m, report=report,
                     terms=TermSum(terms, 3 * N), v0=v0, surface=surface)
        report["surface"] = surface
        if terms:
            ctx = TermContext(disc=dm, disc_model=disc, unit=unit, length=l_m, force_scale=system.force_scale,
                              youngs_modulus=float(E_pt @ v / v.sum()), mass_kg=float(rho @ v), fixed=fixed,
                              load_model=load_model, base_dir=base_dir, surface_operator=system.surface_operator)
            for i, term in enumerate(terms):
                term.bind(ctx, f"{where['terms']}[{i}]")
            report["terms"] = [t.type for t in terms]
        return system

    # ------------------------------------------------------------------ the body's surface
    def surface_operator(self) -> sp.csr_matrix | None:
        """R (N, N) CSR with the written surface's control points ``R q`` (built once, on first use), or None
        where the surface is the control points as solved (``surface`` "control_points")."""
        if self.surface == "control_points":
            return None
        if "surface" not in self._cache:
            from ..kinematics.surface_fit import surface_fit_operator

            d = self.disc
            self._cache["surface"] = surface_fit_operator(d.J, d.Sq, d.sample_areas, d.sample_parts,
                                                          d.part_offsets, self.fixed)
        return self._cache["surface"]

    def surface_points(self, q: np.ndarray) -> np.ndarray:
        """Control points [m] of the body's surface for control points q [m] (N, 3) or flat (3N,), same shape:
        q itself, or with ``surface`` "map" each part's NURBS fit of the deformation map (prescribed points
        kept)."""
        R = self.surface_operator()
        if R is None:
            return q
        return np.asarray(R @ np.asarray(q, dtype=float).reshape(-1, 3)).reshape(np.shape(q))

    # ------------------------------------------------------------------ sizes and DOF maps
    @property
    def n_control_points(self) -> int:
        return self.disc.n_control_points

    @property
    def n_dofs(self) -> int:
        return 3 * self.n_control_points

    @property
    def n_free_dofs(self) -> int:
        return 3 * int(self.free.size)

    @property
    def force_scale(self) -> float:
        """A characteristic elastic force [N]: volume-weighted Young's modulus times volume over the model
        length (the force of a unit strain); solvers treat forces below 1e-12 of it as round-off."""
        f = self._cache.get("force_scale")
        if f is None:
            v = self.disc.volumes
            E = np.empty(v.shape[0])
            for m, idx in self.assignments:
                E[idx] = float(m.youngs_modulus)
            f = self._cache["force_scale"] = float(E @ v) / self.length
        return f

    @property
    def q0(self) -> np.ndarray:
        """(N, 3) rest control points [m]."""
        return self.disc.q0

    @staticmethod
    def dofs_of(points: np.ndarray) -> np.ndarray:
        """Flat DOF indices of control points (x, y, z of each, interleaved)."""
        return (3 * np.asarray(points, dtype=np.int64)[:, None] + np.arange(3)).reshape(-1)

    @property
    def free_dofs(self) -> np.ndarray:
        d = self._cache.get("free_dofs")
        if d is None:
            d = self._cache["free_dofs"] = self.dofs_of(self.free)
        return d

    @property
    def dense(self) -> bool:
        """Whether the reduced matrices are assembled densely (see :data:`smem_core.linalg.DENSE_LIMIT`)."""
        return self.n_free_dofs <= DENSE_LIMIT

    # ------------------------------------------------------------------ constraints
    @stage("constraints")
    def prescribed(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(positions, velocities)`` (c, 3) of the fixed control points (in ``fixed`` order) at time t."""
        Q = np.empty((self.fixed.size, 3))
        V = np.empty((self.fixed.size, 3))
        pos = np.searchsorted(self.fixed, np.concatenate([p.points for p in self.prescriptions])) \
            if self.prescriptions else np.zeros(0, dtype=np.int64)
        start = 0
        for p in self.prescriptions:
            x, v = p.motion(float(t))
            sl = pos[start:start + p.points.size]
            Q[sl], V[sl] = x, v
            start += p.points.size
        return Q, V

    def free_rigid_modes(self) -> int:
        """How many of the 6 rigid motions the constraints leave free (0: the static problem is determined)."""
        if self.fixed.size == 0:
            return 6
        X = self.q0[self.fixed]
        c = X.mean(axis=0)
        r = X - c
        cols = []
        for a in range(3):
            t = np.zeros_like(X)
            t[:, a] = 1.0
            cols.append(t.reshape(-1))
        for a in range(3):
            e = np.zeros(3)
            e[a] = 1.0
            cols.append(np.cross(e, r).reshape(-1) / self.length)  # dimensionless, like the translations
        R = np.stack(cols, axis=1)
        s = np.linalg.svd(R, compute_uv=False)
        return int(6 - np.sum(s > 1e-8 * np.sqrt(X.shape[0])))

    def initial_state_arrays(self, t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Rest positions with the prescribed points where their motion puts them at time t, and
        velocities (the initial rigid motion v0 for the free points, zero unless the scene gives one):
        ``(Q (N, 3), V (N, 3))`` [m, m/s]."""
        Q = self.q0.copy()
        V = np.zeros_like(Q) if self.v0 is None else np.array(self.v0, dtype=float)
        if self.fixed.size:
            Q[self.fixed], V[self.fixed] = self.prescribed(t)
        return Q, V

    # ------------------------------------------------------------------ energies and forces
    @stage("inertia")
    def mass_apply(self, v: np.ndarray) -> np.ndarray:
        """Flat ``M v`` for flat v (3N,)."""
        return np.asarray(self.mass_scalar @ np.asarray(v, dtype=float).reshape(-1, 3)).reshape(-1)

    def mass_matrix(self) -> sp.csr_matrix:
        """(3N, 3N) mass matrix ``M = mass_scalar (x) I3``."""
        M = self._cache.get("mass_full")
        if M is None:
            M = self._cache["mass_full"] = kron3(self.mass_scalar)
        return M

    def kinetic_energy(self, v: np.ndarray) -> float:
        v = np.asarray(v, dtype=float).reshape(-1)
        return 0.5 * float(v @ self.mass_apply(v))

    def momentum(self, v: np.ndarray) -> np.ndarray:
        """Linear momentum ``sum_k rho_k v_k xdot(X_k)`` [kg m/s] (the error term carries none:
        ``E`` vanishes on translations)."""
        V = np.asarray(v, dtype=float).reshape(-1, 3)
        return np.asarray(self.mass_rho @ V).sum(axis=0)

    @stage("loads")
    def external_force(self, load_factor: float = 1.0) -> np.ndarray:
        """Flat external force (3N,) [N], scaled by ``load_factor``."""
        return float(load_factor) * self.f_ext.reshape(-1)

    @stage("energy_values")
    def potential(self, q: np.ndarray, load_factor: float = 1.0) -> float:
        """``V_elastic + gamma eps - f^T (q - q0)`` [J] (+inf where a material is undefined)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        e = self.elastic.value(q)
        if not np.isfinite(e):
            return float("inf")
        if self.terms:
            e += self.terms.value(q)
            if not np.isfinite(e):
                return float("inf")
        return e + self.coupling.value(q) - float(self.external_force(load_factor) @ (q - self.q0.reshape(-1)))

    @stage("gradient_assembly")
    def potential_gradient(self, q: np.ndarray, load_factor: float = 1.0) -> np.ndarray:
        """``dV/dq`` (3N,): internal minus external forces."""
        q = np.asarray(q, dtype=float).reshape(-1)
        g = self.elastic.gradient(q) + self.coupling.gradient(q) - self.external_force(load_factor)
        if self.terms:
            g += self.terms.gradient(q)
        return g

    @stage("energy_report")
    def energies(self, q: np.ndarray, v: np.ndarray, load_factor: float = 1.0) -> dict:
        """``kinetic``, ``elastic``, ``coupling``, ``external`` (``-f^T (q - q0)``) and ``total`` [J]."""
        q = np.asarray(q, dtype=float).reshape(-1)
        el = self.elastic.value(q)
        out = {"kinetic": self.kinetic_energy(v), "elastic": el, "coupling": self.coupling.value(q),
               "external": -float(self.external_force(load_factor) @ (q - self.q0.reshape(-1)))}
        if self.terms:
            out.update(self.terms.values(q))
        out["total"] = float(sum(out.values()))
        return out

    # ------------------------------------------------------------------ reduced matrices
    def _scalar_free(self, name: str, dense: bool | None = None) -> np.ndarray | sp.csr_matrix:
        """A scalar matrix restricted to the free control points (dense: as an array; None: when the system
        is :attr:`dense`)."""
        dense = self.dense if dense is None else bool(dense)
        key = ("free_" + name, dense)
        out = self._cache.get(key)
        if out is None:
            A = getattr(self, name)[self.free][:, self.free]
            out = self._cache[key] = A.toarray() if dense else sp.csr_matrix(A)
        return out

    def _format(self, fmt: str | None) -> bool:
        """Whether reduced matrices of format ``fmt`` (None, "auto", "dense", "sparse") are dense arrays."""
        if fmt in (None, "auto"):
            return self.dense
        if fmt not in ("dense", "sparse"):
            raise ValueError(f"fmt must be None, 'auto', 'dense' or 'sparse', got {fmt!r}")
        return fmt == "dense"

    @stage("hessian_assembly")
    def stiffness_free(self, q: np.ndarray, project: bool = False, fmt: str | None = None):
        """Reduced stiffness ``K_ff`` (elastic Hessian plus ``2 E_gamma (x) I3``) at q, (3 n_free, 3 n_free):
        a dense array for ``fmt`` "dense", CSR for "sparse", None: dense when :attr:`dense`. Constant
        stiffness (linear materials) is computed once per format."""
        dense = self._format(fmt)
        constant = self.elastic.has_constant_hessian
        key = ("K_free", bool(project), dense)  # the built-in terms only: the scene's terms are added by matrix_free
        if constant and key in self._cache:
            return self._cache[key]
        q = np.asarray(q, dtype=float).reshape(-1)
        if constant and not project and "linear_stiffness" in self._cache:
            Kfa = self._cache["linear_stiffness"][0]  # its free columns: no second assembly
            fd = self.free_dofs
            if sp.issparse(Kfa):
                K = Kfa[:, fd].toarray() if dense else sp.csr_matrix(Kfa[:, fd])
            else:
                K = Kfa[:, fd] if dense else sp.csr_matrix(Kfa[:, fd])
        elif dense:
            K = self.elastic.dense_hessian(q, self.free, project)
            _add_kron(K, self._scalar_free("E_gamma", True), 2.0)
        else:
            K = sp.csr_matrix(self.elastic.sparse_free_hessian(q, self.free, project)
                              + kron3(self._scalar_free("E_gamma", False)) * 2.0)
        if constant:
            self._cache[key] = K
        return K

    def linear_stiffness(self) -> tuple:
        """``(K_fa, g0)`` for constant-tangent materials: the elastic plus coupling force on the free DOFs is
        ``K_fa (q - q0) + g0`` for every q, exactly in exact arithmetic (P is affine in F, F affine in q).

        K_fa: the free rows (3 n_free, 3N) of the constant elastic plus coupling stiffness [N/m], CSR, or a
        dense array where more than :data:`DENSE_APPLY_FILL` of it is stored (a dense product then reads
        fewer bytes); g0 (3 n_free,): that force at the rest state [N] (zero for a stress-free material).
        Assembled once; a step then costs one product instead of F, the material kernel and ``G^T P``.
        Raises ValueError when a material's tangent is not constant.
        """
        kept = self._cache.get("linear_stiffness")
        if kept is not None:
            return kept
        if not self.elastic.has_constant_hessian:
            raise ValueError("linear_stiffness needs materials with a constant tangent (e.g. linear)")
        q0 = self.q0.reshape(-1)
        fd = self.free_dofs
        K = sp.csr_matrix(sp.csr_matrix(self.elastic.hessian(q0)) + self.coupling.hessian(q0))[fd]
        K.sort_indices()
        if K.shape[0] and K.nnz > DENSE_APPLY_FILL * K.shape[0] * K.shape[1]:
            K = K.toarray()
        g0 = (self.elastic.gradient(q0) + self.coupling.gradient(q0))[fd]
        kept = self._cache["linear_stiffness"] = (K, g0)
        return kept

    def linear_gradient_free(self, q: np.ndarray, load_factor: float = 1.0) -> np.ndarray:
        """``dV/dq`` on the free DOFs (3 n_free,) for constant-tangent materials, through
        :meth:`linear_stiffness` (the scene's terms by their own gradient): equal to
        ``potential_gradient(q)[free_dofs]`` up to round-off."""
        q = np.asarray(q, dtype=float).reshape(-1)
        K, g0 = self.linear_stiffness()
        fd = self.free_dofs
        g = K @ (q - self.q0.reshape(-1)) + g0 - self.external_force(load_factor)[fd]
        if self.terms:
            g += self.terms.gradient(q)[fd]
        return g

    def linear_apply_free(self, x: np.ndarray, a: float, b: float) -> np.ndarray:
        """``((a M + b K) x)`` on the free DOFs (3 n_free,) for constant-tangent materials and terms with constant
        Hessians (x flat (3N,)): the same as ``apply_full(q, x, a, b)[free_dofs]`` up to round-off, without the
        material kernel."""
        x = np.asarray(x, dtype=float).reshape(-1)
        K, _ = self.linear_stiffness()
        fd = self.free_dofs
        out = a * self.mass_apply(x)[fd]
        if b:
            out += b * (K @ x)
            if self.terms:
                out += b * (self.terms_hessian(self.q0.reshape(-1)) @ x)[fd]
        return out

    @stage("hessian_assembly")
    def matrix_free(self, q: np.ndarray, a: float, b: float, project: bool = False, fmt: str | None = None):
        """Reduced ``a M_ff + b K_ff(q)`` (dense array or CSR by ``fmt``, see :meth:`stiffness_free`)."""
        dense = self._format(fmt)
        K = self.stiffness_free(q, project, "dense" if dense else "sparse")
        Ms = self._scalar_free("mass_scalar", dense)
        H = None
        if self.terms and b:
            fd = self.free_dofs
            H = self.terms_hessian(q, project)[fd][:, fd]
        if dense:
            A = b * K
            _add_kron(A, Ms, a)
            if H is not None:
                A += b * H.toarray()
            return A
        out = b * K + a * kron3(Ms)
        return sp.csr_matrix(out if H is None else out + b * H)

    # called by the integrator's step itself it lifts a prescribed motion; inside a solver it is a CG product
    @stage("hessian_products", under={"integrator_other": "lifting"})
    def apply_full(self, q: np.ndarray, x: np.ndarray, a: float, b: float, project: bool = False,
                   tangents: np.ndarray | None = None) -> np.ndarray:
        """Flat ``(a M + b K(q)) x`` over all DOFs, without assembling (x flat (3N,))."""
        x = np.asarray(x, dtype=float).reshape(-1)
        out = np.asarray(self._scalar_combination(a, b) @ x.reshape(-1, 3)).reshape(-1)
        if b:
            out += b * self.elastic.apply_hessian(q, x, project, tangents)
            if self.terms:
                out += b * (self.terms_hessian(q, project) @ x)
        return out

    def terms_hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        """(3N, 3N) Hessian of the scene's terms at q, kept for the last (q, project) within a step (a CG solve
        applies it many times at one q; :meth:`begin_step` forgets it)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        kept = self._cache.get("terms_hessian")
        if kept is not None and kept[1] == project and np.array_equal(kept[0], q):
            return kept[2]
        H = self.terms.hessian(q, project)
        self._cache["terms_hessian"] = (q.copy(), project, H)
        return H

    # ------------------------------------------------------------------ what the integrators ask
    @property
    def constant_hessian(self) -> bool:
        """True when ``K`` does not depend on q (linear materials and constant-Hessian terms only)."""
        return self.elastic.has_constant_hessian and self.terms.constant_hessian

    def begin_step(self, q: np.ndarray, v: np.ndarray, t: float, dt: float | None,
                   t_end: float | None = None) -> None:
        """Tell the terms a step starts at q, v (flat) and time t and ends at ``t_end`` (default t + dt;
        ``dt`` None: a static load step, whose ``t_end`` is its load factor)."""
        if self.terms:
            self._cache.pop("terms_hessian", None)  # the terms may change with the step (obstacles, friction)
            end = float(t_end) if t_end is not None else float(t) + (float(dt) if dt else 0.0)
            self.terms.begin_step(np.asarray(q, dtype=float).reshape(-1), np.asarray(v, dtype=float).reshape(-1),
                                  float(t), dt, end)

    def linearise(self, q: np.ndarray, order: int = 2) -> None:
        """Evaluate the materials at q up to ``order`` (0: psi, 1: P, 2: dP/dF) in one launch; what
        follows at the same q reuses it."""
        self.elastic.evaluate(np.asarray(q, dtype=float).reshape(-1), order)

    def tangents(self, q: np.ndarray):
        """The linearisation at q for repeated :meth:`apply_full` (raises MaterialDomainError where a point is
        inverted)."""
        return self.elastic.tangents(np.asarray(q, dtype=float).reshape(-1))

    def invalid(self, q: np.ndarray, elastic: bool = True) -> str | None:
        """None where q is admissible; else why not (inverted points, a term outside its domain).
        ``elastic`` False: the terms only (a constant-tangent material is quadratic, defined everywhere)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if not np.all(np.isfinite(q)):
            return "the positions are not finite"
        if elastic:
            r = self.elastic.evaluate(q, 1)
            if not r.valid.all():
                bad = np.flatnonzero(~r.valid)
                return (f"{bad.size} of {r.valid.size} quadrature points are inverted (det F <= 0 where the "
                        f"material is undefined; first points {bad[:5].tolist()})")
            if not (np.all(np.isfinite(r.psi)) and np.all(np.isfinite(r.P))):
                return "the material energy or stress is not finite"
        for i, term in enumerate(self.terms.terms):
            why = term.invalid(q)
            if why is not None:
                return f"$.terms[{i}] ({term.type}): the model {why}"
        return None

    def max_step(self, q: np.ndarray, dq: np.ndarray) -> float:
        """The largest fraction in (0, 1] of the step dq from q that the terms allow (collision-free)."""
        if not self.terms.bounds_steps:
            return 1.0
        return self.terms.max_step(np.asarray(q, dtype=float).reshape(-1), np.asarray(dq, dtype=float).reshape(-1))

    def _scalar_combination(self, a: float, b: float):
        """``a (M_rho + 2 E_mu) + 2 b E_gamma`` (N, N), the constant scalar part of ``a M + b K``: one
        product instead of two; dense when the system is (the matrices are 30-40 % full). Cached for
        the last few (a, b)."""
        key = ("scalar_ab", float(a), float(b))
        S = self._cache.get(key)
        if S is None:
            S = sp.csr_matrix(a * self.mass_scalar + (2.0 * b) * self.E_gamma)
            if self.dense:
                S = S.toarray()
            old = [k for k in self._cache if isinstance(k, tuple) and k[0] == "scalar_ab"]
            for k in old[:-3]:
                del self._cache[k]
            self._cache[key] = S
        return S


def _add_kron(A: np.ndarray, S, scale: float) -> None:
    """``A += scale * (S (x) I3)`` in place, for dense A (3n, 3n) and scalar S (n, n)."""
    n = S.shape[0]
    A4 = A.reshape(n, 3, n, 3)
    Sd = S.toarray() if sp.issparse(S) else S
    for c in range(3):
        A4[:, c, :, c] += scale * Sd
