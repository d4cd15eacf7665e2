"""The triangulation of trimmed parameter domains (TrimmedNurbsSurface.tessellate).

Expected values come from mathematics: the area of a square less inscribed regular polygons
(shoelace), its distance from the disc's area (bounded by the polygon's sagitta), and the
combinatorics of a conforming, edge-manifold, consistently oriented triangle mesh. Point-in-region
checks use matplotlib's path test, not the shapely code the tessellation is built with.
"""
import numpy as np
import pytest
from matplotlib.path import Path

from smem_core.errors import GeometryError
from smem_plugins.geometry.generators import flat_patch
from smem_plugins.geometry.nurbs.surface import NurbsSurface
from smem_plugins.geometry.nurbs.trimmed import TrimmedNurbsSurface, _without_pinches

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]])


def circle(n, centre, radius):
    """(n + 1, 2) closed regular n-gon inscribed in a circle, clockwise (a hole)."""
    th = -np.linspace(0.0, 2 * np.pi, n + 1)
    th[-1] = 0.0
    return np.stack([centre[0] + radius * np.cos(th), centre[1] + radius * np.sin(th)], 1)


def shoelace(loop):
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])


def identity_patch(ku, kv):
    """Bilinear B-spline patch S(u, v) = (u, v, 0) on the knot vectors ku, kv (degree 1)."""
    gu, gv = np.asarray(ku[1:-1], float), np.asarray(kv[1:-1], float)  # Greville points of degree 1
    U, V = np.meshgrid(gu, gv, indexing="ij")
    grid = np.stack([U, V, np.zeros_like(U)], 2)
    return NurbsSurface((1, 1), (np.asarray(ku, float), np.asarray(kv, float)), grid, None, "id")


def uv_area(t):
    p = t.params[t.triangles]
    return 0.5 * ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                  - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))


def check_mesh(part, t):
    """Conforming, edge-manifold, consistently oriented; boundary edges are the loop segments."""
    tris = t.triangles
    assert tris.size and tris.min() >= 0 and tris.max() < len(t.params)
    # every vertex distinct and used
    assert len(np.unique(t.params, axis=0)) == len(t.params)
    assert set(np.unique(tris).tolist()) == set(range(len(t.params)))
    # counter-clockwise in (u, v): positive signed area
    assert np.all(uv_area(t) > 0)
    # directed edges: each appears once; an interior edge is met once in each direction
    directed = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)
    und, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert counts.max() == 2
    # boundary edges (met once) are exactly the loop segments: a T-junction would leave a grid
    # vertex inside a long edge and show up as boundary edges off the loops
    index = {tuple(p): k for k, p in enumerate(t.params)}
    segs = set()
    for L in part.loops:
        for a, b in zip(L[:-1], L[1:]):
            segs.add(tuple(sorted((index[tuple(a)], index[tuple(b)]))))
    boundary = {tuple(e) for e in und[counts == 1].tolist()}
    assert boundary == segs
    # Euler characteristic of a disc with h holes: V - E + F = 1 - h
    assert len(t.params) - len(und) + len(tris) == 2 - len(part.loops)


def distance_to_loops(x, loops):
    """(k,) distance of (k, 2) points to the loops' segments."""
    a = np.concatenate([L[:-1] for L in loops])
    b = np.concatenate([L[1:] for L in loops])
    ab = b - a
    s = np.clip(np.einsum("kij,ij->ki", x[:, None] - a[None], ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return np.linalg.norm(a[None] + s[..., None] * ab[None] - x[:, None], axis=2).min(axis=1)


def centroids_inside(part, t):
    c = t.params[t.triangles].mean(axis=1)
    inside = Path(part.loops[0]).contains_points(c)
    for hole in part.loops[1:]:
        inside &= ~Path(hole).contains_points(c)
    return inside


@pytest.mark.parametrize("n", [8, 32, 128, 512])
def test_square_with_circular_hole_area_inside_and_conforming(n):
    r = 0.3
    part = TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [1, 0, 0], [0, 1, 0], degree=2),
                                            [SQUARE, circle(n, (0.5, 0.5), r)], name="plate")
    t = part.tessellate(16)
    a = uv_area(t).sum()
    polygon = 0.5 * n * r * r * np.sin(2 * np.pi / n)
    assert a == pytest.approx(1.0 - polygon, rel=1e-13)
    # against the exact region 1 - pi r^2: the inscribed polygon leaves out at most pi r^2 (2 pi / n)^2 / 6
    excess = a - (1.0 - np.pi * r * r)
    assert 0.0 < excess <= np.pi * r * r * (2 * np.pi / n) ** 2 / 6
    assert np.all(centroids_inside(part, t))
    c = t.params[t.triangles].mean(axis=1)
    assert np.linalg.norm(c - 0.5, axis=1).min() > r * np.cos(np.pi / n)
    check_mesh(part, t)
    # interior vertices, not only fans between loop points: a grid point farther than (sqrt 2 + 1/3)
    # cells from every loop has its four cells inside and clear of the loops, so it is a vertex
    h = 1.0 / 16
    g = np.linspace(0, 1, 17)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    inside = Path(part.loops[0]).contains_points(grid) & ~Path(part.loops[1]).contains_points(grid)
    deep = grid[inside & (distance_to_loops(grid, part.loops) > (np.sqrt(2) + 1 / 3) * h)]
    assert len(deep) >= 4
    assert np.isclose(np.linalg.norm(t.params[None] - deep[:, None], axis=2), 0).any(axis=1).all()


