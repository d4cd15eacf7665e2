"""Ray-cast and voxel volume quadrature on exact NURBS solids.

Reference values are exact: ball V = 4/3 pi R^3, I = 2/5 V R^2; ring torus
(major a, minor b, axis z) V = 2 pi^2 a b^2, I_zz = V (a^2 + 3/4 b^2),
I_xx = I_yy = V (a^2/2 + 5/8 b^2); cylinder (radius r, height h, axis z)
V = pi r^2 h, I_zz = V r^2 / 2, I_xx = I_yy = V (r^2/4 + h^2/12); unit density.
Hits are cast on the tessellation and refined on the NURBS surfaces
(``refine``) unless a test says otherwise.
"""
import jsonschema
import numpy as np
import pytest

from smem_core.errors import SmemError
from smem_core.geometry import Model
from smem_core.kernels.scene_mesh import scene_mesh
from smem_core.stages.quadrature import QuadratureRule
from smem_plugins.geometry.generators import box, cylinder, flat_patch, sphere, torus
from smem_plugins.quadrature import QUADRATURE_RULES, RaycastQuadrature, VoxelQuadrature
from smem_plugins.quadrature.raycast import inside_intervals, interval_rule

C0 = np.array([0.3, -0.2, 0.1])
GRIDS = [8, 16, 32, 64, 128]


def solid(name):
    """(model, exact volume, exact inertia about the centroid, centroid)."""
    if name == "sphere":
        V = 4 / 3 * np.pi
        return sphere(1.0, C0), V, 0.4 * V * np.eye(3), C0
    if name == "torus":
        a, b = 1.0, 0.25
        V = 2 * np.pi ** 2 * a * b * b
        return torus(a, b, C0), V, np.diag([V * (a * a / 2 + 5 / 8 * b * b)] * 2 + [V * (a * a + 0.75 * b * b)]), C0
    if name == "cylinder":
        r, h = 0.5, 1.5
        V = np.pi * r * r * h
        return cylinder(r, h, C0), V, np.diag([V * (r * r / 4 + h * h / 12)] * 2 + [V * r * r / 2]), C0
    if name == "two_spheres":  # disjoint balls of radii 1 and 0.6: the grid is not symmetric about the centroid
        c1, c2, R1, R2 = np.zeros(3), np.array([2.0, 0.5, 0.3]), 1.0, 0.6
        V1, V2 = 4 / 3 * np.pi * R1 ** 3, 4 / 3 * np.pi * R2 ** 3
        C = (V1 * c1 + V2 * c2) / (V1 + V2)
        I = np.zeros((3, 3))
        for Vi, Ri, ci in ((V1, R1, c1), (V2, R2, c2)):  # parallel axis theorem
            r = ci - C
            I += 0.4 * Vi * Ri * Ri * np.eye(3) + Vi * (r @ r * np.eye(3) - np.outer(r, r))
        return Model(parts=sphere(R1, c1).parts + sphere(R2, c2).parts), V1 + V2, I, C
    raise KeyError(name)


def order(h, e):
    """Least-squares slope of log e against log h."""
    return float(np.polyfit(np.log(h), np.log(e), 1)[0])


def errors(model, mesh, caster, V, I, C, **cfg):
    out = []
    for n in GRIDS:
        q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [n, n], **cfg}).build(model, caster, mesh=mesh)
        out.append((abs(q.total_volume - V) / V, np.linalg.norm(q.centroid() - C),
                    np.abs(q.inertia() - I).max() / np.abs(I).max()))
    return np.array(out)


@pytest.mark.parametrize("name, v_tol, order_min", [("sphere", 5e-4, 1.8), ("torus", 1e-3, 1.4),
                                                    ("cylinder", 4e-3, 1.2)])
def test_volume_and_inertia_converge_gauss_legendre(name, v_tol, order_min):
    # 2 Gauss points integrate 1, x, x^2 exactly along a ray, so the error is the cross-section sum's
    # (a chord length with a square-root edge at the silhouette; the cylinder's rays run along its axis,
    # where the chord length jumps at the wall): observed orders sphere 2.0, torus 1.7, cylinder 1.3
    model, V, I, C = solid(name)
    mesh = scene_mesh(model, 24)
    e = errors(model, mesh, mesh.caster(), V, I, C, rule="gauss_legendre", points_per_interval=2)
    h = 1.0 / np.array(GRIDS)
    assert e[-1, 0] < v_tol and e[-1, 2] < 2 * v_tol
    assert order(h, e[:, 0]) > order_min
    assert order(h, e[:, 2]) > order_min


