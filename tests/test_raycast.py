"""Ray casting and closest points on triangle soups, against brute force and exact geometry."""
import numpy as np
import pytest

from smem_core.geometry import Tessellation
from smem_core.kernels.bvh import build_bvh
from smem_core.kernels.raycast import RayCaster
from smem_core.kernels.scene_mesh import merge_tessellations


# ---------------------------------------------------------------- meshes built here


def icosphere(levels: int):
    """Unit icosphere: (vertices on the unit sphere, outward counter-clockwise triangles)."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    v = v / np.linalg.norm(v, axis=1)[:, None]
    for _ in range(levels):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = v[uniq[:, 0]] + v[uniq[:, 1]]
        mid /= np.linalg.norm(mid, axis=1)[:, None]
        m = len(v) + inv.reshape(3, -1).T  # midpoints of edges (0,1), (1,2), (2,0)
        v = np.concatenate([v, mid])
        a, b, c = f.T
        ab, bc, ca = m.T
        f = np.concatenate([np.stack(x, 1) for x in ([a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca])])
    return v, f


def cube_mesh(lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0)):
    """Closed axis-aligned cube: 8 vertices, 12 outward triangles (each face split along a diagonal)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    v = lo + c * (hi - lo)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    f = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads])
    return v, f


def random_soup(rng, nt=250, parts=3):
    centres = rng.uniform(0, 1, (nt, 1, 3))
    v = (centres + rng.normal(scale=0.08, size=(nt, 3, 3))).reshape(-1, 3)
    return v, np.arange(3 * nt).reshape(-1, 3), rng.integers(0, parts, nt)


# ---------------------------------------------------------------- brute force (independent formulas)


def brute_hits(v, f, o, d):
    """All (ray, triangle, t, sign) by solving [e1 e2 -d] (u, v, t) = o - v0 for every pair."""
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    n = np.cross(e1, e2)
    R, T = np.meshgrid(np.arange(len(o)), np.arange(len(f)), indexing="ij")
    R, T = R.ravel(), T.ravel()
    A = np.stack([e1[T], e2[T], -d[R]], axis=2)
    sol = np.linalg.solve(A, (o[R] - p0[T])[:, :, None])[:, :, 0]
    u, w, t = sol.T
    ok = (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0)
    sign = np.sign(np.einsum("ij,ij->i", n[T], d[R]))
    return R[ok], T[ok], t[ok], sign[ok].astype(np.int8)


