"""Benchmark suites: a base scene, a reference, measures and a sweep of scene parameters.

A suite is a JSON file (``benchmarks/suites/*.json``)::

    {
      "name": "volume_integration",
      "description": "...",
      "scene": {... a scene ...}  or  "scene": "../../scenes/cantilever.json",
      "set": {"integrator": {"type": "quasi_static"}, "steps": 1},
      "measures": ["volume", "centroid", "inertia"],
      "error": "volume",
      "time": "seconds.quadrature",
      "reference": {"type": "exact_solid"},
      "sweep": {"product": [{"cartesian": {"geometry": [{"type": "sphere"}, {"type": "torus"}]}},
                            {"zip": {"quadrature.grid": [[8, 8], [16, 16]],
                                     "quadrature.points_per_interval": [2, 4]}}]},
      "baseline": {"quadrature.rule": "midpoint"},
      "repeats": 3, "warmup": 1, "steps": 0,
      "peers": [{"type": "fem", "element": "P2", "divisions": [[20, 2, 2], [40, 4, 4]]}],
      "plots": [{"x": "seconds.total", "y": "error", "series": "quadrature.rule"}]
    }

The sweep is a tree of ``cartesian``, ``zip``, ``product`` and ``chain`` nodes
(:mod:`smem_core.bench.sweep`; the sub-sweeps of a product must set different paths).
``set`` changes the base scene (dotted paths, as in a sweep point) before the
sweep applies. A dotted path addresses the scene (``"quadrature.grid"``,
``"kinematics.weights.cutoff"``, ``"materials.0.youngs_modulus"``,
``"integrator.dt"``); a path that ends on a stage slot may take a whole stage
object (``"kinematics.weights": {"type": "raycast_qp"}``). A point is a dict
``{path: value}``; applying it to the scene sets each path (shallower paths
first), creating missing objects on the way.
"""
from __future__ import annotations

import copy
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema

from ..errors import SmemError
from .sweep import SweepError, apply_point, expand

_SWEEP_SCHEMA: dict = {
    "$defs": {
        "values": {"type": "object", "minProperties": 1, "additionalProperties": {"type": "array", "minItems": 1}},
        "sweep": {
            "oneOf": [
                {"type": "object", "additionalProperties": False, "required": ["cartesian"],
                 "properties": {"cartesian": {"$ref": "#/$defs/values"}}},
                {"type": "object", "additionalProperties": False, "required": ["zip"],
                 "properties": {"zip": {"$ref": "#/$defs/values"}}},
                {"type": "object", "additionalProperties": False, "required": ["product"],
                 "properties": {"product": {"type": "array", "minItems": 1, "items": {"$ref": "#/$defs/sweep"}}}},
                {"type": "object", "additionalProperties": False, "required": ["chain"],
                 "properties": {"chain": {"type": "array", "minItems": 1, "items": {"$ref": "#/$defs/sweep"}}}},
            ]
        },
    }
}

_PLOT_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "name": {"type": "string"},
        "x": {"type": "string"},
        "y": {"oneOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}, "minItems": 1}]},
        "series": {"oneOf": [{"type": ["string", "null"]}, {"type": "array", "items": {"type": "string"}}]},
        "pareto": {"type": "boolean"},
        "logx": {"type": "boolean"},
        "logy": {"type": "boolean"},
        "peers": {"type": "boolean"},
        "title": {"type": "string"},
        "facet": {"type": "string"},
        "lines": {"type": "boolean"},
        "xlabel": {"type": "string"},
        "ylabel": {"type": "string"},
        "where": {"type": "object", "additionalProperties": {"type": "array"}},
        # side-by-side panels sharing the y axis, each its own x (and the plot's other keys where it sets none)
        "panels": {"type": "array", "minItems": 1, "items": {
            "type": "object", "additionalProperties": False, "required": ["x"],
            "properties": {"x": {"type": "string"}, "xlabel": {"type": "string"}, "pareto": {"type": "boolean"},
                           "logx": {"type": "boolean"}, "title": {"type": "string"}}}},
    },
    "required": ["y"],
    "anyOf": [{"required": ["x"]}, {"required": ["panels"]}],
}

_PEER_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "required": ["type", "element"],
    "properties": {
        "type": {"const": "fem"},
        "problem": {"enum": ["cantilever", "twist", "cylinder", "torus_arc", "squeezed_sphere"]},
        "element": {"enum": ["P1", "P2"]},
        "divisions": {"type": "array", "minItems": 1,
                      "items": {"type": "array", "items": {"type": "integer", "minimum": 1}, "minItems": 3,
                                "maxItems": 3}},
        "sizes": {"type": "array", "minItems": 1, "items": {"type": "number", "exclusiveMinimum": 0}},
        "repeats": {"type": "integer", "minimum": 1},
        "modal": {"type": "boolean"},
        "extrapolate": {"type": "boolean"},
    },
    # the box-beam problems take structured divisions, the curved solids (cylinder or tube, torus arc, squeezed
    # truncated sphere) element sizes (P2 only)
    "if": {"properties": {"problem": {"enum": ["cylinder", "torus_arc", "squeezed_sphere"]}}, "required": ["problem"]},
    "then": {"required": ["sizes"], "properties": {"element": {"const": "P2"}}},
    "else": {"required": ["divisions"]},
}

