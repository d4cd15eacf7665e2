"""Deformation-origin strategies (docs/design.md section 7).

* ``flow``: the final paper's assignment. Quadrature points are grouped by the
  set of parts with non-zero weight; each group is a candidate origin; every
  part is assigned exactly one candidate at cost ``-sum_k w_p(X_k)`` over the
  group (optionally volume-weighted); a min-cost flow (networkx network
  simplex) solves it, with an optional capacity per candidate. Parts assigned
  the same candidate share an origin. Addition to the paper (``merge_degenerate``):
  an origin is recomputed as the centroid of its parts' samples, which for a
  lone flat part lies in its own plane and makes its fit rank deficient; such a
  part moves to the chosen candidate with the most of its weight where every
  fit stays full rank.
* ``single``: one origin for the whole model.
* ``per_part``: every part its own origin.
* ``per_component``: one origin per connected set of parts, two parts being
  connected when their tessellations touch (a vertex within ``tolerance``) or
  cross (a triangle edge through the other's triangles).

Rest origins are then the area-weighted centroids of the samples of their parts.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from smem_core.errors import SmemError
from smem_core.kinematics.fitting import RANK_TOLERANCE, linear_rank_ratios
from smem_core.kinematics.rest import RestGeometry
from smem_core.kinematics.weights import BlendingWeights
from smem_core.params import Param
from smem_core.stages.origins import OriginAssignment, OriginStrategy


# ------------------------------------------------------------------ flow
def weight_groups(weights: BlendingWeights) -> tuple[np.ndarray, list[np.ndarray]]:
    """Group points by their set of parts with non-zero weight.

    Returns ``group`` (k,) the group of each point and ``members`` (G lists of parts).
    """
    W = weights.values
    k = W.shape[0]
    counts = np.diff(W.indptr)
    width = int(counts.max()) if k else 0
    padded = np.full((k, width), -1, dtype=np.int64)
    rows = np.repeat(np.arange(k), counts)
    slot = np.arange(W.nnz) - np.repeat(W.indptr[:-1], counts)
    padded[rows, slot] = W.indices
    keys, group = np.unique(padded, axis=0, return_inverse=True)
    members = [key[key >= 0] for key in keys]
    return group.reshape(-1), members


def _top_per_part(gain: sp.csr_matrix, k: int) -> sp.csr_matrix:
    """Keep, for each part (column), its ``k`` largest gains."""
    csc = gain.tocsc()
    rows, cols, vals = [], [], []
    for p in range(csc.shape[1]):
        a, b = csc.indptr[p], csc.indptr[p + 1]
        if b - a > k:
            top = a + np.argpartition(-csc.data[a:b], k - 1)[:k]
        else:
            top = np.arange(a, b)
        rows.append(csc.indices[top])
        cols.append(np.full(top.size, p))
        vals.append(csc.data[top])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=gain.shape)


def assign_min_cost_flow(gain: sp.csr_matrix, capacity: int | None = None) -> np.ndarray:
    """(P,) candidate of each part maximising the total gain, each part exactly one candidate.

    gain: (G, P) sparse, ``gain[g, p] > 0`` where candidate g may take part p (the
    assignment cost is ``-gain``); capacity: most parts per candidate (None: no limit).
    Solved as a min-cost flow source -> candidate -> part -> sink with networkx's
    network simplex (costs scaled to integers, 1e9 for the largest gain). Without a
    capacity the optimum takes each part's best candidate, so only each part's 3
    best candidates enter the graph.
    """
    import networkx as nx

    G_, P = gain.shape
    if capacity is None:
        gain = _top_per_part(gain, 3)
    coo = gain.tocoo()
    if np.any(np.bincount(coo.col, minlength=P) == 0):
        bad = np.flatnonzero(np.bincount(coo.col, minlength=P) == 0)
        raise SmemError(f"origins (flow): parts {bad.tolist()} have no candidate origin (zero weight everywhere)")
    scale = 1e9 / float(coo.data.max())
    g = nx.DiGraph()
    g.add_node("s", demand=-P)
    g.add_node("t", demand=P)
    cap = P if capacity is None else int(capacity)
    used = np.unique(coo.row)
    for c in used:
        g.add_edge("s", ("c", int(c)), capacity=cap, weight=0)
    for c, p, v in zip(coo.row, coo.col, coo.data):
        g.add_edge(("c", int(c)), ("p", int(p)), capacity=1, weight=-int(round(v * scale)))
    for p in range(P):
        g.add_edge(("p", p), "t", capacity=1, weight=0)
    try:
        flow = nx.min_cost_flow(g)
    except nx.NetworkXUnfeasible:
        raise SmemError(
            f"origins (flow): no assignment with at most {cap} parts per candidate origin exists "
            f"({G_} candidates, {P} parts); raise kinematics.origins.capacity or set it to 0 (no limit)"
        ) from None
    out = np.full(P, -1, dtype=np.int64)
    for c in used:
        for node, f in flow[("c", int(c))].items():
            if f > 0:
                out[node[1]] = c
    return out


class _OriginSets:
    """Area sums of the parts, for fast centres and rank measures of trial origin sets."""

    def __init__(self, rest: RestGeometry):
        self.rest = rest
        self.area = np.array([s.weights.sum() for s in rest.samples])
        self.moment = np.stack([s.weights @ s.points for s in rest.samples])

    def center(self, members: np.ndarray) -> np.ndarray:
        return self.moment[members].sum(axis=0) / self.area[members].sum()

    def ratio(self, p: int, center: np.ndarray) -> float:
        s = self.rest.samples[p]
        return float(linear_rank_ratios([s], np.zeros(1, np.int64), self.rest.lengths[p:p + 1], center[None])[0])

    def degenerate(self, members: np.ndarray) -> np.ndarray:
        """Members whose linear fit about the set's centre is rank deficient."""
        c = self.center(members)
        return np.array([p for p in members if self.ratio(int(p), c) < RANK_TOLERANCE], dtype=np.int64)