def brute_closest(v, f, p):
    """(k, nt) distances and (k, nt, 3) closest points: the in-plane projection when it falls inside
    the triangle, else the nearest of the three edge segments' clamped projections."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    P = p[:, None, :]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1)[:, None]
    proj = P - np.einsum("knj,nj->kn", P - a, n)[:, :, None] * n
    # barycentrics of the projection by signed sub-areas
    area = lambda x, y, z: np.einsum("...j,...j->...", np.cross(y - x, z - x), n)  # noqa: E731
    tot = area(a, b, c)
    l0, l1, l2 = area(proj, b, c) / tot, area(a, proj, c) / tot, area(a, b, proj) / tot
    inside = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
    best = np.where(inside[..., None], proj, np.nan)
    dist = np.where(inside, np.linalg.norm(P - proj, axis=2), np.inf)
    for s, e in ((a, b), (b, c), (c, a)):
        seg = e - s
        tt = np.clip(np.einsum("knj,nj->kn", P - s, seg) / np.einsum("nj,nj->n", seg, seg), 0, 1)
        q = s + tt[..., None] * seg
        dq = np.linalg.norm(P - q, axis=2)
        better = dq < dist
        dist = np.where(better, dq, dist)
        best = np.where(better[..., None], q, best)
    return dist, best


# ---------------------------------------------------------------- tests


@pytest.mark.parametrize("split", ["sah", "median"])
def test_bvh_invariants(split):
    # every triangle in exactly one leaf; child boxes inside parents; each part's subtree holds only that part
    rng = np.random.default_rng(1)
    v, f, parts = random_soup(rng, 500, 5)
    tri = v[f]
    bvh = build_bvh(tri.min(axis=1), tri.max(axis=1), parts, 6, leaf_size=4, split=split)
    nodes = bvh.nodes
    assert sorted(bvh.order.tolist()) == list(range(len(f)))
    seen = np.zeros(len(f), int)

    def walk(k, part):
        a, b = int(nodes[k, 6]), int(nodes[k, 7])
        if b < 0:
            leaf = bvh.order[a:a - b]
            seen[leaf] += 1
            assert np.all(tri[leaf].min(axis=1) >= nodes[k, 0:3]) and np.all(tri[leaf].max(axis=1) <= nodes[k, 3:6])
            if part is not None:
                assert np.all(parts[leaf] == part)
            return
        for c in (a, b):
            assert np.all(nodes[c, 0:3] >= nodes[k, 0:3]) and np.all(nodes[c, 3:6] <= nodes[k, 3:6])
            walk(c, part)

    walk(0, None)
    assert np.all(seen == 1)
    assert bvh.depth <= 2 + int(np.ceil(np.log2(len(f)))) + 8  # balanced enough for the traversal stack
    assert bvh.part_roots[5] == -1  # part 5 has no triangle
    for p in range(5):
        walk(int(bvh.part_roots[p]), p)


def test_all_hits_match_brute_force():
    rng = np.random.default_rng(2)
    v, f, parts = random_soup(rng)
    o = rng.uniform(-0.5, 1.5, (300, 3))
    d = rng.normal(size=(300, 3)) * rng.uniform(0.5, 2.0, (300, 1))  # directions of any length
    rc = RayCaster(v, f, parts)
    h = rc.all_hits(o, d)
    R, T, t, s = brute_hits(v, f, o, d)
    key = np.lexsort((t, R))
    assert len(h) == len(R)
    np.testing.assert_array_equal(h.ray, R[key])
    np.testing.assert_array_equal(h.triangle, T[key])
    np.testing.assert_allclose(h.t, t[key], rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(h.sign, s[key])
    np.testing.assert_array_equal(h.part, parts[T[key]])
    np.testing.assert_array_equal(h.offsets, np.concatenate([[0], np.cumsum(np.bincount(R, minlength=300))]))
    # a tiny first-pass room forces the second pass: same answer
    h1 = rc.all_hits(o, d, room=1, chunk=64)
    for name in ("ray", "t", "part", "triangle", "sign", "offsets"):
        np.testing.assert_array_equal(getattr(h1, name), getattr(h, name))


def test_first_hit_with_exclusion_matches_brute_force():
    rng = np.random.default_rng(3)
    v, f, parts = random_soup(rng)
    o = rng.uniform(-0.5, 1.5, (400, 3))
    d = rng.normal(size=(400, 3))
    d[:250] = v[f[rng.integers(0, len(f), 250)]].mean(axis=1) - o[:250]  # aimed at triangle centroids
    rc = RayCaster(v, f, parts)
    ex = rng.integers(-1, 3, 400)
    t, part, tri = rc.first_hit(o, d, t_min=0.05, exclude_part=ex)
    R, T, tt, _ = brute_hits(v, f, o, d)
    ok = (tt > 0.05) & (parts[T] != ex[R])
    best = np.full(400, np.inf)
    np.minimum.at(best, R[ok], tt[ok])
    np.testing.assert_allclose(t, best, rtol=1e-10)
    hit = np.isfinite(best)
    assert np.all(part[~hit] == -1) and np.all(tri[~hit] == -1)
    assert np.all(parts[tri[hit]] == part[hit]) and np.all(part[hit] != ex[hit])
    assert hit.sum() > 100 and (~hit).sum() > 10  # both cases exercised


def test_nearest_per_part_and_closest_match_brute_force():
    rng = np.random.default_rng(4)
    v, f, parts = random_soup(rng, 200, 4)
    p = rng.uniform(-0.2, 1.2, (150, 3))
    rc = RayCaster(v, f, parts)
    dist, cp = brute_closest(v, f, p)
    radius = 0.15
    near = rc.nearest_per_part(p, radius)
    rows = []
    for k in range(len(p)):
        for q in range(4):
            dq = dist[k, parts == q]
            if dq.size and dq.min() <= radius:
                rows.append((k, q, dq.min()))
    rows = np.array(rows)
    np.testing.assert_array_equal(near.point, rows[:, 0].astype(int))
    np.testing.assert_array_equal(near.part, rows[:, 1].astype(int))
    np.testing.assert_allclose(near.distance, rows[:, 2], rtol=1e-9, atol=1e-12)
    assert np.any(np.bincount(near.point) > 1)
    # the closest point lies on the reported triangle, with the reported barycentrics
    tri = v[f[near.triangle]]
    np.testing.assert_allclose(np.einsum("hi,hij->hj", near.barycentric, tri), near.closest, atol=1e-12)
    assert np.all(near.barycentric >= -1e-12)
    np.testing.assert_allclose(np.linalg.norm(near.closest - p[near.point], axis=1), near.distance, atol=1e-12)
    assert np.all(parts[near.triangle] == near.part)

    want = rng.integers(0, 4, len(p))
    d1, t1, c1, b1 = rc.closest(p, want)
    masked = np.where(parts[None, :] == want[:, None], dist, np.inf)
    np.testing.assert_allclose(d1, masked.min(axis=1), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c1, cp[np.arange(len(p)), masked.argmin(axis=1)], atol=1e-9)
    assert np.all(parts[t1] == want)
    np.testing.assert_allclose(np.einsum("hi,hij->hj", b1, v[f[t1]]), c1, atol=1e-12)
    d_any, t_any, _, _ = rc.closest(p)
    np.testing.assert_allclose(d_any, dist.min(axis=1), rtol=1e-9, atol=1e-12)


def test_icosphere_hits_match_the_sphere():
    # rays towards random points of the unit ball: two crossings, entering then leaving, each within the
    # tessellation's gap (the faces lie between the inradius r_in and 1) of the exact ray-sphere hit
    v, f = icosphere(4)
    tri = v[f]
    r_in = np.min(np.abs(np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), tri[:, 0]))
                  / np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1))
    rng = np.random.default_rng(5)
    n = 2000
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    o = -3 * d + rng.uniform(-0.7, 0.7, (n, 3)) * 0.577  # impact parameter < 0.7
    rc = RayCaster(v, f, np.zeros(len(f), int))
    h = rc.all_hits(o, d)
    assert np.all(np.diff(h.offsets) == 2)
    np.testing.assert_array_equal(h.sign.reshape(-1, 2), np.tile([-1, 1], (n, 1)))
    b = np.einsum("ij,ij->i", o, d)
    disc = np.sqrt(b * b - (np.einsum("ij,ij->i", o, o) - 1))
    exact = np.stack([-b - disc, -b + disc], 1)
    # the hit lies between the sphere of radius r_in and the unit sphere: |dt| <= their gap along the ray
    bound = disc - np.sqrt(disc ** 2 - (1 - r_in ** 2)) + 1e-12
    assert np.all(np.abs(h.t.reshape(-1, 2) - exact) <= bound[:, None])
    x = o[h.ray] + h.t[:, None] * d[h.ray]
    r = np.linalg.norm(x, axis=1)
    assert np.all((r >= r_in - 1e-12) & (r <= 1 + 1e-12))
    # rays starting inside leave once
    h2 = rc.all_hits(np.zeros((50, 3)), d[:50])
    assert np.all(np.diff(h2.offsets) == 1) and np.all(h2.sign == 1)
    t, part, _ = rc.first_hit(o, d)
    np.testing.assert_allclose(t, h.t[0::2], rtol=1e-13)


def test_rays_through_shared_edges_and_vertices_cross_once():
    # axis-aligned rays through the cube's face diagonals, face edges and corners, and rays through
    # icosphere vertices: a closed surface is crossed exactly once entering and once leaving
    v, f = cube_mesh()
    rc = RayCaster(v, f, np.zeros(len(f), int))
    g = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    Y, Z = np.meshgrid(g, g, indexing="ij")
    yz = np.stack([Y.ravel(), Z.ravel()], 1)
    interior = np.all((yz > 0) & (yz < 1), axis=1)
    o = np.concatenate([np.full((len(yz), 1), -1.0), yz], axis=1)
    h = rc.all_hits(o, np.tile([1.0, 0.0, 0.0], (len(o), 1)))
    counts = np.diff(h.offsets)
    assert np.all(counts[interior] == 2)  # includes (0.25, 0.25), (0.5, 0.5): on the face diagonal
    assert np.all(h.sign.reshape(-1)[np.repeat(interior, counts)].reshape(-1, 2) == [-1, 1])
    # an oblique ray through the corner (0, 0, 0) and the centre: enters at the corner (three faces meet,
    # each seen twice) once, leaves through the opposite corner once
    hc = rc.all_hits(np.array([[-1.0, -1.0, -1.0]]), np.array([[1.0, 1.0, 1.0]]))
    np.testing.assert_array_equal(hc.sign, [-1, 1])
    np.testing.assert_allclose(hc.t, [1.0, 2.0], rtol=1e-12)
    vs, fs = icosphere(2)
    rs = RayCaster(vs, fs, np.zeros(len(fs), int))
    hs = rs.all_hits(3 * vs, -vs)  # through a vertex (5 or 6 triangles) and its antipode
    assert np.all(np.diff(hs.offsets) == 2)
    np.testing.assert_allclose(hs.t.reshape(-1, 2), [[2.0, 4.0]] * len(vs), rtol=1e-12)
    # on an edge midpoint between two parts: the same part rule keeps one crossing per part
    two = RayCaster(v, f, (np.arange(len(f)) >= 6).astype(int))  # the halves of each face: parts 0, 1
    h2 = two.all_hits(np.array([[-1.0, 0.5, 0.5]]), np.array([[1.0, 0.0, 0.0]]))
    assert len(h2) == 4  # each face's two triangles are different parts: both crossings kept per face
    np.testing.assert_allclose(h2.t, [1, 1, 2, 2], rtol=1e-12)


def test_degenerate_and_empty_input():
    v, f = cube_mesh()
    f2 = np.concatenate([f, [[0, 0, 1], [0, 1, 1]]])  # two zero-area triangles
    rc = RayCaster(v, f2, np.zeros(len(f2), int))
    assert rc.n_degenerate == 2
    h = rc.all_hits(np.array([[-1.0, 0.3, 0.4]]), np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(h.t, [1.0, 2.0])
    empty = RayCaster(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros(0, int))
    assert len(empty.all_hits(np.zeros((3, 3)), np.ones((3, 3)))) == 0
    t, part, tri = empty.first_hit(np.zeros((3, 3)), np.ones((3, 3)))
    assert np.all(np.isinf(t)) and np.all(part == -1)
    with pytest.raises(ValueError):
        RayCaster(v, f + 100, np.zeros(len(f), int))


def test_scene_mesh_merges_parts():
    # two tessellations (a cube and a shifted copy with a vertex basis): offsets, part ids and the
    # block-diagonal basis reproduce the merged vertices
    import scipy.sparse as sp

    v, f = cube_mesh()
    t0 = Tessellation(v, f, np.zeros((8, 2)), sp.identity(8, format="csr"))
    t1 = Tessellation(v[:4] + 2.0, f[:2] % 4, np.ones((4, 2)), sp.identity(4, format="csr"))
    m = merge_tessellations([t0, t1])
    np.testing.assert_array_equal(m.vertex_offsets, [0, 8, 12])
    np.testing.assert_array_equal(m.triangle_offsets, [0, 12, 14])
    np.testing.assert_array_equal(m.triangle_parts, [0] * 12 + [1] * 2)
    np.testing.assert_array_equal(m.triangles[12:], f[:2] % 4 + 8)
    np.testing.assert_allclose(m.deformed(np.concatenate([v, v[:4] + 2.0])), m.vertices)
    rc = m.caster()
    t, part, _ = rc.first_hit(np.array([[-1.0, 0.5, 0.5]]), np.array([[1.0, 0.0, 0.0]]))
    assert part[0] == 0 and t[0] == pytest.approx(1.0)
