"""The preprocessed operators the mechanics needs, as plain arrays (cacheable on disk).

A :class:`Discretisation` is what remains of a
:class:`~smem_core.pipeline.KinematicModel` once the mechanics is concerned:
sparse operators from the control points to positions and deformation
gradients at the quadrature points and to positions at the surface samples,
the quadrature volumes and sample areas, and a few facts per point used to
assign materials. It holds no taichi objects or callables, so
:meth:`Discretisation.save` / :meth:`Discretisation.load` write and read it
as one ``.npz`` file (the preprocessing cache of :mod:`smem_core.simulation`).

Scalar operators act on control points ``Q`` (N, 3) column by column (the
x, y and z components share them); ``Z = Pi Q`` (n_z, 3) are the fits' coefficients:

- ``Pi`` (n_z, N):   the fitting operator
- ``Gamma`` (k, n_z): positions at the quadrature points, ``x = Gamma Z``;
  ``Gq = Gamma Pi`` (k, N)
- ``G`` (3k, n_z):   ``F_i[c, d] = (G Z)[d k + i, c]``; ``Dq = G Pi`` (3k, N)
- ``Sq`` (S, N):     ``Gamma(X_s) Pi``, the fitted map at the surface samples
- ``So`` (S, N):     each sample's own part's polynomial (weight one) composed with ``Pi``
- ``J``  (S, N):     the samples themselves, ``b = J Q``

Products with the deformation gradients go through ``G`` and ``Pi``
(fewer non-zeros than ``Dq``: a point touches the coefficients of the parts
with weight there, while ``Dq`` spreads each origin's translation over all of
its parts' control points); ``Dq`` is formed when asked for (the dense
stiffness assembly groups points by its stencils).

Units: lengths are in ``unit`` metres (the model's length unit); :meth:`in_metres`
returns the same discretisation with lengths in metres.

Positions (``q0``, ``points``, ``sample_points``) are about the model-local ``origin``
(:func:`smem_core.stages.geometry.local_origin`); a position given in scene coordinates
(a region's box, a load's point, a rotation's centre) is ``X - origin`` here (:meth:`local`).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import SmemError

#: bump when the saved layout changes (old cache files are then recomputed)
FORMAT_VERSION = 2

#: direction of the rays that decide which part surfaces enclose a point (generic, to avoid edges)
INSIDE_RAY = np.array([0.5377, 0.2347, 0.8099]) / np.linalg.norm([0.5377, 0.2347, 0.8099])

_CSR = ("Gamma", "G", "Pi", "Sq", "So", "J", "crossings", "winding")
_ARRAYS = ("q0", "points", "volumes", "sample_points", "sample_areas", "sample_parts", "part_offsets",
           "dominant_part")


@dataclass(frozen=True)
class BodyRange:
    """Where one body of a multi-body discretisation (:meth:`Discretisation.concatenate`) lies in it:
    half-open index ranges ``(start, stop)`` of its control points, parts, fit coefficients (rows of Pi),
    quadrature points and surface samples; ``length``: the body's own length (its bounding-box diagonal) [unit]."""

    name: str
    control_points: tuple[int, int]
    parts: tuple[int, int]
    coefficients: tuple[int, int]
    points: tuple[int, int]
    samples: tuple[int, int]
    length: float = 0.0

    def slice(self, what: str) -> slice:
        a, b = getattr(self, what)
        return slice(int(a), int(b))

    def to_json(self) -> dict:
        return {"name": self.name, "length": self.length, **{k: list(getattr(self, k)) for k in
                                      ("control_points", "parts", "coefficients", "points", "samples")}}

    @classmethod
    def from_json(cls, d: dict) -> "BodyRange":
        return cls(name=str(d["name"]), length=float(d["length"]), **{k: (int(d[k][0]), int(d[k][1])) for k in
                                           ("control_points", "parts", "coefficients", "points", "samples")})