SUITE_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "smem benchmark suite",
    "type": "object",
    "additionalProperties": False,
    "required": ["name", "measures"],
    "properties": {
        "name": {"type": "string", "minLength": 1},
        "description": {"type": "string"},
        "scene": {"type": ["object", "string"]},
        "set": {"type": "object"},
        "measures": {"type": "array", "items": {"type": "string"}},
        "error": {"type": ["string", "null"]},
        "time": {"type": "string"},
        "reference": {"type": "object", "required": ["type"]},
        "sweep": {"$ref": "#/$defs/sweep"},
        "baseline": {"type": ["object", "null"]},
        "repeats": {"type": "integer", "minimum": 1},
        "warmup": {"type": "integer", "minimum": 0},
        "steps": {"type": "integer", "minimum": 0},
        "step_repeats": {"type": "integer", "minimum": 1},
        "threads": {"type": "integer", "minimum": 1},
        "blas_threads": {"type": ["integer", "null"], "minimum": 1},
        "peers": {"type": "array", "items": _PEER_SCHEMA},
        "plots": {"type": "array", "items": _PLOT_SCHEMA},
        "pareto_group": {"type": ["string", "null"]},
        "table": {"type": "array", "items": {"type": "array", "items": {"type": "string"}, "minItems": 2,
                                             "maxItems": 2}},
        "requires": {"type": "array", "items": {"type": "string"}},
        "notes": {"type": "array", "items": {"type": "string"}},
    },
    "$defs": _SWEEP_SCHEMA["$defs"],
}


@dataclass
class Suite:
    """A loaded suite: the raw ``data`` (defaults filled), its file and the base scene dict.

    scene_dir: the folder that relative paths inside the scene resolve against
    (the scene file's folder, or the suite's for an inline scene).
    """

    data: dict
    source: str
    scene: dict
    scene_dir: Path
    points: list[dict] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.data["name"]

    def get(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)


DEFAULTS = {"description": "", "set": {}, "error": None, "time": "seconds.total", "reference": {"type": "none"},
            "sweep": None, "baseline": None,
            "repeats": 1, "warmup": 1, "steps": 0, "step_repeats": 1, "threads": 2, "blas_threads": None, "peers": [],
            "plots": [], "table": [], "pareto_group": None, "requires": [], "notes": []}


def load_suite(source: str | Path | dict) -> Suite:
    """Read and validate a suite (a file path or a dict); expand its sweep."""
    if isinstance(source, (str, Path)):
        path = Path(source)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SmemError(f"{path}: suite file not found") from None
        except json.JSONDecodeError as exc:
            raise SmemError(f"{path}: malformed JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
        name, base = str(path), path.resolve().parent
    else:
        data, name, base = copy.deepcopy(source), "<dict>", Path.cwd()
    if is_stress_suite(data):
        raise SmemError(f"{name}: a stress suite (groups of runs classified by outcome), not a benchmark suite; "
                        "run it with: python -m smem_core.bench.stress " + name)
    validator = jsonschema.Draft202012Validator(SUITE_SCHEMA)
    errors = sorted(validator.iter_errors(data), key=lambda e: list(map(str, e.absolute_path)))
    if errors:
        lines = [f"{name}: $.{'.'.join(str(x) for x in e.absolute_path)}: {e.message}" for e in errors]
        raise SmemError("\n".join(lines))
    _check_name(data["name"], name)
    filled = {**copy.deepcopy(DEFAULTS), **data}
    scene = filled.get("scene")
    scene_dir = base
    if isinstance(scene, str):
        spath = (base / scene).resolve()
        try:
            scene = json.loads(spath.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SmemError(f"{name}: $.scene: scene file not found: {spath}") from None
        scene_dir = spath.parent
    if scene is None:
        scene = {}
    try:
        scene = apply_point(scene, filled["set"])
    except SweepError as exc:
        raise SweepError(f"{name}: $.set: {exc}") from None
    suite = Suite(data=filled, source=name, scene=scene, scene_dir=scene_dir)
    try:
        suite.points = expand(filled["sweep"])
    except SweepError as exc:
        raise SweepError(f"{name}: {exc}") from None
    return suite


#: a suite name is one folder name under --out: letters, digits, _ - . and spaces, no separator, not . or ..
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_. -]{0,119}")


def _check_name(value: str, source: str) -> None:
    """Refuse a suite ``name`` that would put its results anywhere but one folder under --out."""
    if not _NAME.fullmatch(value) or value.endswith((".", " ")):
        raise SmemError(f"{source}: $.name: {value!r} cannot name a results folder: the name of a suite is one "
                        "folder name under --out (letters, digits, '_', '-', '.' and spaces, at most 120, not "
                        "starting with '.' or '-'); no '/', '\\', '..' or absolute path")


def is_stress_suite(data) -> bool:
    """Whether a suite file's data is a stress suite (:mod:`smem_core.bench.stress`: ``bases`` and ``groups``)."""
    return isinstance(data, dict) and "groups" in data and "measures" not in data


def swept_paths(suite: "Suite") -> list[str]:
    """Every path some sweep point of the suite sets, in first-seen order."""
    out: list[str] = []
    for point in suite.points:
        for path in point:
            if path not in out:
                out.append(path)
    return out
