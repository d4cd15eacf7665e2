"""Rays through the seam where two patches of one closed surface meet.

Such a ray crosses both patches at the same point with the same sign. The winding rule must count that as
one crossing (else it sees two overlapping solids and the moment fit is skipped); two closed solids that
share a face keep both crossings. Expected values are the exact solids (the torus arc by Pappus-Guldin).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from smem_plugins.quadrature.raycast import inside_intervals


def _one_ray(t, sign, part, rule="winding"):
    t, sign, part = np.asarray(t, float), np.asarray(sign), np.asarray(part)
    return inside_intervals(np.zeros(len(t), np.int64), t, sign, np.array([0, len(t)]), rule, part=part,
                            merge_tol=1e-9)


@pytest.mark.parametrize("rule", ["winding", "parity"])
def test_a_ray_through_a_seam_crosses_once_at_each_end(rule):
    # patches 0 and 1 meet on the ray: it enters both at t = 1 and leaves both at t = 2 (within 1e-12)
    iv = _one_ray([1.0, 1.0 + 1e-12, 2.0, 2.0], [-1, -1, 1, 1], [0, 1, 1, 0], rule)
    np.testing.assert_allclose(np.c_[iv.a, iv.b], [[1.0, 2.0]])
    assert iv.merged_rays == 1 and iv.overlap_rays == 0 and iv.unmatched_rays == 0
    # entering through the seam, leaving through the middle of patch 1: merged, the ray closes
    iv = _one_ray([1.0, 1.0, 2.0], [-1, -1, 1], [0, 1, 1], rule)
    np.testing.assert_allclose(np.c_[iv.a, iv.b], [[1.0, 2.0]])
    assert iv.merged_rays == 1 and iv.unmatched_rays == 0


def test_closed_solids_sharing_a_face_keep_both_crossings():
    # solid A (parts 0) on [0, 1], solid B (part 1) on [0, 2] along the ray, both entered at t = 0: merging would
    # leave once too often; the union is [0, 2] and the overlap [0, 1] is reported
    iv = _one_ray([0.0, 0.0, 1.0, 2.0], [-1, -1, 1, 1], [0, 1, 0, 1])
    np.testing.assert_allclose(np.c_[iv.a, iv.b], [[0.0, 2.0]])
    assert iv.merged_rays == 0 and iv.overlap_rays == 1 and iv.unmatched_rays == 0
    # crossings of one part, or of opposite signs, never merge (a solid touching another: [0, 1] and [1, 2])
    iv = _one_ray([0.0, 1.0, 1.0, 2.0], [-1, 1, -1, 1], [0, 0, 1, 1])
    assert iv.merged_rays == 0 and iv.overlap_rays == 0
    np.testing.assert_allclose(np.c_[iv.a, iv.b], [[0.0, 1.0], [1.0, 2.0]])


def _arc_scene(segments, quadrature):
    data = json.loads(open("scenes/torus_arc_cantilever.json").read())
    data["geometry"]["refine"]["u"] = segments
    data["quadrature"] = quadrature
    data["output"] = []
    return data


@pytest.mark.parametrize("segments", [8, 16])
@pytest.mark.parametrize("level", [{}, {"transverse_points": 3, "points_per_interval": 6}])
def test_the_segmented_torus_arc_is_exact_with_the_default_inside_rule(segments, level):
    # raycast_aligned casts along z, across the tube, and its cells are cut at the segments' boxes, so rays run
    # through the seams (the meridian planes between segments): 12 at N = 8 (level A). Before seams were merged
    # the winding rule skipped the moment fit there: volume +0.31 % (N = 8) and -0.26 % (N = 16), level A
    from smem_core.bench.harness import build_level
    from smem_core.bench.references import torus_arc as exact

    art, _ = build_level(_arc_scene(segments, {"type": "raycast_aligned", **level}), Path("scenes"), "quadrature")
    q = art["quadrature"]
    assert q.report["inside_rule"] == "winding"
    assert q.report["merged_rays"] > 0 and q.report["overlap_rays"] == 0
    assert q.report["moment_fit"] == "done"
    assert q.total_volume == pytest.approx(math.pi * 0.05 ** 2 * 1.0 * math.pi / 2, rel=1e-9)
    err = exact(1.0, 0.05, 90.0).errors(q.total_volume, q.centroid(), q.inertia())
    assert max(err.values()) < 1e-9
