"""Shared pieces of the cantilever convergence study (docs/convergence.md).

The reference cantilever of docs/design.md section 13: L = 1 m, 0.1 x 0.1 m section, clamped at x = 0
(every control point with x = 0 pinned), rho = 1000 kg/m^3, g = 9.8 m/s^2 along -y,
E = 1e8 Pa, nu = 0.3; converged 3-D linear-elastic tip deflection 14.722 mm.

``kinematics(...)`` preprocesses a slab beam with the pipeline (``refit`` swaps in the shared
fits of :mod:`smem_core.kinematics.shared_fit`); :class:`StaticCantilever` solves the
small-strain static problem ``K u = f`` with the pins eliminated:

    K = sum_k v_k B_k^T C B_k  (linear isotropic material, B from G Pi)  +  2 E_gamma (x) I3
    f = rho g sum_k v_k Gamma_k Pi  (y component)

``E_gamma = sum_s gamma_s a_s D_s^T D_s`` is the error term: ``D = Gamma(X_s) Pi - J`` (the paper's
blended map, ``error="blend"``) or the sample's own part's polynomial minus ``J`` (``error="own"``),
``gamma = kappa E / l`` (l the model diagonal, or per part with ``gamma_length="part"``); with
``clamp="field"`` the parts whose control points are all pinned get the blended-map term with
``gamma_D = clamp_kappa E / l_p`` instead (a Dirichlet penalty on the deformation map). For the
paper's error this is the system of :class:`smem_core.dynamics.system.MechanicalSystem`;
:func:`dynamics_tip` checks that (agreement to 1e-12).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from smem_core.kinematics.deformation import operators
from smem_core.pipeline import build_from_parts
from smem_core.stages.origins import OriginAssignment, OriginStrategy

REF_TIP = 14.722e-3  # m, converged 3-D reference (docs/design.md section 13)
E_MOD, NU, RHO, G_ACC = 1e8, 0.3, 1000.0, 9.8
L, W, H = 1.0, 0.1, 0.1


class SlabOrigins(OriginStrategy):
    """One origin per slab of a :func:`slab_beam` (parts named ``slab{k}_...``); the end caps join
    the first and last slab. Study-only strategy (the study's first dense prototype, docs/convergence.md)."""

    type = "study_per_slab"
    params: dict = {}

    def assign(self, rest, weights, points, volumes):
        names = [getattr(p, "name", "") for p in rest.parts]
        slabs = [int(n.split("_")[0][4:]) for n in names if n.startswith("slab")]
        last = max(slabs)
        labels = []
        for n in names:
            if n.startswith("slab"):
                labels.append(int(n.split("_")[0][4:]))
            elif n.endswith("xmin"):
                labels.append(0)
            else:
                labels.append(last)
        return OriginAssignment.from_labels(np.array(labels), {"strategy": "study_per_slab"})


def beam(slabs: int, degree: int = 2):
    from smem_plugins.geometry.generators import slab_beam

    return slab_beam(L, W, H, int(slabs), int(degree))


def kinematics(slabs: int, *, degree: int = 2, order: int = 2, weighting="raycast_linear",
               quadrature=None, origins="slab", weight_gradients: bool = True, samples_extra: int = 1):
    """A :class:`KinematicModel` of the slab beam."""
    if quadrature is None:
        quadrature = {"type": "raycast", "grid": [8, 8], "points_per_interval": 32}
    org = SlabOrigins() if origins == "slab" else origins
    return build_from_parts(beam(slabs, degree), order=order, weighting=weighting, origins=org,
                            quadrature=quadrature, weight_gradients=weight_gradients,
                            samples_extra=samples_extra)


def own_operator(km) -> sp.csr_matrix:
    """(S, n_z) each sample evaluated with its own part's polynomial only (weight one)."""
    from smem_core.kinematics.coupling import own_operator as _own

    return _own(km.fit, km.samples)


@dataclass
class Solution:
    tip_field_center: float  # -u_y of the deformation map at (L, 0, 0) [m]
    tip_field_mean: float  # -u_y of the deformation map, area mean over the free end cap's samples [m]
    tip_surface_mean: float  # -u_y of the surface (J q), area mean over the free end cap's samples [m]
    tip_cp_mean: float  # -u_y mean over the free end cap's control points [m]
    info: dict = field(default_factory=dict)

    def errors(self) -> dict:
        return {k: getattr(self, k) / REF_TIP - 1.0 for k in
                ("tip_field_center", "tip_field_mean", "tip_surface_mean", "tip_cp_mean")}


def lame(E=E_MOD, nu=NU):
    return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))


