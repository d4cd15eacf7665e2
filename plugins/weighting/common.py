"""What the ray-cast weighting schemes share: parameters, the cutoff choice, and the weight field.

A scheme is a ramp (``theta`` as a function of ``d / m``), a minimum
(``m = min(h, alpha)`` or a smooth one) and a normalisation (the closed form
``theta / sum theta`` or the paper's QP). :class:`RaycastWeighting` holds the
parameters; :class:`RaycastWeightField` evaluates the weights anywhere.
"""
from __future__ import annotations

import numpy as np

from smem_core.errors import SmemError
from smem_core.kinematics.proximity import Proximity, nearest_parts, proximity
from smem_core.kinematics.rest import RestGeometry
from smem_core.kinematics.weights import (
    BlendingWeights,
    blend,
    distance_weights,
    nonzero_fraction_after,
    normalise_closed_form,
)
from smem_core.params import Param
from smem_core.stages.weighting import WeightField, WeightingScheme
from smem_core.timing import stage

_LEN = "model length"

#: pairs are searched within this factor of the cutoff on the tessellation (the exact
#: surface may lie slightly closer than its triangles)
SEARCH_MARGIN = 1.05

#: a part left without weight by the model-wide cutoff gets its own, this factor times its distance to the
#: nearest quadrature point (theta = 1 - 1 / 1.5 = 1/3 there with the linear ramp), doubled while it is
#: still without weight (its nearest points may see another part first)
WIDEN_MARGIN = 1.5
WIDEN_STEPS = 8

#: rule "enclosing": parts whose tessellations come this close (a fraction of the model's bounding-box
#: diagonal) belong to one solid, and a point this close to a solid's surface is enclosed by it
TOUCH_TOLERANCE = 1e-6

#: rule "enclosing": the rays of the inside vote, in directions no axis-aligned edge or face is parallel to
_VOTE_DIRECTIONS = tuple(v / np.linalg.norm(v) for v in (np.array([0.5773, 0.6172, 0.5345]),
                                                         np.array([-0.7071, 0.3124, -0.6343]),
                                                         np.array([0.2184, -0.8852, 0.4107])))

RAYCAST_PARAMS: dict[str, Param] = {
    "cutoff": Param(
        "json",
        "cutoff distance alpha of the distance weights; null: chosen by target_nonzeros, "
        "or cutoff_scale times the median part size",
        default=None,
        unit=_LEN,
        schema={"type": ["number", "null"], "exclusiveMinimum": 0},
    ),
    "cutoff_scale": Param(
        "number",
        "without cutoff and target_nonzeros: alpha = cutoff_scale * median bounding-box diagonal of the parts",
        default=0.5,
        exclusive_minimum=0,
    ),
    "target_nonzeros": Param(
        "json",
        "choose alpha by bisection so that this fraction of the (points x parts) weights is non-zero "
        "(the final paper's rule); null: off",
        default=None,
        schema={"type": ["number", "null"], "exclusiveMinimum": 0, "maximum": 1},
    ),
    "threshold": Param(
        "number",
        "weights below this are dropped and the rest renormalised (sparsity)",
        default=1e-4,
        minimum=0,
        exclusive_maximum=0.5,
    ),
    "rule": Param(
        "string",
        "h_p: 'others' = distance along the ray to the first other part; 'self_inside' = also "
        "theta_p = 1 where (within the cutoff) the ray meets part p itself first (the final paper); "
        "'distance' = no ray (h_p = inf): theta_p from d_p and the cutoff alone, continuous in X (a ray's "
        "first other part changes abruptly inside curved models: docs/convergence.md); 'enclosing' = "
        "'distance' among the parts of the solids (connected sets of touching parts) that enclose the point, "
        "zero from the parts of the other solids (a point in no solid, or on a model of one solid: all parts, "
        "as 'distance')",
        default="others",
        choices=("others", "self_inside", "distance", "enclosing"),
    ),
    "refine": Param(
        "boolean",
        "Newton-refine the closest points on the exact surfaces (false: use the tessellation's)",
        default=True,
    ),
    "gradient": Param(
        "string",
        "weight gradients: 'analytic' or 'finite_difference' (central, of the whole weight evaluation)",
        default="analytic",
        choices=("analytic", "finite_difference"),
    ),
    "fd_step": Param(
        "number",
        "finite-difference step as a fraction of the model's bounding-box diagonal",
        default=1e-6,
        exclusive_minimum=0,
        maximum=0.01,
    ),
}