def test_centroid_converges_on_an_asymmetric_model():
    model, V, I, C = solid("two_spheres")
    mesh = scene_mesh(model, 24)
    e = errors(model, mesh, mesh.caster(), V, I, C)
    h = 1.0 / np.array(GRIDS)
    assert e[-1, 1] < 1e-4 and order(h, e[:, 1]) > 1.8  # observed 2.3 (volume and inertia 1.9)
    assert e[-1, 0] < 2e-4 and order(h, e[:, 0]) > 1.5
    assert e[-1, 2] < 2e-4 and order(h, e[:, 2]) > 1.5


def test_uniform_midpoints_stall_unless_the_points_per_interval_grow():
    # with a fixed number n of midpoints per interval the error in x^2 along the ray stays at its
    # O(1/n^2) value however fine the grid; with n growing like the grid (n = N/4) it converges
    model, V, I, C = solid("two_spheres")
    mesh = scene_mesh(model, 24)
    caster = mesh.caster()
    fixed = errors(model, mesh, caster, V, I, C, rule="midpoint", points_per_interval=2)
    gauss = errors(model, mesh, caster, V, I, C, rule="gauss_legendre", points_per_interval=2)
    np.testing.assert_allclose(fixed[:, :2], gauss[:, :2], rtol=1e-9, atol=1e-12)  # 1 and x: both exact
    assert fixed[-1, 2] > 1e-2 and fixed[-1, 2] > 0.5 * fixed[1, 2]
    assert gauss[-1, 2] < gauss[1, 2] / 30
    growing = []
    for n in GRIDS:
        q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [n, n], "rule": "midpoint",
                                           "points_per_interval": n // 4}).build(model, caster, mesh=mesh)
        growing.append(np.abs(q.inertia() - I).max() / np.abs(I).max())
    assert order(1.0 / np.array(GRIDS), growing) > 1.5  # observed about 2


def test_midpoint_error_along_rays_is_second_order_in_points_per_interval():
    # on the same rays, the composite midpoint rule's error for a quadratic is exactly
    # sum L^3 f'' / (24 n^2): the difference to Gauss-Legendre (exact) falls by 4 per doubling of n
    model, *_ = solid("two_spheres")
    mesh = scene_mesh(model, 8)
    caster = mesh.caster()
    build = lambda rule, n: RaycastQuadrature.from_config(  # noqa: E731
        {"grid": [24, 24], "rule": rule, "points_per_interval": n, "moment_fit": False}).build(model, caster)
    ref = build("gauss_legendre", 2).second_moment(np.zeros(3))
    np.testing.assert_allclose(build("gauss_legendre", 5).second_moment(np.zeros(3)), ref, rtol=1e-12)
    diff = [np.abs(build("midpoint", n).second_moment(np.zeros(3)) - ref).max() for n in (2, 4, 8)]
    np.testing.assert_allclose(np.array(diff[:-1]) / np.array(diff[1:]), 4.0, rtol=1e-6)


def test_tessellation_error_floor_and_refinement():
    # on a fine grid the volume of the tessellated sphere is short by O(h^2) in the tessellation's edge
    # length; refined hits leave only the rays that miss the polygonal silhouette: O(h^3) or better
    model, V, _, _ = solid("sphere")
    raw, refined = [], []
    for res in (4, 8, 16):
        mesh = scene_mesh(model, res)
        caster = mesh.caster()
        for out, refine in ((raw, 0), (refined, 8)):
            q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [200, 200], "refine": refine}).build(model, caster, mesh=mesh)
            out.append(abs(q.total_volume - V) / V)
    h = 1.0 / np.array([4, 8, 16])
    assert 1.8 < order(h, raw) < 2.2  # observed 1.97
    assert order(h, refined) > 3.0  # observed 3.3
    assert np.all(np.array(refined) < np.array(raw) / 5)


def overlapping_boxes():
    return Model(parts=box((0, 0, 0), (2, 2, 2)).parts + box((1, 1, 1), (3, 3, 3)).parts)