@dataclass(frozen=True)
class Discretisation:
    """Operators and weights of one preprocessed model (see the module docs for the operators).

    q0:            (N, 3) rest control points [unit]
    points:        (k, 3) quadrature points [unit]; volumes (k,) [unit^3]
    sample_points: (S, 3) surface samples [unit]; sample_areas (S,) [unit^2]; sample_parts (S,)
    part_offsets:  (P + 1,) first control point of each part
    part_names:    names of the parts ("" where unnamed)
    crossings:     (k, P) CSR, number of crossings of part p by the ray from point k along
                   :data:`INSIDE_RAY`; winding (k, P): their signed sum (+1 leaving)
    dominant_part: (k,) the part with the largest blending weight at each point
    length:        the model's bounding-box diagonal [unit]
    unit:          metres per model length unit
    order:         fit order; report: JSON-ready facts; timings: seconds per preprocessing stage
    origin:        (3,) the model-local origin [unit]: scene coordinates are positions here plus ``origin``
    bodies:        the bodies of a multi-body scene (:class:`BodyRange`, in order); () for one body
    """

    q0: np.ndarray
    Gamma: sp.csr_matrix
    G: sp.csr_matrix
    Pi: sp.csr_matrix
    Sq: sp.csr_matrix
    So: sp.csr_matrix
    J: sp.csr_matrix
    points: np.ndarray
    volumes: np.ndarray
    sample_points: np.ndarray
    sample_areas: np.ndarray
    sample_parts: np.ndarray
    part_offsets: np.ndarray
    part_names: tuple
    crossings: sp.csr_matrix
    winding: sp.csr_matrix
    dominant_part: np.ndarray
    length: float
    unit: float = 1.0
    order: int = 2
    report: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bodies: tuple = ()

    # ------------------------------------------------------------------ sizes
    @property
    def n_control_points(self) -> int:
        return int(self.q0.shape[0])

    @property
    def n_dofs(self) -> int:
        return 3 * self.n_control_points

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_parts(self) -> int:
        return int(self.part_offsets.shape[0] - 1)

    def part_label(self, p: int) -> str:
        name = self.part_names[p] if p < len(self.part_names) else ""
        return f"part {p} ({name!r})" if name else f"part {p}"

    def local(self, X) -> np.ndarray:
        """Scene coordinates X (..., 3) [unit] as positions of this discretisation: ``X - origin``."""
        return np.asarray(X, dtype=float) - self.origin

    def part_of_control_points(self) -> np.ndarray:
        """(N,) the part each control point belongs to."""
        return np.repeat(np.arange(self.n_parts), np.diff(self.part_offsets))

    # ------------------------------------------------------------------ operators
    @cached_property
    def Gq(self) -> sp.csr_matrix:
        """(k, N) ``Gamma Pi``: positions at the quadrature points from the control points."""
        return sp.csr_matrix(self.Gamma @ self.Pi)

    @cached_property
    def Dq(self) -> sp.csr_matrix:
        """(3k, N) ``G Pi``: deformation gradients from the control points (row ``d k + i``)."""
        return sp.csr_matrix(self.G @ self.Pi)

    def position_operator(self) -> sp.csr_matrix:
        """(3k, 3N) flattened positions at the quadrature points from flattened control points."""
        return sp.kron(self.Gq, sp.identity(3, format="csr"), format="csr")

    def gradient_operator(self) -> sp.csr_matrix:
        """(9k, 3N) row-major deformation gradients from flattened control points
        (row ``9 i + 3 c + d`` is ``F_i[c, d]``)."""
        from ..kinematics.deformation import expand_gradient

        return expand_gradient(self.Dq)

    def deformation_gradients(self, q: np.ndarray) -> np.ndarray:
        """(k, 3, 3) ``F`` at the quadrature points for control points q (N, 3)."""
        Q = np.asarray(q, dtype=float).reshape(-1, 3)
        k = self.n_points
        D = np.asarray(self.G @ (self.Pi @ Q))  # (3k, 3): [d k + i, c]
        return D.reshape(3, k, 3).transpose(1, 2, 0)

    # ------------------------------------------------------------------ units
    def in_metres(self) -> "Discretisation":
        """The same discretisation with lengths in metres (``unit == 1``)."""
        s = float(self.unit)
        if s == 1.0:
            return self
        return replace(
            self, q0=self.q0 * s, G=sp.csr_matrix(self.G / s), points=self.points * s,
            volumes=self.volumes * s ** 3, sample_points=self.sample_points * s,
            sample_areas=self.sample_areas * s ** 2, length=self.length * s, unit=1.0,
            origin=np.asarray(self.origin, dtype=float) * s,
            bodies=tuple(replace(b, length=b.length * s) for b in self.bodies),
        )

    def with_unit(self, unit: float) -> "Discretisation":
        """The same data, declared to be in ``unit`` metres per length unit."""
        if not (np.isfinite(unit) and unit > 0):
            raise SmemError(f"length unit must be a positive number of metres, got {unit!r}")
        return replace(self, unit=float(unit))

    # ------------------------------------------------------------------ building
    @classmethod
    def from_kinematic_model(cls, km) -> "Discretisation":
        """Collect the operators of a :class:`~smem_core.pipeline.KinematicModel` and compute the
        ones at the surface samples (``Gamma(X_s) Pi``, timed as ``"sample_operator"``) and the
        point-in-part facts for material assignment (``"inside"``)."""
        timings = dict(km.timings)
        Pi = sp.csr_matrix(km.Pi)
        t0 = time.perf_counter()
        Xs = km.sample_points()
        Gs, _ = km.operators_at(Xs, with_gradient=False)
        Sq = sp.csr_matrix(Gs @ Pi)
        from ..kinematics.coupling import own_operator

        So = sp.csr_matrix(own_operator(km.fit, km.samples) @ Pi)
        timings["sample_operator"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        crossings, winding = _crossings(km.rest.caster, km.quadrature_points, len(km.model.parts))
        W = km.weights.values.tocsr()
        dominant = np.asarray(W.argmax(axis=1)).reshape(-1).astype(np.int64)
        timings["inside"] = time.perf_counter() - t0
        timings["total"] = float(sum(v for k, v in timings.items() if k != "total"))
        parts = [s.points.shape[0] for s in km.samples]
        sample_parts = np.repeat(np.arange(len(parts)), parts)
        return cls(
            q0=np.asarray(km.q0, dtype=float).copy(), Gamma=sp.csr_matrix(km.Gamma), G=sp.csr_matrix(km.G), Pi=Pi,
            Sq=Sq, So=So, J=sp.csr_matrix(km.sample_basis()),
            points=np.asarray(km.quadrature_points, dtype=float), volumes=np.asarray(km.quadrature_volumes, dtype=float),
            sample_points=np.asarray(Xs, dtype=float), sample_areas=np.asarray(km.sample_areas(), dtype=float),
            sample_parts=sample_parts.astype(np.int64), part_offsets=np.asarray(km.model.offsets(), dtype=np.int64),
            part_names=tuple(getattr(p, "name", "") or "" for p in km.model.parts), crossings=crossings,
            winding=winding, dominant_part=dominant, length=float(km.rest.size), unit=1.0, order=int(km.order),
            report=dict(km.report), timings=timings,
            origin=np.asarray(getattr(km, "origin", np.zeros(3)), dtype=float).reshape(3).copy(),
        )

    # ------------------------------------------------------------------ several bodies
    def relocated(self, origin) -> "Discretisation":
        """The same discretisation about another origin (3,) [unit]: every position moved by
        ``self.origin - origin``. Exact for the mechanics: every operator acts on differences (the fits
        reproduce translations, the weights sum to one, F and the error term see no translation)."""
        origin = np.asarray(origin, dtype=float).reshape(3)
        d = np.asarray(self.origin, dtype=float) - origin
        if not np.any(d):
            return replace(self, origin=origin + 0.0)
        return replace(self, q0=self.q0 + d, points=self.points + d, sample_points=self.sample_points + d,
                       origin=origin + 0.0)

    @classmethod
    def concatenate(cls, discs, names=None, origin=None) -> "Discretisation":
        """One discretisation of several bodies ``discs`` (each preprocessed on its own, same unit), with
        block-diagonal operators (no operator couples two bodies), part, point and sample indices offset, and
        every position about one ``origin`` (3,) [unit] (default: :func:`common_origin` of the bodies).
        ``bodies`` records where each lies (:class:`BodyRange`; :meth:`body` takes one out again).

        G's rows are ordered ``d k + i`` (derivative d, point i): it is block-diagonal per derivative block."""
        discs = list(discs)
        if not discs:
            raise SmemError("concatenate: no discretisation to concatenate")
        names = [f"body{i}" for i in range(len(discs))] if names is None else [str(n) for n in names]
        units = {float(d.unit) for d in discs}
        if len(units) > 1:
            raise SmemError(f"concatenate: the bodies' discretisations have different length units {sorted(units)}")
        origin = common_origin(discs) if origin is None else np.asarray(origin, dtype=float).reshape(3)
        moved = [d.relocated(origin) for d in discs]
        ks = [d.n_points for d in moved]
        G = sp.vstack([sp.block_diag([d.G[c * k:(c + 1) * k] for d, k in zip(moved, ks)], format="csr")
                       for c in range(3)], format="csr")

        def block(name):
            return sp.csr_matrix(sp.block_diag([getattr(d, name) for d in moved], format="csr"))

        def cat(name):
            return np.concatenate([np.asarray(getattr(d, name)) for d in moved])

        bodies, at = [], np.zeros(5, dtype=np.int64)
        part_base = []
        for name, d in zip(names, moved):
            size = np.array([d.n_control_points, d.n_parts, d.Pi.shape[0], d.n_points, d.sample_points.shape[0]])
            part_base.append(int(at[1]))
            r = [(int(a), int(a + n)) for a, n in zip(at, size)]
            bodies.append(BodyRange(name, *r, length=float(d.length)))
            at = at + size
        offsets = np.concatenate([[0]] + [d.part_offsets[1:] + b.control_points[0] for d, b in zip(moved, bodies)])
        timings: dict = {}
        for d in moved:
            for key, v in d.timings.items():
                timings[key] = timings.get(key, 0.0) + float(v)
        lo = np.min([d.q0.min(axis=0) for d in moved], axis=0)
        hi = np.max([d.q0.max(axis=0) for d in moved], axis=0)
        orders = {int(d.order) for d in moved}
        return cls(
            q0=cat("q0"), Gamma=block("Gamma"), G=G, Pi=block("Pi"), Sq=block("Sq"), So=block("So"), J=block("J"),
            points=cat("points"), volumes=cat("volumes"), sample_points=cat("sample_points"),
            sample_areas=cat("sample_areas"),
            sample_parts=np.concatenate([d.sample_parts + p for d, p in zip(moved, part_base)]).astype(np.int64),
            part_offsets=offsets.astype(np.int64), part_names=tuple(n for d in moved for n in d.part_names),
            crossings=block("crossings"), winding=block("winding"),
            dominant_part=np.concatenate([d.dominant_part + p for d, p in zip(moved, part_base)]).astype(np.int64),
            # the bounding-box diagonal of all the bodies' control points (each body keeps its own: body(i).length)
            length=max(float(np.linalg.norm(hi - lo)), max(d.length for d in moved)),
            unit=units.pop(), order=orders.pop() if len(orders) == 1 else max(orders),
            report={"bodies": [{"name": n, **d.report} for n, d in zip(names, moved)]}, timings=timings,
            origin=origin + 0.0, bodies=tuple(bodies),
        )

    def body(self, i: int) -> "Discretisation":
        """Body ``i`` of a multi-body discretisation as a discretisation of its own (about the common origin:
        positions as in this one); this one for a discretisation of one body (``i`` 0)."""
        if not self.bodies:
            if i != 0:
                raise IndexError(f"body {i}: the discretisation has one body")
            return self
        b = self.bodies[i]
        c, p, z, k, s = (b.slice(w) for w in ("control_points", "parts", "coefficients", "points", "samples"))
        K = self.n_points
        G = sp.vstack([self.G[d * K + k.start:d * K + k.stop, z] for d in range(3)], format="csr")
        return replace(
            self, q0=self.q0[c], Gamma=sp.csr_matrix(self.Gamma[k, z]), G=sp.csr_matrix(G),
            Pi=sp.csr_matrix(self.Pi[z, c]), Sq=sp.csr_matrix(self.Sq[s, c]), So=sp.csr_matrix(self.So[s, c]),
            J=sp.csr_matrix(self.J[s, c]), points=self.points[k], volumes=self.volumes[k],
            sample_points=self.sample_points[s], sample_areas=self.sample_areas[s],
            sample_parts=self.sample_parts[s] - p.start, part_offsets=self.part_offsets[p.start:p.stop + 1] - c.start,
            part_names=self.part_names[p], crossings=sp.csr_matrix(self.crossings[k, p]),
            winding=sp.csr_matrix(self.winding[k, p]), dominant_part=self.dominant_part[k] - p.start,
            length=float(b.length), report=dict((self.report.get("bodies") or [{}] * len(self.bodies))[i]), timings={},
            bodies=(),
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write to ``path`` (an ``.npz`` file; written as is, callers make it atomic)."""
        arrays: dict[str, np.ndarray] = {}
        for name in _CSR:
            m = sp.csr_matrix(getattr(self, name))
            arrays[f"{name}__data"] = m.data
            arrays[f"{name}__indices"] = m.indices
            arrays[f"{name}__indptr"] = m.indptr
            arrays[f"{name}__shape"] = np.asarray(m.shape, dtype=np.int64)
        for name in _ARRAYS:
            arrays[name] = np.asarray(getattr(self, name))
        from ..output import json_safe

        meta = {"format_version": FORMAT_VERSION, "part_names": list(self.part_names), "length": self.length,
                "unit": self.unit, "order": self.order, "origin": [float(x) for x in self.origin],
                "report": json_safe(self.report),
                "timings": json_safe(self.timings), "bodies": [b.to_json() for b in self.bodies]}
        arrays["meta"] = np.array(json.dumps(meta))
        with open(path, "wb") as f:
            np.savez(f, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "Discretisation":
        """Read a file written by :meth:`save`; ``ValueError`` if it is not one of this version."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("format_version") != FORMAT_VERSION:
                raise ValueError(f"{path}: cache format {meta.get('format_version')!r}, expected {FORMAT_VERSION}")
            kw = {}
            for name in _CSR:
                shape = tuple(int(x) for x in data[f"{name}__shape"])
                kw[name] = sp.csr_matrix((data[f"{name}__data"], data[f"{name}__indices"], data[f"{name}__indptr"]),
                                         shape=shape)
            for name in _ARRAYS:
                kw[name] = np.array(data[name])
        return cls(part_names=tuple(meta["part_names"]), length=float(meta["length"]), unit=float(meta["unit"]),
                   order=int(meta["order"]), report=dict(meta["report"]), timings=dict(meta["timings"]),
                   origin=np.asarray(meta.get("origin", [0.0, 0.0, 0.0]), dtype=float).reshape(3),
                   bodies=tuple(BodyRange.from_json(b) for b in meta.get("bodies", [])), **kw)


def _crossings(caster, points: np.ndarray, n_parts: int) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Per (point, part): crossings of the ray from the point along :data:`INSIDE_RAY`, and their signed sum."""
    k = points.shape[0]
    if k == 0:
        z = sp.csr_matrix((0, n_parts))
        return z, z
    d = np.broadcast_to(INSIDE_RAY, points.shape).copy()
    hits = caster.all_hits(points, d, t_min=0.0)
    ones = np.ones(len(hits))
    count = sp.csr_matrix((ones, (hits.ray, hits.part.astype(np.int64))), shape=(k, n_parts))
    signed = sp.csr_matrix((hits.sign.astype(float), (hits.ray, hits.part.astype(np.int64))), shape=(k, n_parts))
    count.sum_duplicates()
    signed.sum_duplicates()
    return count, signed


def common_origin(discs) -> np.ndarray:
    """(3,) [unit] the origin several bodies are simulated about: the model-local origin
    (:func:`smem_core.stages.geometry.local_origin`) of all their control points in scene coordinates."""
    from ..geometry import points_origin

    return points_origin(np.concatenate([np.asarray(d.q0) + np.asarray(d.origin, dtype=float) for d in discs]))