def test_several_holes_on_nonuniform_spans_of_a_shifted_domain():
    ku = [0.0, 0.0, 0.5, 2.0, 2.0]
    kv = [1.0, 1.0, 1.2, 1.5, 2.0, 2.0]
    outer = np.array([[0.1, 1.05], [1.9, 1.1], [1.7, 1.95], [0.3, 1.8], [0.1, 1.05]])
    holes = [circle(40, (0.6, 1.45), 0.15), circle(24, (1.35, 1.5), 0.12), circle(6, (1.2, 1.25), 0.05)]
    part = TrimmedNurbsSurface.from_surface(identity_patch(ku, kv), [outer] + holes, name="holes")
    t = part.tessellate(4)
    exact = shoelace(outer) + sum(shoelace(h) for h in holes)  # holes are clockwise: negative areas
    assert uv_area(t).sum() == pytest.approx(exact, rel=1e-13)
    # S(u, v) = (u, v, 0): the model-space area is the same number
    e1 = t.vertices[t.triangles[:, 1]] - t.vertices[t.triangles[:, 0]]
    e2 = t.vertices[t.triangles[:, 2]] - t.vertices[t.triangles[:, 0]]
    assert 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).sum() == pytest.approx(exact, rel=1e-12)
    assert np.all(centroids_inside(part, t))
    check_mesh(part, t)


def test_band_pinched_between_diagonal_whole_cells():
    # cells of 1/8: small holes in the lower-right and upper-left cells at (0.5, 0.5) leave the
    # lower-left and upper-right cells whole, touching only at the corner (0.5, 0.5)
    holes = [circle(12, (0.6, 0.4), 0.01), circle(12, (0.4, 0.6), 0.01)]
    part = TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [1, 0, 0], [0, 1, 0]), [SQUARE] + holes,
                                            name="pinch")
    t = part.tessellate(8)
    assert uv_area(t).sum() == pytest.approx(1.0 + sum(shoelace(h) for h in holes), rel=1e-13)
    assert np.all(centroids_inside(part, t))
    check_mesh(part, t)


def test_many_small_holes_at_several_resolutions():
    """Random, disjoint small polygonal holes (fixed seed): the band meets whole cells in every way."""
    import shapely

    rng = np.random.default_rng(7)
    inner = shapely.Polygon(SQUARE).buffer(-0.002)
    for _ in range(6):
        holes, taken = [], []
        while len(holes) < 25:
            h = circle(int(rng.integers(3, 20)), rng.uniform(0.05, 0.95, 2), rng.uniform(0.003, 0.04))
            g = shapely.Polygon(h).buffer(0.002)
            if inner.contains(g) and not any(g.intersects(q) for q in taken):
                holes.append(h)
                taken.append(g)
        part = TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [1, 0, 0], [0, 1, 0]), [SQUARE] + holes)
        for res in (8, 16, 32):
            t = part.tessellate(res)
            assert uv_area(t).sum() == pytest.approx(1.0 + sum(shoelace(h) for h in holes), rel=1e-12)
            assert np.all(centroids_inside(part, t))
            check_mesh(part, t)


def test_pinches_are_removed_from_the_whole_cell_mask():
    w = np.array([[1, 0, 0],
                  [0, 1, 1],
                  [0, 1, 0]], bool)
    out = _without_pinches(w)
    # (0, 0)-(1, 1) meet at a corner only: (0, 0) goes; (1, 2)-(2, 1) are joined through (1, 1)
    assert out.tolist() == [[0, 0, 0], [0, 1, 1], [0, 1, 0]]
    chain = np.eye(4, dtype=bool)  # a diagonal chain: every cell but the last goes, one pass at a time
    assert _without_pinches(chain).sum() == 1
    anti = np.fliplr(np.eye(3, dtype=bool))
    assert _without_pinches(anti).sum() == 1


def test_untrimmed_loop_keeps_the_grid_and_shares_its_vertices():
    # the domain's own boundary as the loop: the vertices are the grid's, two triangles per cell
    # away from the boundary row, fans only where the loop has no point to offer
    part = TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [2, 0, 0], [0, 1, 0], degree=3), [SQUARE])
    t = part.tessellate(6)
    grid = np.linspace(0, 1, 7)
    on_grid = np.isclose(t.params[:, :1], grid).any(1) & np.isclose(t.params[:, 1:], grid).any(1)
    assert on_grid.all()
    assert uv_area(t).sum() == pytest.approx(1.0, rel=1e-14)
    check_mesh(part, t)
    # 4 x 4 whole interior cells (32 triangles) and the band along the edges, a polygon with one hole
    # and 4 + 16 vertices (the corners, the block's outline): V + 2 h - 2 = 20 triangles
    assert len(t.triangles) == 32 + 20


def test_a_failed_triangulation_is_a_clear_error(monkeypatch):
    import shapely

    part = TrimmedNurbsSurface.from_surface(flat_patch([0, 0, 0], [1, 0, 0], [0, 1, 0]),
                                            [SQUARE, circle(16, (0.5, 0.5), 0.2)], name="lid")
    real = shapely.constrained_delaunay_triangles

    def shifted(geom):  # a triangulator that moves one corner off every loop and grid point
        out = real(geom)
        coords = shapely.get_coordinates(out)
        coords[1] += 0.01
        return shapely.set_coordinates(out, coords)

    monkeypatch.setattr(shapely, "constrained_delaunay_triangles", shifted)
    with pytest.raises(GeometryError, match=r"lid.*could not be triangulated.*new point at \(u, v\)"):
        part.tessellate(8)

    def failing(geom):
        raise shapely.errors.GEOSException("TopologyException: side location conflict")

    monkeypatch.setattr(shapely, "constrained_delaunay_triangles", failing)
    with pytest.raises(GeometryError, match=r"lid.*could not be triangulated.*side location conflict"):
        part.tessellate(8)