def test_union_of_overlapping_boxes():
    # [0,2]^3 and [1,3]^3 overlap in [1,2]^3: union 8 + 8 - 1 = 15, even-odd 15 - 1 = 14; the cells of a
    # 6 x 6 grid over [0,3]^2 do not straddle any face, so both are exact
    model = overlapping_boxes()
    for axis in ("x", "y", "z"):
        q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [6, 6], "axis": axis}).build(model)
        assert q.total_volume == pytest.approx(15.0, rel=1e-12)
        assert q.report["unmatched_rays"] == 0
        np.testing.assert_allclose(q.centroid(), 1.5, rtol=1e-12)  # symmetric about (1.5, 1.5, 1.5)
    q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [6, 6], "inside_rule": "parity"}).build(model)
    assert q.total_volume == pytest.approx(14.0, rel=1e-12)
    for rule, want in (("winding", 15.0), ("parity", 14.0)):
        v = VoxelQuadrature.from_config({"moment_fit": False, "grid": [6, 6, 6], "inside_rule": rule}).build(model)
        assert v.total_volume == pytest.approx(want, rel=1e-12) and len(v) == round(want / 0.125)


def test_rays_through_edges_shared_by_parts():
    # a 3 x 3 grid over the unit box puts rays on the edges (and the corner) between 2 x 2 tiles: a
    # crossing there is found on every tile around it and must count once; exact volume 1
    tiles = box(divisions=2).parts
    for parts in (tiles, [p for p in tiles if not p.name.startswith("zmax")] + [box().parts[5]]):
        for rule in ("winding", "parity"):
            q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [3, 3], "axis": "z", "inside_rule": rule}).build(
                Model(parts=parts))
            assert q.total_volume == pytest.approx(1.0, rel=1e-12)
            assert q.report["unmatched_rays"] == 0 and q.report["overlap_rays"] == 0
            assert q.report["merged_rays"] == 5  # 4 rays on an edge, 1 at the corner
    # two closed boxes sharing their bottom face: both crossings there are real, the union is [0,1]^2 x [0,2]
    stacked = Model(parts=box((0, 0, 0), (1, 1, 1)).parts + box((0, 0, 0), (1, 1, 2)).parts)
    q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [4, 4], "axis": "z"}).build(stacked)
    assert q.total_volume == pytest.approx(2.0, rel=1e-12) and q.report["merged_rays"] == 0


def test_open_box_reports_unmatched_rays():
    # unit box of 2 x 2 tiles per face without the tile zmax_0_0 ([0, .5] x [0, .5] at z = 1): rays along z
    # through the hole cross once (unmatched, their open interval dropped); rays along x never meet it
    parts = [p for p in box(divisions=2).parts if p.name != "zmax_0_0"]
    assert len(parts) == 23
    model = Model(parts=parts)
    q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [8, 8], "axis": "z"}).build(model)
    assert q.report["unmatched_rays"] == 16 and q.report["dropped_intervals"] == 16
    assert q.total_volume == pytest.approx(0.75, rel=1e-12)
    q = RaycastQuadrature.from_config({"moment_fit": False, "grid": [8, 8], "axis": "x"}).build(model)
    assert q.report["unmatched_rays"] == 0 and q.total_volume == pytest.approx(1.0, rel=1e-12)


def test_no_point_inside_is_a_clear_error_and_parity_ignores_orientation():
    patch = Model(parts=[flat_patch((0, 0, 0), (1, 0, 0), (0, 1, 0))])
    with pytest.raises(SmemError, match="closed"):
        RaycastQuadrature.from_config({"moment_fit": False, "grid": [4, 4], "axis": "z"}).build(patch)
    ball = sphere(1.0)
    inward = Model(parts=[p.with_control_points(-p.control_points) for p in ball.parts])  # x -> -x flips normals
    with pytest.raises(SmemError, match="oriented"):
        RaycastQuadrature.from_config({"moment_fit": False, "grid": [8, 8]}).build(inward)
    a = RaycastQuadrature.from_config({"moment_fit": False, "grid": [16, 16], "inside_rule": "parity"}).build(inward)
    b = RaycastQuadrature.from_config({"moment_fit": False, "grid": [16, 16]}).build(ball)
    assert a.total_volume == pytest.approx(b.total_volume, rel=1e-12)
    with pytest.raises(SmemError):
        VoxelQuadrature.from_config({"moment_fit": False, "grid": [4, 4, 4], "axis": "z"}).build(patch)