def elastic_stiffness(Dq: sp.csr_matrix, v: np.ndarray, E=E_MOD, nu=NU) -> sp.csr_matrix:
    """(3N, 3N) coordinate-major stiffness of linear elasticity from Dq (3k, N) = G Pi."""
    k = v.shape[0]
    mu, lam = lame(E, nu)
    D = [sp.csr_matrix(Dq[d * k:(d + 1) * k]) for d in range(3)]
    V = sp.diags(v)
    DV = [Dd.T @ V for Dd in D]
    B = [[(DV[c] @ D[d]).tocsr() for d in range(3)] for c in range(3)]  # B[c][d] = D_c^T V D_d
    diag = mu * (B[0][0] + B[1][1] + B[2][2])
    blocks = [[None] * 3 for _ in range(3)]
    for c in range(3):
        for d in range(3):
            blk = mu * B[d][c] + lam * B[c][d]
            if c == d:
                blk = blk + diag
            blocks[c][d] = blk
    return sp.bmat(blocks, format="csr")


def refit(km, fit: str = "shared", part_origin=None, **kw):
    """The kinematic model with its fits replaced: ``"shared"`` (one joint polynomial per origin,
    :mod:`smem_core.kinematics.shared_fit`) or ``"part"`` (the paper's, unchanged). ``part_origin``
    (P,) assigns the parts to other origins (default: the model's own)."""
    if fit == "part" and part_origin is None:
        return km
    from dataclasses import replace

    from smem_core.kinematics.fitting import build_fit
    from smem_core.kinematics.shared_fit import build_shared_fit

    po = km.fit.part_origin if part_origin is None else np.asarray(part_origin)
    if fit == "part":
        f, rep = build_fit(km.model.parts, km.samples, po, km.order, offsets=km.model.offsets(),
                           lengths=km.rest.lengths), {}
    else:
        f, rep = build_shared_fit(km.model.parts, km.samples, po, km.order,
                                  offsets=km.model.offsets(), lengths=km.rest.lengths, **kw)
    Gam, G = operators(f, km.weights, km.quadrature.points, weight_gradients=km.weight_gradients)
    report = dict(km.report)
    report["fit"] = {**f.report(), **rep}
    return replace(km, fit=f, Gamma=Gam, G=G, report=report)


def control_point_stiffness(km, E=E_MOD, nu=NU) -> np.ndarray:
    """(3N, 3N) dense coordinate-major elastic stiffness in the control points: assembled in the fits'
    independent coefficients (``Pi = S Pic``, :func:`coefficient_basis`) and mapped through ``Pic``."""
    N = km.n_control_points
    S, Pic = coefficient_basis(km)
    Kc = elastic_stiffness(sp.csr_matrix(km.G @ S), km.quadrature_volumes, E, nu).toarray()
    nc = Pic.shape[0]
    Pd = Pic.toarray()
    K = np.zeros((3 * N, 3 * N))
    for c in range(3):
        for d in range(3):
            K[c * N:(c + 1) * N, d * N:(d + 1) * N] = Pd.T @ Kc[c * nc:(c + 1) * nc, d * nc:(d + 1) * nc] @ Pd
    return K


