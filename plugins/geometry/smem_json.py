"""The smem JSON model format (``docs/model-format.md``): read and write.

A model file is one JSON object::

    {"format": "smem-model", "version": 1, "parts": [part, ...]}

with NURBS parts ``{"family": "nurbs", "name", "degrees": [p, q], "knots":
[[...], [...]], "control_points": nu x nv x 3, "weights": nu x nv (optional),
"loops": [[[u, v], ...], ...] (optional trimming loops, outer first)}``
and triangle-mesh parts ``{"family": "mesh", "name", "vertices": nv x 3,
"triangles": nt x 3}``, and an optional ``"length_unit"`` (``"mm"``, ``"m"``, ...).
Numbers are written with ``repr`` precision, so a written model reads back
bit for bit.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from smem_core.errors import GeometryError
from smem_core.geometry import LENGTH_UNITS, Model, Part
from smem_core.stages import ModelFileSource

from .mesh import TriangleMeshPart
from .model_io import PATH, atomic_write, check_model, part_error, require_file
from .nurbs.surface import NurbsSurface
from .nurbs.trimmed import TrimmedNurbsSurface, warn_trims

FORMAT = "smem-model"
VERSION = 1

#: per family: (required keys, optional keys)
_KEYS = {
    "nurbs": (("family", "degrees", "knots", "control_points"), ("name", "weights", "loops")),
    "mesh": (("family", "vertices", "triangles"), ("name",)),
}


class _Bad(Exception):
    """A problem with one key of one part (turned into a GeometryError by the caller)."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key


def _numbers(value, key: str, shape: str, ndim: int, dtype=float) -> np.ndarray:
    """``value`` as an ndim-dimensional rectangular array of numbers, or _Bad naming ``key``."""

    def scalar_ok(x) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    try:
        arr = np.array(value, dtype=object)
    except ValueError:
        arr = None
    if arr is None or arr.ndim != ndim or arr.size == 0 or not all(scalar_ok(x) for x in arr.reshape(-1)):
        raise _Bad(key, f"must be a {shape} nested list of numbers")
    return arr.astype(dtype)


def _nurbs_from_dict(d: dict) -> NurbsSurface:
    deg = d["degrees"]
    integers = isinstance(deg, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in deg)
    if not (integers and len(deg) == 2):
        raise _Bad("degrees", f"must be a list of two integers [p, q], got {json.dumps(deg)}")
    knots = d["knots"]
    if not (isinstance(knots, list) and len(knots) == 2):
        raise _Bad("knots", "must be a list of two knot vectors [[u...], [v...]]")
    ku = _numbers(knots[0], "knots", "[[u...], [v...]]", 1)
    kv = _numbers(knots[1], "knots", "[[u...], [v...]]", 1)
    cp = _numbers(d["control_points"], "control_points", "nu x nv x 3", 3)
    if cp.shape[2] != 3:
        raise _Bad("control_points", f"must be nu x nv x 3 (3 coordinates per point), got shape {list(cp.shape)}")
    w = None
    if "weights" in d:
        w = _numbers(d["weights"], "weights", "nu x nv", 2)
        if w.shape != cp.shape[:2]:
            raise _Bad("weights", f"must be nu x nv = {cp.shape[0]} x {cp.shape[1]}, got shape {list(w.shape)}")
    if "loops" in d:
        loops = d["loops"]
        if not (isinstance(loops, list) and loops):
            raise _Bad("loops", "must be a non-empty list of loops (outer first), each a list of [u, v] points")
        arrs = []
        for k, L in enumerate(loops):
            a = _numbers(L, "loops", "n x 2", 2)
            if a.shape[1] != 2:
                raise _Bad("loops", f"loop {k} must be n x 2 ([u, v] points), got shape {list(a.shape)}")
            arrs.append(a)
        return TrimmedNurbsSurface(tuple(deg), (ku, kv), cp, w, name=d.get("name", ""), loops=arrs)
    return NurbsSurface(tuple(deg), (ku, kv), cp, w, name=d.get("name", ""))


def _mesh_from_dict(d: dict) -> TriangleMeshPart:
    v = _numbers(d["vertices"], "vertices", "nv x 3", 2)
    if v.shape[1] != 3:
        raise _Bad("vertices", f"must be nv x 3, got shape {list(v.shape)}")
    t = _numbers(d["triangles"], "triangles", "nt x 3", 2, dtype=object)
    if not all(isinstance(x, int) for x in t.reshape(-1)):
        raise _Bad("triangles", "must hold integer vertex indices")
    if t.shape[1] != 3:
        raise _Bad("triangles", f"must be nt x 3, got shape {list(t.shape)}")
    return TriangleMeshPart(v, t.astype(np.int64), name=d.get("name", ""))