def test_voxel_and_raycast_agree():
    # different point sets, inside decided along a different axis: both approach the exact values
    model, V, I, C = solid("two_spheres")
    mesh = scene_mesh(model, 16)
    caster = mesh.caster()
    r = RaycastQuadrature.from_config({"moment_fit": False, "grid": [64, 64]}).build(model, caster, mesh=mesh)
    assert r.report["axis"] == "x"
    vox = [VoxelQuadrature.from_config({"moment_fit": False, "grid": [n, n, n], "axis": "z"}).build(model, caster, mesh=mesh)
           for n in (16, 32, 64)]
    ev = [abs(v.total_volume - V) / V for v in vox]
    assert ev[-1] < 5e-3 and ev[-1] < ev[0] / 3
    assert abs(vox[-1].total_volume - r.total_volume) / V < 5e-3
    assert np.linalg.norm(vox[-1].centroid() - r.centroid()) < 5e-3
    np.testing.assert_allclose(vox[-1].inertia(), r.inertia(), atol=1e-2 * np.abs(I).max())
    assert np.all(vox[-1].volumes == vox[-1].report["cell_volume"])


def test_intervals_from_crossings():
    # one ray: enter A, enter B, leave A, leave B -> winding: one interval [1, 4]; parity: [1, 2], [3, 4]
    ray = np.zeros(4, np.int64)
    t = np.array([1.0, 2.0, 3.0, 4.0])
    sign = np.array([-1, -1, 1, 1], np.int8)
    off = np.array([0, 4])
    w = inside_intervals(ray, t, sign, off, "winding")
    np.testing.assert_array_equal(np.stack([w.a, w.b], 1), [[1, 4]])
    p = inside_intervals(ray, t, sign, off, "parity")
    np.testing.assert_array_equal(np.stack([p.a, p.b], 1), [[1, 2], [3, 4]])
    # a second ray that enters and never leaves: unmatched, tail dropped
    w2 = inside_intervals(np.array([0, 0, 1]), np.array([1.0, 2.0, 5.0]), np.array([-1, 1, -1], np.int8),
                          np.array([0, 2, 3]), "winding")
    assert (w2.unmatched_rays, w2.dropped, len(w2.a)) == (1, 1, 1)
    x, wt = interval_rule("gauss_legendre", 3)
    assert wt.sum() == pytest.approx(1.0) and (wt * x ** 5).sum() == pytest.approx(1 / 6)  # exact to degree 5
    x, wt = interval_rule("midpoint", 4)
    np.testing.assert_allclose(x, [0.125, 0.375, 0.625, 0.875])


def test_stage_declarations():
    assert {c.type for c in QUADRATURE_RULES} == {"raycast", "voxel"}
    assert all(issubclass(c, QuadratureRule) for c in QUADRATURE_RULES)
    schema = RaycastQuadrature.schema()
    jsonschema.validate({"type": "raycast", "grid": [8, 4], "rule": "midpoint"}, schema)
    for bad in ({"type": "raycast", "grid": [0, 4]}, {"type": "raycast", "grid": [4]},
                {"type": "raycast", "axis": "w"}, {"type": "raycast", "inside_rule": "odd"}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)
    jsonschema.validate({"type": "voxel", "grid": [4, 5, 6]}, VoxelQuadrature.schema())
    q = RaycastQuadrature.from_config({"type": "raycast"})
    assert q.config["grid"] == [16, 16] and q.config["points_per_interval"] == 4
    assert q.config["rule"] == "gauss_legendre" and q.config["inside_rule"] == "winding"
    out = q.build(sphere(1.0))
    rep = out.report
    assert rep["rays"] == 256 and rep["points"] == len(out) == 4 * rep["intervals"]
    assert rep["total_volume"] == pytest.approx(out.volumes.sum()) and rep["time_s"] > 0
    assert np.all(out.volumes > 0)