def coefficient_basis(km) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """``(S (n_z, n_c), Pic (n_c, N))`` with ``Pi = S Pic``: for shared fits the parts of an origin
    carry one set of coefficients (n_c = O (nm + 1)); otherwise S is the identity."""
    fit = km.fit
    Pi = sp.csr_matrix(km.Pi)
    if km.report.get("fit", {}).get("fit") != "shared":
        return sp.identity(Pi.shape[0], format="csr"), Pi
    nm, P, O = fit.n_monomials, fit.n_parts, fit.n_origins
    deg = np.array([1] * 3 + [2] * (nm - 3))
    rep = np.array([np.flatnonzero(fit.part_origin == o)[0] for o in range(O)])
    rows, cols, vals = [], [], []
    for p in range(P):
        o = fit.part_origin[p]
        r = (fit.lengths[p] / fit.lengths[rep[o]]) ** deg
        rows.append(p * nm + np.arange(nm))
        cols.append(o * nm + np.arange(nm))
        vals.append(r)
    rows.append(P * nm + np.arange(O))
    cols.append(O * nm + np.arange(O))
    vals.append(np.ones(O))
    S = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(P * nm + O, O * (nm + 1)))
    sel = np.concatenate([(rep[:, None] * nm + np.arange(nm)).reshape(-1), P * nm + np.arange(O)])
    Pic = sp.csr_matrix(Pi[sel])
    err = abs(S @ Pic - Pi).max()
    assert err <= 1e-9 * abs(Pi).max(), f"shared-fit compression failed ({err})"
    return S, Pic


