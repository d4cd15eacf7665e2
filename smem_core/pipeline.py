"""Preprocessing: from a scene (or a model and stage objects) to a :class:`KinematicModel`.

Steps (docs/design.md section 2), each timed: surface samples; tessellation and
BVH; volume quadrature; blending weights (and their gradients) at the
quadrature points; deformation origins; the fitting operator ``Pi``; the
deformation operators ``Gamma`` and ``G`` at the quadrature points.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from .errors import SmemError
from .geometry import Model, Samples
from .kinematics.deformation import expand_gamma, expand_gradient, gradients, operators, positions
from .kinematics.fitting import Fit, build_fit
from .kinematics.rest import RestGeometry, build_rest_geometry, open_edges
from .kinematics.visibility import reduce_to_visible
from .kinematics.weights import BlendingWeights
from .stages.base import Stage
from .stages.origins import OriginAssignment, OriginStrategy
from .stages.quadrature import QuadratureRule, VolumeQuadrature
from .stages.weighting import WeightField, WeightingScheme

#: model boundary edges farther than this fraction of the model size from every other part are open
OPEN_TOLERANCE = 1e-6


@dataclass
class KinematicModel:
    """The preprocessed kinematics of a model: ``x(X) = Gamma(X) Pi q``, ``F(X) = G(X) Pi q``.

    Shapes: N control points (q is (N, 3)), k quadrature points, P parts,
    n_z = P * nm + O coefficient rows (see :mod:`smem_core.kinematics.fitting`).

    model, rest:        the model and its preprocessed rest geometry
    q0:                 (N, 3) rest control points [length]
    quadrature:         the volume quadrature (points (k, 3), volumes (k,))
    field:              the prepared weight field (evaluates weights anywhere)
    weights:            (k, P) blending weights at the quadrature points, with gradients
    origins:            part -> origin assignment
    fit:                the fits; ``fit.Pi`` (n_z, N)
    Gamma:              (k, n_z) CSR at the quadrature points
    G:                  (3k, n_z) CSR at the quadrature points (row d k + i: d/dX_d at point i)
    weight_gradients:   whether F includes the grad w terms
    timings:            seconds per preprocessing stage
    report:             JSON-ready facts for ``smem info``
    origin:             (3,) the model's ``Model.origin`` [length]: every position here (q0, quadrature
                        points, samples, the model) is about it; scene coordinates are these plus
                        ``origin`` (zero but for a scene's model far from the coordinate origin, see
                        :func:`smem_core.stages.geometry.local_origin`)
    """

    model: Model
    rest: RestGeometry
    q0: np.ndarray
    quadrature: VolumeQuadrature
    field: WeightField
    weights: BlendingWeights
    origins: OriginAssignment
    fit: Fit
    Gamma: sp.csr_matrix
    G: sp.csr_matrix
    weight_gradients: bool
    timings: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    # ------------------------------------------------------------------ sizes
    @property
    def n_control_points(self) -> int:
        return int(self.q0.shape[0])

    @property
    def n_dofs(self) -> int:
        """3 N: the number of scalar degrees of freedom."""
        return 3 * self.n_control_points

    @property
    def order(self) -> int:
        return self.fit.order

    @property
    def quadrature_points(self) -> np.ndarray:
        """(k, 3) rest quadrature points [length]."""
        return self.quadrature.points

    @property
    def quadrature_volumes(self) -> np.ndarray:
        """(k,) volumes of the quadrature points [length^3]."""
        return self.quadrature.volumes

    @property
    def Pi(self) -> sp.csr_matrix:
        """(n_z, N) fitting operator: ``Z = Pi @ q``."""
        return self.fit.Pi

    @property
    def samples(self) -> list[Samples]:
        return self.rest.samples

    def sample_basis(self) -> sp.csr_matrix:
        """(S, N) stacked ``J``: all parts' sample positions ``b = J q`` (block diagonal by part)."""
        return sp.block_diag([s.basis for s in self.rest.samples], format="csr")

    def sample_points(self) -> np.ndarray:
        """(S, 3) stacked rest sample positions [length]."""
        return np.concatenate([s.points for s in self.rest.samples])

    def sample_areas(self) -> np.ndarray:
        """(S,) stacked sample area weights [length^2]."""
        return np.concatenate([s.weights for s in self.rest.samples])

    # ------------------------------------------------------------------ maps
    def coefficients(self, q: np.ndarray) -> np.ndarray:
        """(n_z, 3) polynomial coefficients and translations ``Z = Pi q`` of control points q (N, 3)."""
        q = np.asarray(q, dtype=float).reshape(-1, 3)
        if q.shape[0] != self.n_control_points:
            raise SmemError(f"expected {self.n_control_points} control points (q of shape ({self.n_control_points}, 3)), "
                            f"got {q.shape[0]}")
        return np.asarray(self.Pi @ q)

    def position_operator(self) -> sp.csr_matrix:
        """(3k, 3N) map from flattened control points to flattened positions at the quadrature points:
        ``deform(q).reshape(-1) == position_operator() @ q.reshape(-1)`` (row-major x, y, z)."""
        return expand_gamma(sp.csr_matrix(self.Gamma @ self.Pi))

    def gradient_operator(self) -> sp.csr_matrix:
        """(9k, 3N) map from flattened control points to row-major deformation gradients at the
        quadrature points: ``deformation_gradient(q).reshape(-1) == gradient_operator() @ q.reshape(-1)``
        (row ``9 i + 3 c + d`` is ``F_i[c, d]``, the layout :class:`~smem_core.energies.elastic.ElasticEnergy`
        takes)."""
        return expand_gradient(sp.csr_matrix(self.G @ self.Pi))

    def _is_quadrature(self, X) -> bool:
        if X is None or X is self.quadrature.points:
            return True
        X = np.asarray(X)
        return X.shape == self.quadrature.points.shape and np.array_equal(X, self.quadrature.points)

    def operators_at(self, X: np.ndarray, *, with_gradient: bool = True) -> tuple[sp.csr_matrix, sp.csr_matrix | None]:
        """``(Gamma (m, n_z), G (3m, n_z) or None)`` at arbitrary rest points X (m, 3).

        Weights (and, for G with weight gradients, their gradients) are computed at X.
        """
        X = np.ascontiguousarray(X, dtype=float).reshape(-1, 3)
        need_grad = with_gradient and self.weight_gradients
        w = self.field.evaluate(X, gradients=need_grad)
        return operators(self.fit, w, X, gradient=with_gradient, weight_gradients=need_grad)

    def deform(self, q: np.ndarray, X: np.ndarray | None = None) -> np.ndarray:
        """(m, 3) deformed positions ``x(X)`` for control points q (N, 3); X (m, 3) rest points
        (default: the quadrature points, which use the precomputed ``Gamma``)."""
        Z = self.coefficients(q)
        if self._is_quadrature(X):
            return positions(self.Gamma, Z)
        Gam, _ = self.operators_at(X, with_gradient=False)
        return positions(Gam, Z)

    def deformation_gradient(self, q: np.ndarray, X: np.ndarray | None = None) -> np.ndarray:
        """(m, 3, 3) ``F[i, c, d] = d x_c / d X_d`` (dimensionless) at rest points X (m, 3)
        (default: the quadrature points, with the precomputed ``G``)."""
        Z = self.coefficients(q)
        if self._is_quadrature(X):
            return gradients(self.G, Z)
        _, Gm = self.operators_at(X, with_gradient=True)
        return gradients(Gm, Z)