# ---------------------------------------------------------------- moment fitting (every rule at its defaults)
@pytest.mark.parametrize("rule", ["raycast", "raycast_aligned", "voxel"])
@pytest.mark.parametrize("solid", [
    {"type": "cylinder", "radius": 0.05, "height": 1.0},
    {"type": "sphere", "radius": 1.0},
    {"type": "torus", "major": 1.0, "minor": 0.25},
    {"type": "tube", "inner": 0.4, "outer": 0.5, "height": 1.0},
])
def test_every_rule_integrates_volume_centroid_and_inertia_of_curved_solids_at_its_defaults(rule, solid):
    # exact values: the closed forms of smem_core.bench.references (mathematics), not the quadrature
    from smem_core.bench.references import exact_solid
    from smem_core.testing import make_stage

    exact = exact_solid(solid)
    model = make_stage("geometry", solid).load()
    q = make_stage("quadrature", {"type": rule}).build(model)
    assert q.report["moment_fit"] == "done"
    V = q.total_volume
    c = q.volumes @ q.points / V
    r = q.points - c
    inertia = np.einsum("k,ki,kj->ij", q.volumes, r, r)
    inertia = np.trace(inertia) * np.eye(3) - inertia
    assert abs(V / exact.volume - 1) < 1e-4
    assert np.linalg.norm(c - exact.centroid) < 1e-4 * exact.volume ** (1 / 3)
    assert np.linalg.norm(inertia - exact.inertia) < 1e-4 * np.linalg.norm(exact.inertia)


def test_moment_fitting_is_skipped_where_the_surface_does_not_bound_the_solid():
    from smem_core.geometry import Model
    from smem_plugins.geometry.generators import box, sphere
    from smem_plugins.quadrature.raycast_aligned import AlignedRaycastQuadrature

    # two overlapping spheres: the surface integrals would count the lens twice
    a, b = sphere(1.0), sphere(1.0, center=(1.0, 0.0, 0.0))
    q = AlignedRaycastQuadrature().build(Model(parts=a.parts + b.parts))
    assert q.report["moment_fit"] == "skipped" and "overlap" in q.report["reason"]
    # a box without its face x = 0, cast along y: every ray closes, but the surface bounds half the volume
    # (the flux of the centred xi_x through the missing face is absent)
    open_box = box()
    keep = [p for p in open_box.parts if p.bounding_box()[1, 0] > 1e-9]
    assert len(keep) == 5
    q = AlignedRaycastQuadrature(axis="y").build(Model(parts=keep))
    assert q.report["moment_fit"] == "skipped" and "does not bound" in q.report["reason"]
    assert q.total_volume == pytest.approx(1.0, rel=1e-9)


def test_moment_fitting_changes_the_volumes_little_and_leaves_an_unfitted_moment_closer():
    # the fit matches degree <= 2; the degree-4 moment int z^4 dV of the cylinder (pi r^2 h^5 / 80) is not fitted,
    # and the fitted rule must not make it worse than the raw one
    from smem_plugins.geometry.generators import cylinder
    from smem_plugins.quadrature.raycast_aligned import AlignedRaycastQuadrature

    r, h = 0.05, 1.0
    exact = np.pi * r ** 2 * h ** 5 / 80
    raw = AlignedRaycastQuadrature(moment_fit=False).build(cylinder(r, h))
    fit = AlignedRaycastQuadrature().build(cylinder(r, h))
    np.testing.assert_array_equal(raw.points, fit.points)
    assert fit.report["largest_change"] < 0.05
    err = lambda q: abs(q.volumes @ q.points[:, 2] ** 4 / exact - 1)  # noqa: E731
    assert err(fit) <= err(raw)


def test_cells_per_part_bounds_each_part_s_cells_without_multiplying_slivers():
    from smem_plugins.quadrature.raycast_aligned import cell_edges

    # two parts side by side, [0, 1] and [1, 3]: at least 4 cells in each, so widths 1/4 and 2/4
    e = cell_edges(0.0, 3.0, 2, np.array([0.0, 1.0, 3.0]), 1e-9, 1, np.array([[0.0, 1.0], [1.0, 3.0]]), 4)
    np.testing.assert_allclose(e, [0, .25, .5, .75, 1, 1.5, 2, 2.5, 3])
    # a big part [0, 4] and a small one [1, 1.5] inside it: the sliver [1, 1.5] is bounded by the small part's
    # 0.5 / 4, the rest by the big part's 4 / 4 = 1 (cells_per_piece 4 would put 4 cells in every piece)
    e = cell_edges(0.0, 4.0, 1, np.array([0.0, 1.0, 1.5, 4.0]), 1e-9, 1, np.array([[0.0, 4.0], [1.0, 1.5]]), 4)
    np.testing.assert_allclose(e, [0, 1, 1.125, 1.25, 1.375, 1.5, 1.5 + 2.5 / 3, 1.5 + 5 / 3, 4])  # 2.5 / 1: 3 cells
    # a flat part (zero extent) bounds nothing; without breaks the bound is off
    e = cell_edges(0.0, 1.0, 2, np.array([0.0, 1.0]), 1e-9, 1, np.array([[0.5, 0.5], [0.0, 1.0]]), 1)
    np.testing.assert_allclose(e, [0, 0.5, 1])
    np.testing.assert_allclose(cell_edges(0.0, 1.0, 2, None, 1e-9, 1, np.array([[0.0, 1.0]]), 8), [0, 0.5, 1])