def part_from_dict(d: dict) -> Part:
    """One part from its JSON object; raises GeometryError (without file) on bad content."""
    if not isinstance(d, dict):
        raise _Bad("", f"a part must be a JSON object, got {type(d).__name__}")
    family = d.get("family")
    if family not in _KEYS:
        raise _Bad("family", f"must be one of {', '.join(repr(f) for f in _KEYS)}, got {json.dumps(family)}")
    required, optional = _KEYS[family]
    for key in required:
        if key not in d:
            raise _Bad(key, f"missing; a {family} part needs keys {', '.join(required)}")
    unknown = sorted(set(d) - set(required) - set(optional))
    if unknown:
        raise _Bad(unknown[0], f"unknown key for a {family} part; valid keys: {', '.join(required + optional)}")
    if "name" in d and not isinstance(d["name"], str):
        raise _Bad("name", "must be a string")
    return _nurbs_from_dict(d) if family == "nurbs" else _mesh_from_dict(d)


def part_to_dict(part: Part) -> dict:
    """The JSON object of one part (NURBS or triangle mesh)."""
    if isinstance(part, NurbsSurface):
        out = {
            "family": "nurbs",
            "name": part.name,
            "degrees": [int(p) for p in part.degrees],
            "knots": [np.asarray(k, dtype=float).tolist() for k in part.knots],
            "control_points": np.asarray(part.grid, dtype=float).tolist(),
        }
        w = np.asarray(part.weights, dtype=float)
        if not np.all(w == 1.0):
            out["weights"] = w.tolist()
        if isinstance(part, TrimmedNurbsSurface):
            out["loops"] = [np.asarray(L, dtype=float).tolist() for L in part.loops]
        return out
    if isinstance(part, TriangleMeshPart):
        return {
            "family": "mesh",
            "name": part.name,
            "vertices": np.asarray(part.vertices, dtype=float).tolist(),
            "triangles": np.asarray(part.triangles, dtype=np.int64).tolist(),
        }
    raise TypeError(f"no JSON form for a part of family {part.family!r} ({type(part).__name__})")


def model_from_dict(data, source: str) -> Model:
    """A model from the parsed JSON document; errors name ``source``, the part and the key."""
    if not isinstance(data, dict):
        raise GeometryError(f"the top level must be a JSON object {{\"format\": {FORMAT!r}, ...}}", source=source)
    if data.get("format") != FORMAT:
        raise GeometryError(f"\"format\" must be {FORMAT!r}, got {json.dumps(data.get('format'))}", source=source)
    if data.get("version") != VERSION:
        raise GeometryError(
            f"\"version\" {json.dumps(data.get('version'))} is not supported; this reader reads version {VERSION}",
            source=source,
        )
    unknown = sorted(set(data) - {"format", "version", "parts", "description", "length_unit"})
    if unknown:
        raise GeometryError(
            f"unknown top-level key {unknown[0]!r}; valid keys: format, version, parts, description, length_unit",
            source=source,
        )
    unit = data.get("length_unit")
    if unit is not None and unit not in LENGTH_UNITS:
        raise GeometryError(f"\"length_unit\" must be one of {', '.join(LENGTH_UNITS)} or null, got "
                            f"{json.dumps(unit)}", source=source)
    if not isinstance(data.get("description", ""), str):
        raise GeometryError("\"description\" must be a string", source=source)
    parts_in = data.get("parts")
    if not isinstance(parts_in, list):
        raise GeometryError("\"parts\" must be a list of part objects", source=source)
    parts: list[Part] = []
    for i, d in enumerate(parts_in):
        try:
            parts.append(part_from_dict(d))
        except _Bad as e:
            where = f"key {e.key!r}: " if e.key else ""
            raise GeometryError(f"{where}{e}", source=source, part=i) from None
        except GeometryError as e:
            raise part_error(e, source, i) from None
    warnings: list[str] = []
    warn_trims(parts, warnings)
    return Model(parts=parts, source=source, length_unit=unit, warnings=warnings)


def read_json(path: str | os.PathLike) -> Model:
    """Read an smem JSON model file; the model passes :func:`check_model`."""
    p = require_file(path)
    src = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise GeometryError(f"not a UTF-8 text file (byte {e.start})", source=src) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise GeometryError(f"not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}", source=src) from None
    model = model_from_dict(data, src)
    check_model(model, src)
    return model


def write_json(model: Model, path: str | os.PathLike) -> None:
    """Write ``model`` as an smem JSON model file (atomically: nothing is written on failure)."""
    target = str(path)
    check_model(model, target)
    parts = []
    for i, part in enumerate(model.parts):
        try:
            parts.append(part_to_dict(part))
        except TypeError as e:
            raise GeometryError(
                f"{e}; the smem JSON format holds nurbs and mesh parts", source=target, part=i
            ) from None
    # one line per part: readable headers without one line per number
    body = ",\n".join(json.dumps(d, allow_nan=False) for d in parts)
    unit = f', "length_unit": {json.dumps(model.length_unit)}' if model.length_unit is not None else ""
    text = f'{{"format": {json.dumps(FORMAT)}, "version": {VERSION}{unit}, "parts": [\n{body}\n]}}'

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text + "\n")

    atomic_write(Path(path), write)


class SmemJsonSource(ModelFileSource):
    """An smem JSON model file (NURBS and triangle-mesh parts, docs/model-format.md)."""

    type = "smem_json"
    params = PATH
    suffixes = (".json",)
    write_suffixes = (".json",)

    def read(self, path: Path) -> Model:
        return read_json(path)

    @classmethod
    def write_file(cls, model: Model, path) -> None:
        write_json(model, path)