def _repair_degenerate(rest: RestGeometry, labels: np.ndarray, gain: sp.csr_matrix) -> tuple[np.ndarray, int]:
    """Move parts whose linear fit would be rank deficient to another chosen candidate.

    A part alone (or with coplanar parts) at an origin in its own plane cannot be
    fitted. It moves to the chosen candidate with the largest gain for it where
    its fit and the fits of that candidate's parts are full rank (then, with no
    gain left, to the nearest such candidate). Returns the new labels and the
    number of moves; parts that no move fixes are left (the fit then reports them).
    """
    labels = labels.copy()
    sets = _OriginSets(rest)
    gcol = gain.tocsc()
    P = rest.n_parts
    centroid = sets.moment / sets.area[:, None]
    bad: set[int] = set()
    for c in np.unique(labels):
        bad.update(int(p) for p in sets.degenerate(np.flatnonzero(labels == c)))
    moves = 0
    stuck: set[int] = set()
    for _ in range(3 * P):
        todo = sorted(bad - stuck)
        if not todo:
            break
        p = todo[0]
        old = labels[p]
        others = np.unique(labels[labels != old])
        if others.size == 0:
            stuck.add(p)
            continue
        g = gcol[:, p].toarray().reshape(-1)[others]
        dist = np.array([np.linalg.norm(sets.center(np.flatnonzero(labels == c)) - centroid[p]) for c in others])
        for c in others[np.lexsort((dist, -g))]:
            members = np.concatenate([np.flatnonzero(labels == c), [p]])
            if sets.degenerate(members).size == 0:
                labels[p] = c
                moves += 1
                bad.discard(p)
                bad.difference_update(int(q) for q in members)
                rest_old = np.flatnonzero(labels == old)
                bad.difference_update(int(q) for q in rest_old)
                if rest_old.size:
                    bad.update(int(q) for q in sets.degenerate(rest_old))
                break
        else:
            stuck.add(p)
    return labels, moves