def enclosed_by(caster, labels: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k, S) bool: which of the surfaces ``labels`` (P,) (part -> surface 0..S-1) enclose each point (k, 3).

    A surface encloses a point when its signed crossings along a ray from the point sum to a non-zero winding
    number on at least two of three fixed rays (a vote, so a ray that grazes an edge, or leaves through the
    opening of an open surface, is outvoted). Crossings of one surface with one sign closer than the caster's
    dedupe length along a ray count once (a seam between two of its parts). Written here rather than taken
    from a mesh library: the crossings are the caster's own (its BVH over the rest tessellation, per part).
    """
    S = int(labels.max()) + 1 if labels.size else 0
    k = points.shape[0]
    votes = np.zeros((k, S), dtype=np.int64)
    if k == 0 or S == 0:
        return votes.astype(bool)
    tol = caster.dedupe_length
    for d in _VOTE_DIRECTIONS:
        hits = caster.all_hits(points, np.ascontiguousarray(np.broadcast_to(d, points.shape)), t_min=0.0)
        if len(hits) == 0:
            continue
        solid = labels[hits.part]
        order = np.lexsort((hits.t, hits.sign, solid, hits.ray))
        ray, t, sg, so = hits.ray[order], hits.t[order], hits.sign[order].astype(np.int64), solid[order]
        dup = np.zeros(len(t), dtype=bool)
        dup[1:] = (ray[1:] == ray[:-1]) & (so[1:] == so[:-1]) & (sg[1:] == sg[:-1]) & (t[1:] - t[:-1] <= tol)
        wind = np.zeros((k, S), dtype=np.int64)
        np.add.at(wind, (ray[~dup], so[~dup]), sg[~dup])
        votes += wind != 0
    return votes >= 2


def solid_labels(rest: RestGeometry, sample: int = 64) -> np.ndarray:
    """(P,) int solid of each part (see :attr:`RaycastWeightField.solids`); ``sample``: tessellation vertices
    per surface tested for being inside another surface."""
    from scipy.sparse.csgraph import connected_components

    from smem_plugins.origins.strategies import touching_parts

    A = touching_parts(rest, TOUCH_TOLERANCE * rest.size)
    S, surf = connected_components(A, directed=False)
    surf = surf.astype(np.int64)
    if S < 2:
        return surf
    mesh = rest.mesh
    vsurf = surf[mesh.vertex_parts]
    parent = list(range(S))

    def root(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    for b in range(S):
        idx = np.flatnonzero(vsurf == b)
        if idx.size > sample:
            idx = idx[np.linspace(0, idx.size - 1, sample).round().astype(np.int64)]
        inside = enclosed_by(rest.caster, surf, mesh.vertices[idx])
        frac = inside.mean(axis=0)
        frac[b] = 0.0
        for a in np.flatnonzero(frac > 0.5):
            ra, rb = root(int(a)), root(b)
            if ra != rb:
                parent[rb] = ra
    roots = np.array([root(a) for a in range(S)])
    return np.unique(roots, return_inverse=True)[1][surf].astype(np.int64)


class RaycastWeightField(WeightField):
    """Ray-cast distance weights with a resolved cutoff, evaluable at any rest points.

    ramp: ``"linear"`` or ``"smoothstep"``; smooth_width: band of the smooth
    minimum as a fraction of the cutoff (0: ``min``); normalise: a function
    ``(k, point, theta, grad_theta) -> (w, grad_w, S)`` (the closed form by default).
    """

    def __init__(self, rest: RestGeometry, cutoff: float, *, ramp: str, smooth_width: float, rule: str,
                 refine: bool, threshold: float, gradient: str, fd_step: float, normalise=None,
                 info: dict | None = None, part_cutoffs: dict[int, float] | None = None):
        self.rest = rest
        self.cutoff = float(cutoff)
        #: parts whose cutoff was widened beyond ``cutoff``: {part index: alpha_p [length]}
        self.part_cutoffs = {int(p): float(a) for p, a in (part_cutoffs or {}).items()}
        self.ramp = ramp
        self.smooth_width = float(smooth_width)
        self.rule = rule
        self.refine = bool(refine)
        self.threshold = float(threshold)
        self.gradient = gradient
        self.fd_step = float(fd_step)
        self.normalise = normalise or normalise_closed_form
        self.info = dict(info or {})

    # ----------------------------------------------------------- pieces
    @property
    def reach(self) -> float:
        """The largest cutoff of any part [length]."""
        return max([self.cutoff, *self.part_cutoffs.values()])

    def pair_cutoffs(self, prox: Proximity) -> np.ndarray:
        """(h,) the cutoff of each pair's part [length]."""
        if not self.part_cutoffs:
            return np.full(len(prox), self.cutoff)
        parts = np.asarray(prox.part, dtype=np.int64)
        size = max(self.rest.n_parts, int(parts.max(initial=-1)) + 1, max(self.part_cutoffs) + 1)
        table = np.full(size, self.cutoff)  # (P,) the cutoff of each part
        for p, ap in self.part_cutoffs.items():
            table[p] = ap
        return table[parts]

    def pairs(self, points: np.ndarray, radius: float | None = None, *, gradients: bool = True) -> Proximity:
        """Proximity data of the points within ``radius`` (default: the largest part cutoff, with a
        margin), valid for every cutoff up to ``radius``."""
        reach = self.reach if radius is None else float(radius)
        r = SEARCH_MARGIN * reach
        # theta depends on h only where h is below the cutoff (plus the smooth minimum's band)
        h_limit = reach * (1.0 + self.smooth_width) * (1.0 + 1e-9)
        prox = proximity(self.rest, points, r, refine=self.refine, self_rule=self.rule == "self_inside",
                         gradients=gradients, hit_limit=h_limit, skip_lonely=True,
                         rays=self.rule not in ("distance", "enclosing"))
        if self.rule == "enclosing":
            return self.enclosing_pairs(prox, points)
        return prox

    # ------------------------------------------------------- solids
    @property
    def solids(self) -> np.ndarray:
        """(P,) int label of each part's solid.

        The connected sets of touching parts (tessellations within ``TOUCH_TOLERANCE`` of the model's
        bounding-box diagonal, or crossing) are the surfaces; a surface whose tessellation vertices lie mostly
        inside another surface bounds an inclusion or a cavity of that one (the ball in the nested cube, the
        inner wall of a hollow body) and joins its solid. Only surfaces that enclose none of each other stay
        separate solids.
        """
        if getattr(self, "_solids", None) is None:
            self._solids = solid_labels(self.rest)
        return self._solids

    def enclosed(self, points: np.ndarray) -> np.ndarray:
        """(k, S) bool: which solids enclose each point (k, 3) (:func:`enclosed_by`)."""
        return enclosed_by(self.rest.caster, self.solids, points)

    def enclosing_pairs(self, prox: Proximity, points: np.ndarray) -> Proximity:
        """The pairs of ``prox`` whose part belongs to a solid enclosing the point (every pair of a point that
        no solid encloses). A point within ``TOUCH_TOLERANCE`` of a solid's surface counts as enclosed by it
        (a point on the surface has no reliable winding number)."""
        labels = self.solids
        if labels.size == 0 or labels.max() == 0 or len(prox) == 0:
            return prox  # one solid: exactly the distance rule
        X = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        inside = self.enclosed(X)
        on = prox.distance <= TOUCH_TOLERANCE * self.rest.size
        inside[prox.point[on], labels[prox.part[on]]] = True
        free = ~inside.any(axis=1)
        keep = inside[prox.point, labels[prox.part]] | free[prox.point]
        return prox if np.all(keep) else prox.subset(keep)

    def theta(self, prox: Proximity, cutoff: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Distance weights (h,) and their gradients (h, 3) of the pairs at ``cutoff`` (default: each
        pair's part cutoff)."""
        if cutoff is not None or not self.part_cutoffs:
            a = self.cutoff if cutoff is None else float(cutoff)
            th, gth = distance_weights(prox.distance, prox.grad_distance, prox.hit, prox.grad_hit, a,
                                       ramp=self.ramp, smooth_width=self.smooth_width)
        else:
            # distance_weights takes one cutoff: evaluate each group of pairs sharing one
            a_pair = self.pair_cutoffs(prox)
            th = np.zeros(len(prox))
            gth = np.zeros((len(prox), 3))
            for a in np.unique(a_pair):
                g = a_pair == a
                th[g], gth[g] = distance_weights(prox.distance[g], prox.grad_distance[g], prox.hit[g],
                                                 prox.grad_hit[g], float(a), ramp=self.ramp,
                                                 smooth_width=self.smooth_width)
        if self.rule == "self_inside":
            th = np.where(prox.self_first, 1.0, th)
            gth[prox.self_first] = 0.0
        return th, gth

    def weights_from(self, n_points: int, prox: Proximity, points: np.ndarray, *, cutoff: float | None = None,
                     gradients: bool = True) -> BlendingWeights:
        """Blending weights from proximity data (pairs at least as far-reaching as the cutoff)."""
        a = self.cutoff if cutoff is None else float(cutoff)
        sel = prox.distance < (a if cutoff is not None else self.pair_cutoffs(prox))
        sub = prox.subset(sel) if not np.all(sel) else prox
        th, gth = self.theta(sub, cutoff)
        pos = th > 0
        with stage("weights_normalisation"):
            w, gw, S = self.normalise(n_points, sub.point[pos], th[pos], gth[pos] if gradients else None)
        return blend(n_points, self.rest.n_parts, sub.point[pos], sub.part[pos], w, gw,
                     lambda idx: nearest_parts(self.rest, points[idx]),
                     threshold=self.threshold, cutoff=a,
                     info={"rule": self.rule, "ramp": self.ramp, "gradient": self.gradient, **self.info})

    # ----------------------------------------------------------- API
    def evaluate(self, points: np.ndarray, *, gradients: bool = True) -> BlendingWeights:
        X = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        analytic = gradients and self.gradient == "analytic"
        base = self.weights_from(X.shape[0], self.pairs(X, gradients=analytic), X, gradients=analytic)
        if not gradients or analytic:
            return base
        return self._finite_difference(X, base)

    def _finite_difference(self, X: np.ndarray, base: BlendingWeights) -> BlendingWeights:
        """Central differences of the whole weight evaluation, read on the pattern of ``base``."""
        step = self.fd_step * self.rest.size
        rows, cols = base.rows(), base.values.indices
        grads = np.zeros((base.values.nnz, 3))
        for a in range(3):
            e = np.zeros(3)
            e[a] = step
            plus = self.weights_from(X.shape[0], self.pairs(X + e, gradients=False), X + e, gradients=False)
            minus = self.weights_from(X.shape[0], self.pairs(X - e, gradients=False), X - e, gradients=False)
            diff = (plus.values - minus.values).tocsr()
            grads[:, a] = np.asarray(diff[rows, cols]).reshape(-1) / (2.0 * step)
        return BlendingWeights(values=base.values, gradients=grads, cutoff=base.cutoff, fallback=base.fallback,
                               info=dict(base.info))

    def report(self) -> dict:
        widened = [{"part": p, "label": self.rest.part_label(p), "cutoff": a}
                   for p, a in sorted(self.part_cutoffs.items())]
        return {"cutoff": self.cutoff, "rule": self.rule, "ramp": self.ramp, "smooth_width": self.smooth_width,
                "threshold": self.threshold, "gradient": self.gradient, "widened_parts": widened, **self.info}


def _bisect_cutoff(field: RaycastWeightField, X: np.ndarray, target: float, start: float,
                   iterations: int = 60) -> tuple[float, Proximity]:
    """Smallest cutoff whose weights at X reach the non-zero fraction ``target``; returns it and the pairs."""
    k, P = X.shape[0], field.rest.n_parts
    if target < 1.0 / P:
        raise SmemError(
            f"kinematics.weights.target_nonzeros = {target:g} is below 1 / parts = {1.0 / P:g}: every point "
            "keeps at least one weight; raise target_nonzeros"
        )

    def frac(prox: Proximity, a: float) -> float:
        sel = prox.distance < a
        sub = prox.subset(sel)
        th, _ = field.theta(sub, a)
        pos = th > 0
        w, _, _ = normalise_closed_form(k, sub.point[pos], th[pos], None)
        return nonzero_fraction_after(k, P, sub.point[pos], w, field.threshold)

    hi = float(start)
    prox = field.pairs(X, hi, gradients=False)
    limit = 4.0 * field.rest.size
    while frac(prox, hi) < target:
        if hi > limit:
            raise SmemError(
                f"kinematics.weights.target_nonzeros = {target:g} cannot be reached: even a cutoff of "
                f"{hi:g} (beyond the model size {field.rest.size:g}) gives {frac(prox, hi):.3g}; lower it"
            )
        hi *= 2.0
        prox = field.pairs(X, hi, gradients=False)
    lo = 0.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if frac(prox, mid) >= target:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-9 * hi:
            break
    return hi, prox


def check_coverage(rest: RestGeometry, weights: BlendingWeights, part_cutoffs: dict[int, float] | None = None) -> None:
    """Raise SmemError naming every part whose weight is zero at every point.

    part_cutoffs: the widened cutoffs already tried for some parts (named in the message).
    """
    cov = weights.part_coverage()
    dead = np.flatnonzero(cov <= 0)
    if dead.size:
        names = ", ".join(rest.part_label(int(p)) for p in dead[:10])
        more = f" and {dead.size - 10} more" if dead.size > 10 else ""
        tried = [p for p in dead if int(p) in (part_cutoffs or {})]
        widened = ""
        if tried:
            widened = (" even with their own cutoff widened to "
                       + ", ".join(f"{part_cutoffs[int(p)]:g} ({rest.part_label(int(p))})" for p in tried[:10])
                       + " (the rays from the nearest points meet other parts first)")
        raise SmemError(
            f"blending weights: {names}{more} have zero weight at every quadrature point{widened}, so their "
            f"control points would move nothing (cutoff {weights.cutoff:g}, threshold "
            f"{weights.info.get('threshold', '?')}). Raise kinematics.weights.cutoff (or leave it null so that "
            "each part's cutoff is widened as needed), lower kinematics.weights.threshold, or refine the quadrature"
        )


class RaycastWeighting(WeightingScheme):
    """Base of the ray-cast schemes: subclasses set the ramp, the minimum and the normalisation."""

    params = RAYCAST_PARAMS
    ramp = "linear"

    def smooth_width(self) -> float:
        return 0.0

    def normaliser(self):
        return normalise_closed_form

    def make_field(self, rest: RestGeometry, cutoff: float, info: dict | None = None,
                   part_cutoffs: dict[int, float] | None = None) -> RaycastWeightField:
        c = self.config
        return RaycastWeightField(rest, cutoff, ramp=self.ramp, smooth_width=self.smooth_width(), rule=c["rule"],
                                  refine=c["refine"], threshold=c["threshold"], gradient=c["gradient"],
                                  fd_step=c["fd_step"], normalise=self.normaliser(),
                                  info={"scheme": self.type, "threshold": c["threshold"], **(info or {})},
                                  part_cutoffs=part_cutoffs)

    def widen(self, rest: RestGeometry, X: np.ndarray, field: RaycastWeightField, weights: BlendingWeights, *,
              gradients: bool) -> tuple[RaycastWeightField, BlendingWeights]:
        """Give every part left without weight its own, wider cutoff; the other parts keep ``field.cutoff``.

        A dead part p starts at ``WIDEN_MARGIN * min_k d_p(X_k)`` (its distance to the nearest point
        on the tessellation), doubled while it stays dead, up to four model sizes. X: (k, 3).
        """
        base = dict(field.part_cutoffs)  # the per-solid cutoffs of rule "enclosing" (empty otherwise)
        part_cutoffs: dict[int, float] = {}
        limit = 4.0 * rest.size
        info = {k: v for k, v in field.info.items() if k not in ("scheme", "threshold")}
        for _ in range(WIDEN_STEPS):
            dead = [int(p) for p in np.flatnonzero(weights.part_coverage() <= 0)]
            if not dead:
                break
            grow = False
            for p in dead:
                if p in part_cutoffs:
                    if part_cutoffs[p] < limit:
                        part_cutoffs[p] = min(2.0 * part_cutoffs[p], limit)
                        grow = True
                else:
                    d = rest.caster.closest(X, p)[0]
                    part_cutoffs[p] = max(WIDEN_MARGIN * float(np.min(d)),
                                          base.get(p, field.cutoff) * (1.0 + 1e-9))
                    grow = True
            if not grow:
                break
            solids = getattr(field, "_solids", None)
            field = self.make_field(rest, field.cutoff, info, {**base, **part_cutoffs})
            field._solids = solids
            weights = field.evaluate(X, gradients=gradients)
        return field, weights

    def per_solid(self, rest: RestGeometry, X: np.ndarray, *,
                  gradients: bool) -> tuple[RaycastWeightField, BlendingWeights]:
        """Rule "enclosing" without a scene cutoff: each solid's parts get ``cutoff_scale`` times the median
        bounding-box diagonal of that solid's parts, so every solid is weighted as it would be alone (a cutoff
        from the whole model's parts can exceed a small solid's widths, where the weights of opposite faces
        nearly sum to a constant and the mass matrix becomes nearly singular: tests/test_weights_enclosing.py)."""
        scale = float(self.config["cutoff_scale"])
        probe = self.make_field(rest, scale * float(np.median(rest.lengths)))
        labels = probe.solids
        lengths = np.asarray(rest.lengths, dtype=float)
        alpha = {int(s): scale * float(np.median(lengths[labels == s])) for s in np.unique(labels)}
        part_cutoffs = {p: alpha[int(labels[p])] for p in range(rest.n_parts)}
        field = self.make_field(rest, min(alpha.values()), {"cutoff_source": "cutoff_scale per solid",
                                                            "solids": int(labels.max()) + 1,
                                                            "solid_cutoffs": [alpha[s] for s in sorted(alpha)]},
                                part_cutoffs)
        field._solids = labels
        return field, field.evaluate(X, gradients=gradients)

    def prepare(self, rest: RestGeometry, points: np.ndarray, *,
                gradients: bool = True) -> tuple[RaycastWeightField, BlendingWeights]:
        c = self.config
        X = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        auto = float(c["cutoff_scale"]) * float(np.median(rest.lengths))
        if c["cutoff"] is not None:
            field = self.make_field(rest, float(c["cutoff"]), {"cutoff_source": "scene"})
            weights = field.evaluate(X, gradients=gradients)
        elif c["target_nonzeros"] is not None:
            probe = self.make_field(rest, auto)
            alpha, _ = _bisect_cutoff(probe, X, float(c["target_nonzeros"]), auto)
            field = self.make_field(rest, alpha, {"cutoff_source": "target_nonzeros",
                                                  "target_nonzeros": float(c["target_nonzeros"])})
            weights = field.evaluate(X, gradients=gradients)
        elif c["rule"] == "enclosing":
            field, weights = self.per_solid(rest, X, gradients=gradients)
        else:
            field = self.make_field(rest, auto, {"cutoff_source": "cutoff_scale"})
            weights = field.evaluate(X, gradients=gradients)
        if c["cutoff"] is None and X.shape[0] and np.any(weights.part_coverage() <= 0):
            # a chosen (not a scene's) cutoff: widen it for the parts it leaves without weight
            field, weights = self.widen(rest, X, field, weights, gradients=gradients)
        check_coverage(rest, weights, field.part_cutoffs)
        return field, weights
