"""Contact that never penetrates: the IPC barrier of IPC Toolkit (``ipctk``) on the model's tessellation.

The contact surface's vertices are a fixed sparse linear map of the control
points, ``x = B q`` (:mod:`.surface`); IPC Toolkit takes B as the collision
mesh's displacement map, so its barrier gradient and Hessian come back in
control-point DOFs. The energy is ``kappa sum_c a_c b(d_c)`` over the
vertex-plane and (with ``self_contact``) surface-surface pairs c closer than
``dhat``, with IPC's log barrier b, area weights a_c [m^2] and the barrier
stiffness kappa [J/m^6], set from a contact pressure (by default a tenth of the
Young's modulus) so that the surfaces then stay ``dhat / 10`` apart, and
doubled (IPC's adaptive rule) while the distance keeps falling below 1e-9 of
the model length. Continuous
collision detection bounds every line-search step, so no iterate crosses a
surface. IPC Toolkit runs on one thread, so that runs repeat (and resume) bit
for bit. Parts of the surface closer than ``self_exclusion`` (default dhat)
at rest, the rims where patches meet, never collide with each other.
"""
from __future__ import annotations

import functools

import numpy as np
import scipy.sparse as sp

from smem_core.errors import SmemError
from smem_core.params import Param
from smem_core.stages import Term

from .surface import (OBSTACLES_PARAM, PLANES_PARAM, RESOLUTION_PARAM, contact_surface, obstacle_meshes,
                      obstacle_motions, obstacle_velocities, plane_motions, plane_velocities, planes_at, planes_of)


@functools.cache
def _ipctk():
    """IPC Toolkit, kept on one thread (imported once)."""
    try:
        import ipctk
    except ImportError as exc:  # pragma: no cover - ipctk is a core dependency
        raise SmemError(f'term "ipc" needs IPC Toolkit: pip install ipctk ({exc})') from None
    # ipctk sums the contact gradients on several threads in a varying order: two identical runs then differ
    # by 1e-17 and a resumed run no longer equals an uninterrupted one; smem keeps it on one thread
    ipctk.set_num_threads(1)
    return ipctk