# ---------------------------------------------------------------------- building
@contextmanager
def _timed(timings: dict, name: str):
    t0 = time.perf_counter()
    yield
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0


def _stage(value: Any, slot: str, kind: str, base: type) -> Stage:
    """A stage instance from an instance, a ``{"type": ..., params}`` dict or a registered type name."""
    if isinstance(value, base):
        return value
    if isinstance(value, str):
        value = {"type": value}
    if isinstance(value, dict):
        from .plugin_host import get_registry

        registry = get_registry()
        try:
            cls = registry.get(kind, value.get("type"))
        except KeyError:
            raise SmemError(f'{slot}: unknown type {value.get("type")!r}; registered types: '
                            f'{", ".join(registry.types(kind))}') from None
        cls.require_available(slot)
        import jsonschema

        try:
            jsonschema.validate(value, cls.schema())
        except jsonschema.ValidationError as err:
            where = ".".join(str(x) for x in err.absolute_path)
            raise SmemError(f"{slot}{'.' + where if where else ''}: {err.message}") from None
        return cls.from_config(value)
    raise SmemError(f"{slot}: expected a {base.__name__}, a dict with a 'type' or a type name, got {value!r}")


def build_from_parts(
    model: Model,
    *,
    order: int = 2,
    samples_rule: str = "gauss_legendre",
    samples_extra: int = 1,
    weighting: Any = "raycast_linear",
    origins: Any = "flow",
    quadrature: Any = "raycast",
    weight_gradients: bool = True,
    tessellation_resolution: int = 8,
    fit: str = "per_part",
) -> KinematicModel:
    """Preprocess ``model`` into a :class:`KinematicModel`.

    weighting, origins, quadrature: stage instances, ``{"type": ..., params}`` dicts or
    type names of registered stages (parameters are filled with their defaults, not validated
    against the scene schema: use :func:`build` for a scene). Raises :class:`SmemError` for inputs that cannot
    work (rank-deficient fits, parts without weight, empty quadrature), naming the
    part and the scene parameter to change. The control points are taken as given (far from the
    coordinate origin, pass a model about its local origin: :func:`~smem_core.stages.geometry.to_local`);
    ``KinematicModel.origin`` is the model's ``origin``.
    """
    if not model.parts:
        raise SmemError("the model has no parts; check the geometry source")
    wscheme = _stage(weighting, "kinematics.weights", "weighting", WeightingScheme)
    ostrat = _stage(origins, "kinematics.origins", "origins", OriginStrategy)
    qrule = _stage(quadrature, "quadrature", "quadrature", QuadratureRule)
    timings: dict[str, float] = {}

    with _timed(timings, "samples"):
        samples = [p.sample(samples_rule, int(samples_extra)) for p in model.parts]
    with _timed(timings, "tessellation"):
        rest = build_rest_geometry(model, samples, int(tessellation_resolution))
    with _timed(timings, "quadrature"):
        quad = qrule.build(model, rest.caster, mesh=rest.mesh)
    if len(quad) == 0:
        raise SmemError("quadrature: no quadrature point inside the model; refine the quadrature grid")
    with _timed(timings, "weights"):
        wfield, weights = wscheme.prepare(rest, quad.points, gradients=bool(weight_gradients))
    with _timed(timings, "origins"):
        assignment = ostrat.assign(rest, weights, quad.points, quad.volumes)
    if fit not in ("per_part", "shared", "shared_local"):
        raise SmemError(f"kinematics.fit: {fit!r} is not one of 'per_part', 'shared', 'shared_local'")
    fit_kind = fit
    with _timed(timings, "fit"):
        if fit_kind in ("shared", "shared_local"):
            from .kinematics.shared_fit import build_shared_fit

            fit, shared_report = build_shared_fit(model.parts, samples, assignment.part_origin, int(order),
                                                  offsets=model.offsets(), lengths=rest.lengths,
                                                  local=fit_kind == "shared_local")
        else:
            fit = build_fit(model.parts, samples, assignment.part_origin, int(order), offsets=model.offsets(),
                            lengths=rest.lengths)
            shared_report = None
    with _timed(timings, "operators"):
        Gam, G = operators(fit, weights, quad.points, weight_gradients=bool(weight_gradients))
        visibility = {"blind_directions": 0}
        if fit_kind in ("shared", "shared_local"):  # the paper's per-part fits stay as published
            fit, visibility = reduce_to_visible(fit, Gam, quad.volumes, samples, weights.values, model.offsets())
    timings["total"] = float(sum(timings.values()))

    op, _ = open_edges(rest, OPEN_TOLERANCE * rest.size)
    open_parts = sorted({int(p) for p in op})
    report = {
        "parts": len(model.parts),
        "control_points": model.n_control_points,
        "dofs": model.n_dofs,
        "samples": int(sum(s.points.shape[0] for s in samples)),
        "triangles": int(rest.mesh.triangles.shape[0]),
        "open_parts": [rest.part_label(p) for p in open_parts],
        "open_edges": int(op.shape[0]),
        "quadrature": dict(quad.report),
        "unmatched_rays": quad.report.get("unmatched_rays"),
        "weights": weights.report(),
        "fallback_points": int(np.count_nonzero(weights.fallback)),
        "weight_sparsity": weights.nonzero_fraction(),
        "weight_field": wfield.report(),
        "origins": dict(assignment.report),
        "fit": {**fit.report(), "kind": fit_kind, **({"shared": shared_report} if shared_report else {}),
                "blind_directions": visibility["blind_directions"],
                "blind_polynomial_directions": visibility.get("blind_polynomial_directions", 0)},
        "weight_gradients": bool(weight_gradients),
        "warnings": list(model.warnings),
    }
    return KinematicModel(model=model, rest=rest, q0=model.control_points(), quadrature=quad, field=wfield,
                          weights=weights, origins=assignment, fit=fit, Gamma=Gam, G=G,
                          weight_gradients=bool(weight_gradients), timings=timings, report=report,
                          origin=np.asarray(model.origin, dtype=float).reshape(3).copy())


