"""Voxel quadrature: the cell centres of a regular grid that lie inside, each with the cell's volume.

A cross-check of the ray-cast rule that places its points differently: the
bounding box is split into ``nx x ny x nz`` cells; a column of cells along
the test axis is classified by one ray through its centres (winding or
parity, as :mod:`plugins.quadrature.raycast`), and a centre is inside when it
lies in one of that ray's inside intervals. First order in the cell size
(a cell is either in or out).
"""
from __future__ import annotations

import time

import numpy as np

from smem_core.errors import SmemError
from smem_core.params import Param, fill_defaults
from smem_core.stages.quadrature import QuadratureRule, VolumeQuadrature, empty_quadrature_error

from .moments import apply_moment_fit, moment_fit_param
from .raycast import RAY_INSIDE_PARAMS, caster_for, cast_intervals, choose_axis, ray_grid

GRID3_SCHEMA = {"type": "array", "items": {"type": "integer", "minimum": 1}, "minItems": 3, "maxItems": 3}


def centres_in_intervals(ray: np.ndarray, a: np.ndarray, b: np.ndarray, start: float, h: float,
                         n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres ``start + (k + 1/2) h`` (k in 0..n-1) that lie in intervals ``[a, b]``.

    ray, a, b: (m,) intervals, ends given as coordinates along the axis [length];
    start: first cell face; h: cell size [length]. Returns (ray index, k) per inside centre."""
    lo = np.clip(np.ceil((a - start) / h - 0.5), 0, n).astype(np.int64)
    hi = np.clip(np.floor((b - start) / h - 0.5), -1, n - 1).astype(np.int64)
    cnt = np.maximum(hi - lo + 1, 0)
    rr = np.repeat(ray, cnt)
    k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt) + np.repeat(lo, cnt)
    return rr, k


class VoxelQuadrature(QuadratureRule):
    """Voxel quadrature: centres of the inside cells of a regular grid over the bounding box."""

    type = "voxel"
    params = {
        "grid": Param("json", "cells [nx, ny, nz] of the grid over the bounding box",
                      default=[16, 16, 16], schema=GRID3_SCHEMA),
        "axis": Param("string", "axis of the rays that decide inside; auto: the longest box extent",
                      default="auto", choices=("auto", "x", "y", "z")),
        "moment_fit": moment_fit_param(),
        **RAY_INSIDE_PARAMS,
    }

    def estimate(self, model) -> list:
        """Rays (the cells across the ray axis) and at most nx ny nz quadrature points."""
        from smem_core.preflight import ray_estimates

        cfg = fill_defaults(self.params, self.config)
        n = [float(v) for v in cfg["grid"]]
        axis = choose_axis(np.asarray(model.bounding_box(), dtype=float), cfg["axis"])
        cells = float(np.prod(n))
        return ray_estimates(cells / n[axis], cells, "$.quadrature.grid", "lower quadrature.grid")

    def build(self, model, caster=None, **context) -> VolumeQuadrature:
        cfg = fill_defaults(self.params, self.config)
        t_start = time.perf_counter()
        caster, mesh = caster_for(model, caster, context)
        box = caster.box
        try:
            n = [int(v) for v in cfg["grid"]]
        except (TypeError, ValueError):
            n = []
        if len(n) != 3 or min(n) < 1:
            raise SmemError(f'quadrature "voxel": grid must be three integers >= 1, got {cfg["grid"]!r}')
        axis = choose_axis(box, cfg["axis"])
        grid = ray_grid(box, axis, (n[(axis + 1) % 3], n[(axis + 2) % 3]))
        iv, stats = cast_intervals(model, caster, mesh, grid, cfg["inside_rule"],
                                   int(cfg["refine"]))
        ext = box[1] - box[0]
        h = ext[axis] / n[axis]
        # ray parameter t is measured from grid.start; the cells start at box[0, axis]
        ray, k = centres_in_intervals(iv.ray, iv.a + grid.start, iv.b + grid.start, box[0, axis], h, n[axis])
        pts = grid.origins[ray].copy()
        pts[:, axis] = box[0, axis] + (k + 0.5) * h
        cell_volume = grid.cell_area * h
        vol = np.full(len(pts), cell_volume)
        if len(vol) == 0:
            raise empty_quadrature_error("voxel", f"{stats['rays']} rays, {stats['hits']} hits")
        vol, fit_info = apply_moment_fit(cfg["moment_fit"], pts, vol, model, stats)
        report = {"type": self.type, "axis": "xyz"[axis], "grid": n, "inside_rule": cfg["inside_rule"], **fit_info,
                  "refine": int(cfg["refine"]), "cell_volume": cell_volume, **stats,
                  "points": int(len(vol)), "total_volume": float(vol.sum()),
                  "time_s": time.perf_counter() - t_start}
        return VolumeQuadrature(points=pts, volumes=vol, report=report)