def test_cells_per_part_gives_each_segment_of_a_refined_cylinder_four_cells_along_its_axis():
    from smem_core.refinement import refine_model
    from smem_core.testing import make_stage

    model, _ = refine_model(cylinder(radius=0.05, height=1.0), {"u": 8, "parts": ["lateral"]})
    coarse = make_stage("quadrature", {"type": "raycast_aligned"}).build(model)
    fine = make_stage("quadrature", {"type": "raycast_aligned", "cells_per_part": 4}).build(model)
    axis = "xyz".index(fine.report["axis"])
    along_z = [c for a, c in zip(((axis + 1) % 3, (axis + 2) % 3), fine.report["cells"]) if a == 2]
    assert along_z == [8 * 4]  # 8 segments of length 1/8, each at least 4 cells
    assert fine.report["points"] == 2 * coarse.report["points"]  # cells_per_piece 2 gave 2 per segment
    assert fine.total_volume == pytest.approx(np.pi * 0.05 ** 2, rel=1e-9)  # moment-fitted: exact


def test_a_thin_part_refines_only_the_blocks_it_lies_in():
    from smem_plugins.quadrature.raycast_aligned import block_counts

    # this axis: pieces [0, 1], [1, 1.5], [1.5, 4]; the other: [0, 0.5], [0.5, 2], [2, 4]. A big part spans
    # everything, a thin one [1, 1.5] x [0, 0.5]; 4 cells per part and axis, the grid alone gives 1 per piece
    pieces, other = np.array([0.0, 1.0, 1.5, 4.0]), np.array([0.0, 0.5, 2.0, 4.0])
    spans = np.array([[0.0, 4.0], [1.0, 1.5]])
    other_spans = np.array([[0.0, 4.0], [0.0, 0.5]])
    k = block_counts(pieces, np.ones(3, dtype=int), spans, other, other_spans, 4, 1e-9)
    # the big part: ceil(length / (4 / 4)) = 1, 1, 3 cells; the thin one: 0.5 / (0.5 / 4) = 4 cells in the
    # blocks it touches ([0, 0.5] and, at its edge, [0.5, 2]), not in [2, 4]
    np.testing.assert_array_equal(k, [[1, 1, 1], [4, 4, 1], [3, 3, 3]])
    # without the per-part bound the grid's counts stand
    np.testing.assert_array_equal(block_counts(pieces, np.ones(3, dtype=int), spans, other, other_spans, 0, 1e-9),
                                  np.ones((3, 3)))


def test_a_small_box_beside_a_big_one_refines_its_own_blocks_and_the_volume_stays_exact():
    from smem_core.testing import make_stage
    from smem_plugins.quadrature.raycast_aligned import cell_edges

    big = box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    small = box((0.5, 1.5, 0.0), (0.55, 1.55, 0.05))  # a 5 cm cube beside the big one
    model = Model(parts=big.parts + small.parts, source="test")
    q = make_stage("quadrature", {"type": "raycast_aligned", "cells_per_part": 4, "axis": "z",
                                  "moment_fit": "off"}).build(model)
    # boxes are cut exactly by the rays and tiled by the cells: exact without moment fitting
    assert q.total_volume == pytest.approx(1.0 + 0.05 ** 3, rel=1e-12)
    # the tensor grid would give every strip that crosses the small cube its 4 cells across the big one
    boxes = np.stack([p.bounding_box() for p in model.parts])
    lo, hi = boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)
    tol = 0.02 * float(np.linalg.norm(hi - lo))

    def edges(a):
        from smem_plugins.quadrature.raycast_aligned import part_breakpoints

        return cell_edges(lo[a], hi[a], 8, part_breakpoints(model, a, tol), tol, 2, boxes[:, :, a], 4)

    tensor_rays = (edges(0).size - 1) * (edges(1).size - 1) * 2 * 2
    assert q.report["cell_blocks"] > 1
    assert q.report["rays"] < tensor_rays