class IpcContact(Term):
    """IPC barrier contact with static planes and (optionally) the model itself; never penetrates."""

    type = "ipc"
    bounds_steps = True
    params = {
        "planes": PLANES_PARAM,
        "obstacles": OBSTACLES_PARAM,
        "self_contact": Param("boolean", "also keep the model's surface from passing through itself", default=True),
        "dhat": Param("json", "distance at which the barrier starts; null: 1e-3 of the model length",
                      unit="model length", default=None, schema={"type": ["number", "null"], "exclusiveMinimum": 0}),
        "pressure": Param("json", "the contact pressure at which the barrier holds surfaces dhat/10 apart (it sets "
                          "the barrier stiffness; lower pressures leave a wider gap, up to dhat); null: 0.1 E (E the "
                          "mean Young's modulus)", unit="Pa", default=None,
                          schema={"type": ["number", "null"], "exclusiveMinimum": 0}),
        "adaptive": Param("boolean", "double the barrier stiffness (up to 1e4 times) while the distance keeps "
                          "falling below 1e-9 of the model length (IPC's rule)", default=True),
        "self_exclusion": Param("json", "parts of the surface closer than this at rest never collide with each other "
                                "(the rims where patches meet); null: dhat", unit="model length",
                                default=None, schema={"type": ["number", "null"], "minimum": 0}),
        "friction": Param("number", "Coulomb friction coefficient mu of every contact without its own (a plane's, "
                          "an obstacle's, pair_friction's; 0: frictionless); smoothed and lagged as in IPC: the "
                          "normal forces and tangent bases are those at the start of each step. Dynamic integrators "
                          "only (a static solve has no velocity)", default=0.0, minimum=0),
        "pair_friction": Param(
            "json", 'the Coulomb coefficient of the contacts between two bodies of a multi-body scene (or of a body '
            'with itself: the same body twice): [{"bodies": ["a", "b"], "friction": 0.2}, ...], a body by its name '
            "or its index in bodies (0 for a one-body scene); other body pairs take the term's friction",
            default=[], schema={"type": "array", "items": {
                "type": "object", "additionalProperties": False, "required": ["bodies", "friction"],
                "properties": {"bodies": {"type": "array", "minItems": 2, "maxItems": 2,
                                          "items": {"type": ["string", "integer"]}},
                               "friction": {"type": "number", "minimum": 0}}}}),
        "friction_velocity": Param("json", "sliding speed below which friction is static (IPC's eps_v; smaller holds "
                                   "stiction tighter and needs more Newton iterations); null: 1e-3 model lengths per "
                                   "second", unit="model length/s", default=None,
                                   schema={"type": ["number", "null"], "exclusiveMinimum": 0}),
        "resolution": RESOLUTION_PARAM,
    }

    # ------------------------------------------------------------------ setup
    def bind(self, ctx, where):
        super().bind(ctx, where)
        ipctk = _ipctk()
        self.planes = planes_of(self.config["planes"], ctx, where)
        self.planes0 = list(self.planes)
        self.plane_velocities = plane_velocities(self.config["planes"], ctx, where)
        self.plane_motions = plane_motions(self.config["planes"], ctx, where)
        s = self.surface = contact_surface(ctx, self.config["resolution"], where)
        self.dhat = float(1e-3 * ctx.length if self.config["dhat"] is None else self.config["dhat"] * ctx.unit)
        # obstacle meshes join the collision mesh as vertices the control points do not move (zero rows of the
        # displacement map); obstacle-obstacle pairs are filtered out
        self.n_model = s.rest.shape[0]
        rest, tris, rows = [s.rest], [s.triangles.astype(np.int64)], [sp.csr_matrix(s.basis)]
        n = self.n_model
        moves, self.obstacle_starts = [], []
        for (X, T), vel in zip(obstacle_meshes(self.config["obstacles"], ctx, where, ctx.base_dir),
                               obstacle_velocities(self.config["obstacles"], ctx, where)):
            moves.append(np.repeat(vel[None, :], X.shape[0], axis=0))
            self.obstacle_starts.append(n)
            rest.append(X)
            tris.append(T + n)
            rows.append(sp.csr_matrix((X.shape[0], s.basis.shape[1])))
            n += X.shape[0]
        self.obstacle_vertices = np.concatenate(rest[1:]) if len(rest) > 1 else np.zeros((0, 3))
        self.obstacles0 = self.obstacle_vertices.copy()
        self.obstacle_motion = np.concatenate(moves) if moves else np.zeros((0, 3))
        # keyframed meshes: (vertex slice, centroid [m], keyframes), rotated about their placed centroid
        self.obstacle_keys = []
        for k, m in enumerate(obstacle_motions(self.config["obstacles"], ctx, where)):
            if m is not None:
                a = self.obstacle_starts[k] - self.n_model
                b = a + rest[k + 1].shape[0]
                used = np.unique(tris[k + 1]) - self.n_model - a
                self.obstacle_keys.append((slice(a, b), rest[k + 1][used].mean(axis=0), m))
        self.plane_moving = [bool(np.any(v)) or m is not None for v, m in zip(self.plane_velocities,
                                                                             self.plane_motions)]
        self.moving = bool(np.any(self.obstacle_motion) or any(self.plane_moving) or self.obstacle_keys)
        self.basis = sp.csr_matrix(sp.vstack(rows))
        faces = np.asfortranarray(np.concatenate(tris), dtype=np.int32)
        edges = np.asfortranarray(ipctk.edges(faces), dtype=np.int32)
        mesh = ipctk.CollisionMesh(np.asfortranarray(np.concatenate(rest)), edges, faces, sp.csc_matrix(self.basis))
        self.mesh = mesh
        self._place(0.0)  # keyframes may place an obstacle elsewhere at t = 0
        self._static = ipctk.make_static_obstacle_filter(self.n_model)
        self.vertex_body = self._vertex_bodies(ctx)
        if self.config["self_contact"]:
            self._exclude_rest_contacts(ctx, where)
        else:
            # model vertices one patch (no self pairs), each obstacle vertex its own: model-obstacle pairs only
            patches = np.concatenate([np.zeros(self.n_model), 1 + np.arange(self.obstacle_vertices.shape[0])])
            mesh.can_collide = ipctk.make_vertex_patches_filter(patches.astype(np.int32)) & self._static
        self.barrier = ipctk.BarrierPotential(self.dhat, 1.0)
        # Coulomb coefficients: the term's by default, each plane's, obstacle's and pair of bodies' own where given
        self.mu = float(self.config["friction"])
        self.plane_mu = [float(p.get("friction", self.mu)) for p in self.config["planes"]]
        self.obstacle_mu = [float(o.get("friction", self.mu)) for o in self.config["obstacles"]]
        self.pair_mu = self._pair_friction(ctx, where)
        self.per_pair = any(m != self.mu for m in self.plane_mu + self.obstacle_mu + list(self.pair_mu.values()))
        ev = self.config["friction_velocity"]
        self.eps_v = float(1e-3 * ctx.length if ev is None else ev * ctx.unit)
        every = [self.mu, *self.plane_mu, *self.obstacle_mu, *self.pair_mu.values()]
        self.friction = ipctk.FrictionPotential(self.eps_v) if max(every) > 0 else None
        self._lagged = None  # (V at the step's start, dt, tangential collisions)
        p = self.config["pressure"]
        self.pressure = float(0.1 * ctx.youngs_modulus if p is None else p)
        self.adaptive = bool(self.config["adaptive"])
        self.kappa = self.kappa_max = None
        self.prev_distance = None
        self._kept = None
        self._ccd = None
        bad = self.invalid(ctx.q0)
        if bad:
            raise SmemError(f"{where}: the model at rest {bad}; move the planes (or the model), or set "
                            "self_contact to false for a model whose parts overlap")

    def _vertex_bodies(self, ctx) -> np.ndarray:
        """(collision-mesh vertices,) int: each vertex's body (that of the control points moving it; 0 for a
        one-body model), -1 for obstacle vertices."""
        body = np.full(self.basis.shape[0], -1, dtype=np.int64)
        body[:self.n_model] = 0
        starts = [b.control_points[0] for b in getattr(ctx.disc, "bodies", ())]
        if starts:
            B = sp.csr_matrix(self.basis)
            lead = B.indices[B.indptr[:-1][np.diff(B.indptr) > 0]]
            body[np.diff(B.indptr) > 0] = np.searchsorted(starts, lead, side="right") - 1
        return body

    def _pair_friction(self, ctx, where) -> dict:
        """``{(i, j) (i <= j body indices): mu}`` of the ``pair_friction`` parameter; a body named by a name or
        index the scene lacks, or a pair given twice, is an error naming its JSON path."""
        names = [b.name for b in getattr(ctx.disc, "bodies", ())]
        n = max(1, len(names))
        valid = f"indices 0..{n - 1}" + (f" or names {names}" if names else " (a one-body scene has only body 0)")
        out: dict = {}
        for k, entry in enumerate(self.config["pair_friction"]):
            ids = []
            for j, b in enumerate(entry["bodies"]):
                at = f"{where}.pair_friction[{k}].bodies[{j}]"
                if isinstance(b, bool) or not isinstance(b, (int, str)):
                    raise SmemError(f"{at}: {b!r} is not a body: give {valid}")
                if isinstance(b, str):
                    if b not in names:
                        raise SmemError(f"{at}: no body is named {b!r}: give {valid}")
                    ids.append(names.index(b))
                elif not 0 <= b < n:
                    raise SmemError(f"{at}: no body has index {b}: give {valid}")
                else:
                    ids.append(int(b))
            key = (min(ids), max(ids))
            if key in out:
                raise SmemError(f"{where}.pair_friction[{k}]: the bodies {key} have a coefficient already "
                                f"({where}.pair_friction[{out[key][1]}]); give each pair once")
            out[key] = (float(entry["friction"]), k)
        return {key: mu for key, (mu, _k) in out.items()}

    def _exclude_rest_contacts(self, ctx, where) -> None:
        """Surface primitives closer than ``self_exclusion`` at rest are the same surface (the shared rims of
        adjacent patches, whose tessellations need not match) and never collide: their vertex pairs are
        filtered out. Repeated until the rest state has no pair that close (a filtered pair can expose another)."""
        ipctk = _ipctk()
        r = self.config["self_exclusion"]
        r = self.dhat if r is None else float(r) * ctx.unit
        rest = np.asfortranarray(self._vertices(ctx.q0))
        # of a multi-body model, only pairs within one body are the same surface: bodies that start close stay
        # in contact
        body = self.vertex_body
        excluded: dict = {}
        self.mesh.can_collide = self._static
        for _ in range(8):
            cand = ipctk.Candidates()
            cand.build(self.mesh, rest, r)
            col = ipctk.NormalCollisions()
            col.build(cand, self.mesh, rest, r)
            pairs = set()
            for c in range(len(col)):
                ids = [int(i) for i in col[c].vertex_ids(self.mesh.edges, self.mesh.faces) if int(i) >= 0]
                pairs.update((min(i, j), max(i, j)) for i in ids for j in ids if i != j)
            pairs -= set(excluded)
            pairs = {(i, j) for i, j in pairs if body[i] == body[j] >= 0}  # never a model-obstacle pair
            if not pairs:
                break
            excluded.update({p: False for p in pairs})
            self.mesh.can_collide = ipctk.make_sparse_filter(excluded, True) & self._static
        self.excluded_pairs = len(excluded)

    def _collisions(self, q):
        """The vertices and the collision set at q (kept for the last q)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if self._kept is not None and np.array_equal(self._kept[0], q):
            return self._kept[1], self._kept[2]
        ipctk = _ipctk()
        V = np.asfortranarray(self._vertices(q))
        cand = ipctk.Candidates()
        cand.build(self.mesh, V, self.dhat)
        col = ipctk.NormalCollisions()
        col.use_area_weighting = True
        col.build(cand, self.mesh, V, self.dhat)
        if self.planes and self.obstacle_vertices.size:
            # ipctk pairs every vertex with the planes, the static obstacles' too (its obstacle filter covers
            # mesh pairs only): an obstacle resting on a plane would add an infinite barrier the control
            # points cannot change; only the model's vertices meet the planes
            col.pv_collisions = [c for c in col.pv_collisions if c.vertex_id < self.n_model]
        self._kept = (q.copy(), V, col)
        return V, col

    def _vertices(self, q) -> np.ndarray:
        """(nv + obstacle vertices, 3) collision-mesh vertices [m] at control points q (flat, metres)."""
        V = self.surface.vertices(q)
        return np.concatenate([V, self.obstacle_vertices]) if self.obstacle_vertices.size else V

    def invalid(self, q) -> str | None:
        """None where q is admissible; else what is wrong (a vertex on or below a plane, the surface crossed)."""
        V = self.surface.vertices(q)
        for i, (p, n) in enumerate(self.planes):
            s = (V - p) @ n
            if s.min() <= 0:
                hint = (" (a moving plane went farther in one step than its gap to the model, about dhat/10 in "
                        "contact: use more steps or a smaller dt)") if self.plane_moving[i] else ""
                return f"has {int(np.sum(s <= 0))} surface points on or behind planes[{i}]{hint}"
        if (self.config["self_contact"] or self.obstacle_vertices.size) and \
                _ipctk().has_intersections(self.mesh, np.asfortranarray(self._vertices(q))):
            hint = (" (a moving obstacle may have gone farther in one step than its gap to the model: use more steps "
                    "or a smaller dt)") if self.moving else ""
            return "has a surface that passes through itself or an obstacle (or parts that overlap)" + hint
        return None

    def contact_audit(self, q) -> dict:
        """Every surface point strictly in front of every plane, and IPC Toolkit's own intersection test
        (``ipctk.has_intersections``: edges through triangles) on the whole collision mesh, model and obstacles,
        under the mesh's pair filter (the rims excluded at rest; without ``self_contact`` the model's own pairs
        too); with the smallest gap. :meth:`invalid` skips the mesh test of a model without self-contact or
        obstacles, this never does."""
        V = self.surface.vertices(q)
        crossing = []
        for i, (p, n) in enumerate(self.planes):
            behind = int(np.sum((V - p) @ n <= 0))
            if behind:
                crossing.append(f"{behind} surface points on or behind planes[{i}]")
        if _ipctk().has_intersections(self.mesh, np.asfortranarray(self._vertices(q))):
            crossing.append("edges of the collision mesh pass through its triangles (ipctk.has_intersections)")
        return {"crossing": "; ".join(crossing) or None, "min_distance_m": self.min_distance(q)}

    def min_distance(self, q) -> float:
        """The smallest distance [m] of any pair closer than dhat (inf when there is none)."""
        V, col = self._collisions(q)
        return float(np.sqrt(col.compute_minimum_distance(self.mesh, V))) if len(col) else float("inf")

    # ------------------------------------------------------------------ per step
    def set_time(self, t_end):
        """Planes and obstacle meshes with a velocity or keyframes move to where they are at ``t_end``."""
        if not self.moving:
            return
        self._place(float(t_end))
        self._kept = None

    def _place(self, t: float) -> None:
        """The planes and obstacle meshes where they are at time t [s] (their rest places when nothing moves)."""
        self.planes = planes_at(self.planes0, self.plane_velocities, self.plane_motions, t)
        self.mesh.planes = [_ipctk().Hyperplane(n, p) for p, n in self.planes]
        V = self.obstacles0 + self.obstacle_motion * t if np.any(self.obstacle_motion) else self.obstacles0.copy()
        for rows, centre, keys in self.obstacle_keys:
            V[rows] = keys.move(self.obstacles0[rows], centre, t)
        self.obstacle_vertices = V

    def begin_step(self, q, v, t, dt):
        if self.kappa is None:
            self.kappa = self.kappa_max = self.kappa_for(self.pressure)
            if self.adaptive:
                self.kappa_max = 1e4 * self.kappa
        if self.adaptive:
            self._adapt(q)
        self._lag_friction(q, dt)

    def _lag_friction(self, q, dt) -> None:
        """Friction's lagged data for the step from q: the tangent bases and normal force magnitudes of the
        contacts there (IPC's lagged friction), and the positions the step's sliding is measured from."""
        self._lagged = None
        if self.friction is None or not dt:
            return
        ipctk = _ipctk()
        V, col = self._collisions(q)
        tcol = ipctk.TangentialCollisions()
        if len(col):
            tcol.build(self.mesh, V, col, ipctk.BarrierPotential(self.dhat, float(self.kappa)), self.mu)
            if self.per_pair:
                self._pair_coefficients(tcol)
        self._lagged = (np.array(V), float(dt), tcol)

    def _pair_coefficients(self, tcol) -> None:
        """Each contact's own Coulomb coefficient: its plane's, its obstacle mesh's, its pair of bodies' (in
        ``pair_friction``), or the term's."""
        starts = np.asarray(self.obstacle_starts, dtype=np.int64)
        for c in range(len(tcol)):
            pair = tcol[c]
            if hasattr(pair, "plane"):
                n, off = np.asarray(pair.plane.normal()).reshape(3), float(pair.plane.offset())
                # the plane whose normal and offset match (offset = -n . p in ipctk's Hyperplane)
                k = int(np.argmin([np.linalg.norm(n - m) + abs(off + m @ p) for p, m in self.planes]))
                mu = self.plane_mu[k]
            else:
                ids = [int(i) for i in pair.vertex_ids(self.mesh.edges, self.mesh.faces) if int(i) >= 0]
                ob = [i for i in ids if i >= self.n_model]
                if ob:
                    mu = self.obstacle_mu[int(np.searchsorted(starts, ob[0], side="right") - 1)]
                else:  # two primitives of the bodies (one body twice for self-contact)
                    bodies = self.vertex_body[ids]
                    mu = self.pair_mu.get((int(bodies.min()), int(bodies.max())), self.mu)
            pair.mu_s = pair.mu_k = mu
        tcol.reset_lagged_anisotropic_friction_coefficients()  # the potential reads the lagged copies of mu

    def _velocities(self, q):
        V0, dt, _ = self._lagged
        return np.asfortranarray((self._vertices(q) - V0) / dt)

    def _friction_active(self) -> bool:
        return self._lagged is not None and len(self._lagged[2]) > 0

    def _adapt(self, q) -> None:
        d = self.min_distance(q)
        if self.prev_distance is not None and np.isfinite(d) and np.isfinite(self.prev_distance):
            # IPC's rule: doubled while the distance keeps falling below 1e-9 of the model length
            self.kappa = _ipctk().update_barrier_stiffness(self.prev_distance, d, self.kappa_max, self.kappa,
                                                           self.ctx.length)
        self.prev_distance = d

    def kappa_for(self, pressure: float) -> float:
        """The barrier stiffness [J/m^6] at which a contact pressure ``pressure`` [Pa] holds the surfaces
        ``dhat / 10`` apart. IPC Toolkit's barrier is ``b(d^2, dhat^2) = -(d^2 - dhat^2)^2 ln(d^2 / dhat^2)``
        per unit area; its pressure ``kappa |db/dd|`` at d = dhat/10 is ``kappa * 0.198 dhat^3`` (2 d ln term
        and the square, evaluated exactly here)."""
        d, h = 0.1 * self.dhat, self.dhat
        dbdd = abs(float(_ipctk().barrier_first_derivative(d * d, h * h))) * 2.0 * d  # chain rule through d^2
        return float(pressure) / dbdd

    def lagged_state(self):
        nan = float("nan")
        return {"kappa": np.asarray(nan if self.kappa is None else self.kappa),
                "kappa_max": np.asarray(nan if self.kappa_max is None else self.kappa_max),
                "prev_distance": np.asarray(nan if self.prev_distance is None else self.prev_distance)}

    def restore_lagged_state(self, data):
        def num(key):
            x = float(data[key])
            return None if np.isnan(x) else x

        self.kappa, self.kappa_max, self.prev_distance = num("kappa"), num("kappa_max"), num("prev_distance")

    def _kappa(self) -> float:
        if self.kappa is None:  # evaluated before any step (a check): IPC's rule at the rest state
            self.begin_step(self.ctx.q0, np.zeros_like(self.ctx.q0), 0.0, None)
        return float(self.kappa)

    # ------------------------------------------------------------------ Term
    def valid(self, q):
        return self.invalid(q) is None

    def value(self, q):
        if not self.valid(q):
            return float("inf")
        V, col = self._collisions(q)
        e = self._kappa() * float(self.barrier(col, self.mesh, V)) if len(col) else 0.0
        if self._friction_active():
            # the incremental potential of friction: dt D(v), v = (x - x_t) / dt, whose x-gradient is D'(v)
            e += self._lagged[1] * float(self.friction(self._lagged[2], self.mesh, self._velocities(q)))
        return e

    def gradient(self, q):
        V, col = self._collisions(q)
        g = np.zeros(np.asarray(q).size)
        if len(col):
            g += self._kappa() * np.asarray(self.mesh.to_full_dof(self.barrier.gradient(col, self.mesh, V))).reshape(-1)
        if self._friction_active():
            gf = self.friction.gradient(self._lagged[2], self.mesh, self._velocities(q))
            g += np.asarray(self.mesh.to_full_dof(gf)).reshape(-1)
        return g

    def hessian(self, q, project=False):
        ipctk = _ipctk()
        V, col = self._collisions(q)
        n = np.asarray(q).size
        if not len(col) and not self._friction_active():
            return sp.csr_matrix((n, n))
        how = ipctk.PSDProjectionMethod.CLAMP if project else ipctk.PSDProjectionMethod.NONE
        H = sp.csr_matrix(self.mesh.to_full_dof(self.barrier.hessian(col, self.mesh, V, project_hessian_to_psd=how)))
        H = H * self._kappa()
        if self._friction_active():
            Hf = self.friction.hessian(self._lagged[2], self.mesh, self._velocities(q), project_hessian_to_psd=how)
            H = H + sp.csr_matrix(self.mesh.to_full_dof(Hf)) / self._lagged[1]
        return sp.csr_matrix(H)

    def max_step(self, q, dq):
        q = np.asarray(q, dtype=float).reshape(-1)
        V0 = np.asfortranarray(self._vertices(q))
        V1 = np.asfortranarray(self._vertices(q + np.asarray(dq, dtype=float).reshape(-1)))
        ipctk = _ipctk()
        if self._ccd is None:
            # additive CCD: conservative (0.9 of the time of impact), and on close, nearly parallel surfaces
            # far cheaper than the default interval-root-finding one (Tight Inclusion took seconds per call)
            self._ccd = ipctk.AdditiveCCD()
        return float(ipctk.compute_collision_free_stepsize(self.mesh, V0, V1, 0.0, None, self._ccd))

    def surface_forces(self, q):
        """The barrier's and friction's forces on the contact surface's vertices [N], at their rest positions."""
        V, col = self._collisions(q)
        f = np.zeros((self.n_model, 3))
        if len(col):
            f -= self._kappa() * np.asarray(self.barrier.gradient(col, self.mesh, V)).reshape(-1, 3)[:self.n_model]
        if self._friction_active():
            f -= np.asarray(self.friction.gradient(self._lagged[2], self.mesh,
                                                   self._velocities(q))).reshape(-1, 3)[:self.n_model]
        return self.surface.rest, f

    def report(self, q):
        """``contacts`` (pairs closer than dhat), ``self_contacts`` (of them, surface-surface), ``min_distance_m``,
        ``normal_force_N`` (the net force the planes and obstacles exert on the model: self-contact forces cancel
        in the sum),
        ``pair_force_N`` (half the sum of the vertices' contact force magnitudes: each pair's force once) and the
        barrier stiffness."""
        V, col = self._collisions(q)
        out = {"contacts": len(col), "self_contacts": 0, "min_distance_m": None, "normal_force_N": 0.0,
               "pair_force_N": 0.0, "friction_force_N": 0.0, "barrier_stiffness": self.kappa}
        if not len(col):
            return out
        # forces on the model's vertices (the obstacles' reactions left out)
        f = -self._kappa() * np.asarray(self.barrier.gradient(col, self.mesh, V)).reshape(-1, 3)[:self.n_model]
        out.update(self_contacts=len(col) - len(col.pv_collisions), min_distance_m=self.min_distance(q),
                   normal_force_N=float(np.linalg.norm(f.sum(axis=0))),
                   pair_force_N=float(0.5 * np.linalg.norm(f, axis=1).sum()))
        if self._friction_active():
            ff = -np.asarray(self.friction.gradient(self._lagged[2], self.mesh,
                                                     self._velocities(q))).reshape(-1, 3)[:self.n_model]
            out["friction_force_N"] = float(np.linalg.norm(ff.sum(axis=0)))
        return out