class FlowOrigins(OriginStrategy):
    """The final paper's origins: a min-cost assignment of parts to weight-group candidates."""

    type = "flow"
    params = {
        "capacity": Param("integer", "most parts per origin (0: no limit)", default=0, minimum=0),
        "volume_weighted": Param(
            "boolean", "cost -sum_k v_k w_p(X_k) (volume-weighted) instead of -sum_k w_p(X_k)", default=False
        ),
        "merge_degenerate": Param(
            "boolean",
            "move a part whose fit would be rank deficient (a planar part alone at an origin in its own "
            "plane) to the chosen origin with the largest weight for it",
            default=True,
        ),
    }

    def assign(self, rest: RestGeometry, weights: BlendingWeights, points: np.ndarray,
               volumes: np.ndarray) -> OriginAssignment:
        c = self.config
        group, members = weight_groups(weights)
        W = weights.values
        data = W.data * (np.asarray(volumes)[weights.rows()] if c["volume_weighted"] else 1.0)
        # gain[g, p] = sum over the group's points of w_p
        agg = sp.csr_matrix((np.ones(W.shape[0]), (group, np.arange(W.shape[0]))), shape=(len(members), W.shape[0]))
        gain = (agg @ sp.csr_matrix((data, W.indices, W.indptr), shape=W.shape)).tocsr()
        gain.eliminate_zeros()
        cap = int(c["capacity"]) or None
        labels = assign_min_cost_flow(gain, cap)
        moves = 0
        if c["merge_degenerate"]:
            labels, moves = _repair_degenerate(rest, labels, gain)
        chosen = np.unique(labels)
        v = np.asarray(volumes, dtype=float)
        cand = np.stack([np.bincount(group, weights=v * points[:, a], minlength=len(members)) for a in range(3)], 1)
        cand /= np.maximum(np.bincount(group, weights=v, minlength=len(members)), 1e-300)[:, None]
        return OriginAssignment.from_labels(labels, {
            "strategy": "flow",
            "candidates": len(members),
            "solver": "networkx.min_cost_flow",
            "moved_degenerate_parts": int(moves),
            "candidate_centroids": cand[chosen].tolist(),
        })


# ------------------------------------------------------------------ simple ones
class SingleOrigin(OriginStrategy):
    """One deformation origin shared by every part."""

    type = "single"
    params: dict = {}

    def assign(self, rest, weights, points, volumes) -> OriginAssignment:
        return OriginAssignment.from_labels(np.zeros(rest.n_parts, dtype=np.int64), {"strategy": "single"})


class PerPartOrigins(OriginStrategy):
    """Every part its own deformation origin (fails for planar parts: their fit is rank deficient)."""

    type = "per_part"
    params: dict = {}

    def assign(self, rest, weights, points, volumes) -> OriginAssignment:
        return OriginAssignment.from_labels(np.arange(rest.n_parts), {"strategy": "per_part"})


def touching_parts(rest: RestGeometry, tolerance: float) -> sp.csr_matrix:
    """(P, P) symmetric boolean adjacency: tessellations within ``tolerance`` [length] or crossing."""
    mesh, P = rest.mesh, rest.n_parts
    near = rest.caster.nearest_per_part(mesh.vertices, tolerance)
    a = mesh.vertex_parts[near.point]
    b = near.part.astype(np.int64)
    # triangle edges that pass through another part's triangles
    tri = mesh.triangles
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    o = mesh.vertices[edges[:, 0]]
    d = mesh.vertices[edges[:, 1]] - o
    hits = rest.caster.all_hits(o, d, t_min=0.0, t_max=1.0)
    ea = mesh.vertex_parts[edges[hits.ray, 0]]
    eb = hits.part.astype(np.int64)
    rows = np.concatenate([a, ea])
    cols = np.concatenate([b, eb])
    keep = rows != cols
    A = sp.csr_matrix((np.ones(int(keep.sum())), (rows[keep], cols[keep])), shape=(P, P))
    return ((A + A.T) > 0).astype(np.int8).tocsr()


class ComponentOrigins(OriginStrategy):
    """One deformation origin per connected set of touching or crossing parts."""

    type = "per_component"
    params = {
        "tolerance": Param(
            "number", "parts closer than this fraction of the model's bounding-box diagonal touch",
            default=1e-6, minimum=0, maximum=0.1,
        ),
    }

    def assign(self, rest, weights, points, volumes) -> OriginAssignment:
        tol = float(self.config["tolerance"]) * rest.size
        A = touching_parts(rest, tol)
        n, labels = connected_components(A, directed=False)
        return OriginAssignment.from_labels(labels, {"strategy": "per_component", "components": int(n),
                                                     "tolerance": tol})


ORIGIN_STRATEGIES = (FlowOrigins, SingleOrigin, PerPartOrigins, ComponentOrigins)