class StaticCantilever:
    """The small-strain static cantilever on one kinematic model, with the parts that do not depend on
    the error term (elastic stiffness, load, operators at the samples) assembled once, so that
    :meth:`solve` can sweep the error term's options cheaply (see the module docs)."""

    def __init__(self, km, *, E=E_MOD, nu=NU, rho=RHO, g=G_ACC, pin_tol: float = 1e-9):
        t0 = time.perf_counter()
        self.km, self.E = km, float(E)
        Pi = self.Pi = sp.csr_matrix(km.Pi)
        N = self.N = km.n_control_points
        v = km.quadrature_volumes
        self.K_el = control_point_stiffness(km, E, nu)
        self.a = km.sample_areas()
        self.J = km.sample_basis()
        self.counts = [s.points.shape[0] for s in km.samples]
        self.spart = np.repeat(np.arange(len(self.counts)), self.counts)
        self.pinned = km.q0[:, 0] <= pin_tol
        off = km.model.offsets()
        self.part_pinned = np.array([self.pinned[off[p]:off[p + 1]].all() for p in range(len(self.counts))])
        Gb, _ = km.operators_at(km.sample_points(), with_gradient=False)
        self.D_blend = sp.csr_matrix(Gb @ Pi - self.J)
        self.D_own = sp.csr_matrix(own_operator(km) @ Pi - self.J)
        Gq = sp.csr_matrix(km.Gamma @ Pi)
        f = np.zeros(3 * N)
        f[N:2 * N] = -rho * g * np.asarray(Gq.T @ v).reshape(-1)
        self.f = f
        self.free = np.concatenate([~self.pinned] * 3)
        # tip operators
        P = len(self.counts)
        end_part = P - 1  # end_xmax is the last part of a slab beam
        sl = slice(int(np.sum(self.counts[:end_part])), int(np.sum(self.counts[:end_part + 1])))
        self.end_slice = sl
        Ge, _ = km.operators_at(km.sample_points()[sl], with_gradient=False)
        self.G_end = sp.csr_matrix(Ge @ Pi)
        Gc_, _ = km.operators_at(np.array([[L, 0.0, 0.0]]), with_gradient=False)
        self.G_center = sp.csr_matrix(Gc_ @ Pi)
        self.end_cp = slice(int(off[end_part]), int(off[end_part + 1]))
        self.setup_s = time.perf_counter() - t0

    def error_matrix(self, *, kappa: float, error: str, gamma_length: str, clamp: str,
                     clamp_kappa: float) -> np.ndarray:
        """(N, N) scalar matrix ``2 sum_s gamma_s a_s D_s^T D_s`` of the error term(s)."""
        P = len(self.counts)
        lengths = self.km.fit.lengths
        if gamma_length == "model":
            gam = np.full(P, kappa * self.E / self.km.rest.size)
        elif gamma_length == "part":
            gam = kappa * self.E / lengths
        else:
            gam = np.full(P, kappa * self.E / float(gamma_length))
        terms = []
        if error in ("blend", "own"):
            g_err = gam.copy()
            if clamp == "field":
                g_err[self.part_pinned] = 0.0
            terms.append((self.D_blend if error == "blend" else self.D_own, g_err))
        elif error != "none":
            raise ValueError(f"error must be 'blend', 'own' or 'none', got {error!r}")
        if clamp == "field":
            terms.append((self.D_blend, np.where(self.part_pinned, clamp_kappa * self.E / lengths, 0.0)))
        elif clamp != "surface":
            raise ValueError(f"clamp must be 'surface' or 'field', got {clamp!r}")
        if error == "own" and clamp == "field":  # the convergent term, through the function the dynamics would call
            from smem_core.kinematics.coupling import gamma_matrix

            So = sp.csr_matrix(self.D_own + self.J)
            Sq = sp.csr_matrix(self.D_blend + self.J)
            gH = clamp_kappa * self.E / lengths
            return 2.0 * gamma_matrix(So, Sq, self.J, self.a, self.spart, gam, gH, self.part_pinned).toarray()
        out = np.zeros((self.N, self.N))
        for Dm, gm in terms:
            if np.any(gm > 0):
                out += 2.0 * (Dm.T @ sp.diags(self.a * gm[self.spart]) @ Dm).toarray()
        return out

    def solve(self, *, kappa: float = 1.0, error: str = "blend", gamma_length: str = "model",
              clamp: str = "surface", clamp_kappa: float = 1e4) -> Solution:
        """error: ``"blend"`` (the paper: ``Gamma(X_s) Pi q - J_s q``, the blended map at the samples),
        ``"own"`` (each sample against its own part's polynomial: the fit residual), ``"none"``.
        gamma_length: ``"model"`` (gamma = kappa E / bounding-box diagonal), ``"part"``
        (gamma_p = kappa E / l_p) or a number [m].
        clamp: ``"surface"`` (the paper: only the pinned control points; the fully pinned parts get
        the same error term as the others) or ``"field"`` (the fully pinned parts' samples get the
        blended-map error with ``gamma_D = clamp_kappa E / l_p``: a penalty on the deformation map)."""
        import scipy.linalg

        t0 = time.perf_counter()
        N = self.N
        K = self.K_el.copy()
        Em = self.error_matrix(kappa=kappa, error=error, gamma_length=gamma_length, clamp=clamp,
                               clamp_kappa=clamp_kappa)
        for c in range(3):
            K[c * N:(c + 1) * N, c * N:(c + 1) * N] += Em
        free = self.free
        Kff = K[np.ix_(free, free)]
        u = np.zeros(3 * N)
        try:
            u[free] = scipy.linalg.solve(Kff, self.f[free], assume_a="pos")
        except np.linalg.LinAlgError:
            u[free] = scipy.linalg.solve(Kff, self.f[free], assume_a="sym")
        U = u.reshape(3, N).T
        resid = np.linalg.norm(Kff @ u[free] - self.f[free]) / max(np.linalg.norm(self.f[free]), 1e-300)
        ae = self.a[self.end_slice]
        ub = np.asarray(self.J[self.end_slice] @ U)
        ux = np.asarray(self.G_end @ U)
        uc = np.asarray(self.G_center @ U)[0]
        cp = U[self.end_cp]
        info = {"dofs": 3 * N, "free_dofs": int(free.sum()), "points": int(self.km.quadrature_volumes.size),
                "parts": len(self.counts), "residual": float(resid), "solve_s": time.perf_counter() - t0,
                "setup_s": self.setup_s, "volume": float(self.km.quadrature_volumes.sum())}
        sol = Solution(tip_field_center=float(-uc[1]), tip_field_mean=float(-(ae @ ux[:, 1]) / ae.sum()),
                       tip_surface_mean=float(-(ae @ ub[:, 1]) / ae.sum()), tip_cp_mean=float(-cp[:, 1].mean()),
                       info=info)
        sol.U = U
        return sol