def build(scene) -> KinematicModel:
    """Preprocess a scene (a :class:`~smem_core.scene.Scene`, a scene dict or a scene file path)."""
    from . import preflight
    from .scene import load_scene

    sc = load_scene(scene)
    with sc.naming_errors():
        preflight.check_scene(sc)  # a generator's or refinement's parts, before the model is built
        model = sc.stage("geometry").load()
    return build_scene_model(sc, model)


def build_scene_model(sc, model: Model) -> KinematicModel:
    """Preprocess an already loaded scene and its already loaded model (after :mod:`~smem_core.preflight`
    has estimated its rays, points, triangles and memory: refused when too large, unless forced).

    The model is preprocessed about its model-local origin (``Model.origin``, set by the geometry stage;
    a model given otherwise is moved here, :func:`~smem_core.stages.geometry.local_origin`): a model far
    from the coordinate origin gets the operators of the same model at the origin."""
    from . import preflight
    from .stages.geometry import local_origin, to_local

    data = sc.data
    kin = data["kinematics"]
    with sc.naming_errors():
        preflight.check_model(sc, model)
        model = to_local(model, local_origin(model))  # already local when it comes from a geometry stage
        km = build_from_parts(
            model,
            order=int(kin["order"]),
            samples_rule=kin["samples"]["rule"],
            samples_extra=int(kin["samples"]["extra"]),
            weighting=sc.stage("kinematics.weights"),
            origins=sc.stage("kinematics.origins"),
            quadrature=sc.stage("quadrature"),
            weight_gradients=bool(kin["weight_gradients"]),
            tessellation_resolution=int(data["tessellation"]["resolution"]),
            fit=kin["fit"],
        )
    km.report["local_origin"] = km.origin.tolist()
    return km