def static(km, **kw) -> Solution:
    """One static solve (:class:`StaticCantilever`); keywords of its ``solve``."""
    return StaticCantilever(km).solve(**kw)


def dynamics_tip(km, *, kappa: float = 1.0) -> float:
    """-u_y at (L, 0, 0) of the static solve through the dynamics engineer's
    :class:`~smem_core.dynamics.system.MechanicalSystem` (the paper's error, gamma = kappa E / l),
    with the cantilever scene's material, gravity and pins: the cross-check of :func:`static`."""
    import json
    from pathlib import Path

    import scipy.linalg

    from smem_core.dynamics.discretisation import Discretisation
    from smem_core.dynamics.system import MechanicalSystem
    from smem_core.scene import load_scene

    root = Path(__file__).resolve().parents[2]
    data = json.loads((root / "scenes" / "cantilever.json").read_text())
    data.pop("output", None)
    sc = load_scene(data)
    disc = Discretisation.from_kinematic_model(km)
    sysm = MechanicalSystem.build(disc, sc.stages("materials"), sc.stages("loads"), sc.stages("boundary_conditions"),
                                  kappa=kappa, kappa_mass=0.1)
    q0 = sysm.q0.reshape(-1)
    K = sysm.stiffness_free(q0)
    K = K if isinstance(K, np.ndarray) else K.toarray()
    f = -sysm.potential_gradient(q0)[sysm.free_dofs]
    q = q0.copy()
    q[sysm.free_dofs] += scipy.linalg.solve(K, f, assume_a="pos")
    x = km.deform(q.reshape(-1, 3), np.array([[L, 0.0, 0.0]]))
    return float(-x[0, 1])


def interface_gaps(km, U: np.ndarray, n: int = 11) -> dict:
    """Largest distance between the deformed surfaces of neighbouring slabs along their shared edges
    (the slabs' parts are unjoined: the output surfaces may open), as a fraction of the tip deflection.

    For every slab face and its namesake on the next slab, points of the edge at the interface plane
    are projected onto each rest surface (closest points) and evaluated on both deformed surfaces."""
    parts = km.model.parts
    off = km.model.offsets()
    names = [p.name for p in parts]
    q = km.q0 + U
    worst = 0.0
    mean = []
    for i, nm in enumerate(names):
        if not nm.startswith("slab"):
            continue
        k, face = nm.split("_")
        nxt = f"slab{int(k[4:]) + 1}_{face}"
        if nxt not in names:
            continue
        j = names.index(nxt)
        box = parts[i].bounding_box()
        xe = box[1, 0]
        # edge points: the part's rest edge at x = xe
        t = np.linspace(0, 1, n)
        lo, hi = box[0].copy(), box[1].copy()
        P = lo[None, :] + t[:, None] * (hi - lo)[None, :]
        P[:, 0] = xe
        a = parts[i].with_control_points(q[off[i]:off[i + 1]])
        b = parts[j].with_control_points(q[off[j]:off[j + 1]])
        _, pa = parts[i].closest_points(P)
        _, pb = parts[j].closest_points(P)
        xa = a.evaluate(pa[:, 0], pa[:, 1])
        xb = b.evaluate(pb[:, 0], pb[:, 1])
        d = np.linalg.norm(xa - xb, axis=1)
        worst = max(worst, float(d.max()))
        mean.append(float(d.mean()))
    tip = float(-U[off[-2]:off[-1], 1].mean())
    return {"max_gap_over_tip": worst / tip, "mean_gap_over_tip": float(np.mean(mean)) / tip}
