"""Sweeps of scene parameters, shared by the benchmark suites and the stability stress suite.

A sweep is a tree whose leaves map dotted scene paths to lists of values:

- ``{"cartesian": {path: [v, ...], ...}}``: every combination, the last path varying fastest;
- ``{"zip": {path: [v, ...], ...}}``: the i-th values together (lists of equal length);
- ``{"product": [sweep, ...]}``: every combination of the sub-sweeps' points;
- ``{"chain": [sweep, ...]}``: the sub-sweeps' points one after the other.

Expanding it gives a list of points ``{path: value}``. The sub-sweeps of a ``product``
must set different paths: two that set the same one are refused with a :class:`SweepError`
naming both (by their JSON paths, e.g. ``$.sweep.product[0].cartesian``) and the path, since
one value would silently replace the other. Alternatives for one path belong in a ``chain``.
A path and a path below it (``integrator`` and ``integrator.dt``) do not clash: applying a
point sets a path after the paths above it, so the whole object is set, then the field inside it.

A path is keys joined by dots (``materials.0.youngs_modulus``); an integer key indexes a
list, any other key an object, and missing objects are created on the way.
"""
from __future__ import annotations

import copy
import itertools
import json
from typing import Any

from ..errors import SmemError

KINDS = ("cartesian", "zip", "product", "chain")


class SweepError(SmemError):
    """A sweep that cannot be expanded, or a path that cannot be set (names the JSON path or the sweep path)."""


# ---------------------------------------------------------------------- expanding
def expand(sweep: dict | None, where: str = "$.sweep") -> list[dict]:
    """The points ``{path: value}`` of a sweep tree, in order; ``None``: one empty point.

    ``where``: the JSON path of ``sweep`` in its file, for the error messages.
    """
    if sweep is None:
        return [{}]
    return [point for point, _ in _expand(sweep, where)]


def _expand(sweep: Any, where: str) -> list[tuple[dict, dict]]:
    """``[(point, origin)]``: each point with the JSON path of the leaf that set each of its paths."""
    if not isinstance(sweep, dict) or len(sweep) != 1 or next(iter(sweep)) not in KINDS:
        raise SweepError(f"{where}: a sweep is an object with one key, {', '.join(KINDS)}; got {sweep!r}")
    (kind, body), = sweep.items()
    here = f"{where}.{kind}"
    if kind in ("cartesian", "zip"):
        if not isinstance(body, dict) or not body:
            raise SweepError(f"{here}: an object of dotted paths to lists of values; got {body!r}")
        for path, values in body.items():
            if not isinstance(values, list) or not values:
                raise SweepError(f"{here}.{path}: a non-empty list of values; got {values!r}")
        paths = list(body)
        if kind == "cartesian":
            combos = itertools.product(*(body[p] for p in paths))
        else:
            lengths = {p: len(body[p]) for p in paths}
            if len(set(lengths.values())) != 1:
                raise SweepError(f"{here}: the value lists must have equal lengths, got {lengths}")
            combos = zip(*(body[p] for p in paths))
        origin = dict.fromkeys(paths, here)
        return [(dict(zip(paths, combo)), origin) for combo in combos]
    if not isinstance(body, list) or not body:
        raise SweepError(f"{here}: a non-empty list of sweeps; got {body!r}")
    subs = [_expand(sub, f"{here}[{i}]") for i, sub in enumerate(body)]
    if kind == "chain":
        return [entry for sub in subs for entry in sub]
    out: list[tuple[dict, dict]] = [({}, {})]
    for sub in subs:
        out = [_combine(a, b) for a in out for b in sub]
    return out


def _combine(a: tuple[dict, dict], b: tuple[dict, dict]) -> tuple[dict, dict]:
    """One point of a product from a point of the sub-sweeps so far and one of the next sub-sweep."""
    (pa, oa), (pb, ob) = a, b
    for path in pb:
        if path in pa:
            raise SweepError(f"{oa[path]} and {ob[path]} both set {path!r}: the sub-sweeps of a product must set "
                             "different paths (give the alternatives of one path in a chain)")
    return {**pa, **pb}, {**oa, **ob}


# ---------------------------------------------------------------------- paths
def set_path(data: dict, dotted: str, value: Any) -> None:
    """Set ``data[a][b][...] = value`` (a deep copy) for ``dotted = "a.b..."``; integer keys index lists
    (negative ones from the end); missing objects are created."""
    keys = dotted.split(".") if isinstance(dotted, str) else [""]
    if "" in keys:
        raise SweepError(f"sweep path {dotted!r}: a path is keys joined by '.', none of them empty "
                         "(e.g. 'materials.0.youngs_modulus')")
    cur: Any = data
    for i, key in enumerate(keys):
        last = i == len(keys) - 1
        if isinstance(cur, list):
            try:
                idx = int(key)
            except ValueError:
                raise SweepError(f"sweep path {dotted!r}: {key!r} indexes a list; use an integer") from None
            if not -len(cur) <= idx < len(cur):
                raise SweepError(f"sweep path {dotted!r}: index {idx} is out of range "
                                 f"(the list {'.'.join(keys[:i])!r} has {len(cur)} entries)")
            if last:
                cur[idx] = copy.deepcopy(value)
            else:
                cur = cur[idx]
        elif isinstance(cur, dict):
            if last:
                cur[key] = copy.deepcopy(value)
            else:
                cur = cur.setdefault(key, {})
        else:
            raise SweepError(f"sweep path {dotted!r}: {'.'.join(keys[:i])!r} is {type(cur).__name__} "
                             f"{cur!r}, not an object or a list")


def get_path(data: Any, dotted: str, default: Any = None) -> Any:
    """``data[a][b]...`` for ``"a.b..."`` (integer keys index lists), or ``default``."""
    cur = data
    for key in (k for k in dotted.split(".") if k):
        if isinstance(cur, list):
            try:
                cur = cur[int(key)]
            except (ValueError, IndexError):
                return default
        elif isinstance(cur, dict) and key in cur:
            cur = cur[key]
        else:
            return default
    return cur


def apply_point(scene: dict, point: dict) -> dict:
    """A copy of ``scene`` with every ``path: value`` of the point set: each path after the paths above
    it (``integrator`` before ``integrator.dt``, wherever the point lists them), otherwise in the
    point's order."""
    out = copy.deepcopy(scene)
    for path in _setting_order(point):
        set_path(out, path, point[path])
    return out


def _setting_order(point: dict) -> list[str]:
    """The point's paths, each moved to just after the shallowest path above it that the point sets."""
    index = {path: i for i, path in enumerate(point)}

    def key(path: str) -> tuple[int, int]:
        keys = path.split(".")
        for n in range(1, len(keys)):
            if ".".join(keys[:n]) in index:
                return index[".".join(keys[:n])], len(keys)
        return index[path], len(keys)

    return sorted(point, key=key)


def matches(point: dict, where: dict | None) -> bool:
    """Whether a sweep point sets every ``path: value`` of ``where`` (values compared as JSON)."""
    if not where:
        return False
    return all(json.dumps(point.get(k), sort_keys=True) == json.dumps(v, sort_keys=True) for k, v in where.items())


# ---------------------------------------------------------------------- labels
#: the names of paths whose last key is long
_ALIASES = {"youngs_modulus": "E", "poisson_ratio": "nu"}


def path_name(path: str) -> str:
    """The short name of a path in labels and tables: its last key (``youngs_modulus`` as ``E``,
    ``poisson_ratio`` as ``nu``), or for a ``type`` the object's (``kinematics.weights.type``:
    ``weights``; ``materials.0.type``: ``material``)."""
    keys = path.split(".")
    if len(keys) >= 2 and keys[-1] == "type":
        if keys[-2].isdigit() and len(keys) >= 3:  # an entry of a list: the list's name, singular
            return keys[-3][:-1] if keys[-3].endswith("s") else keys[-3]
        return keys[-2]
    return _ALIASES.get(keys[-1], keys[-1])


def format_value(value: Any, compact: bool = False) -> str:
    """A value in a label.

    Default (the benchmark suites' labels): floats ``%g``, lists joined by ``x`` (``16x16``),
    stage objects ``type(key=value,...)``. ``compact`` (the stress tables): floats to 4 digits
    with short exponents (``1e-4``, ``1e5``), lists ``[a,b]``, objects by their type alone.
    """
    if isinstance(value, float):
        if not compact:
            return f"{value:g}"
        if value != 0 and (abs(value) < 1e-2 or abs(value) >= 1e4):
            return f"{value:.0e}".replace("e-0", "e-").replace("e+0", "e").replace("e+", "e")
        return f"{value:.4g}"
    if isinstance(value, dict):
        if compact:
            return str(value.get("type", json.dumps(value, sort_keys=True)))
        params = ",".join(f"{k}={format_value(v)}" for k, v in value.items() if k != "type")
        if "type" in value:
            return str(value["type"]) + (f"({params})" if params else "")
        return params
    if isinstance(value, list):
        if compact:
            return "[" + ",".join(format_value(v, True) for v in value) + "]"
        return "x".join(format_value(v) for v in value)
    return str(value)


def point_text(point: dict, compact: bool = False) -> str:
    """``"grid=16x16 rule=midpoint"``: every ``name=value`` of a point (empty for none)."""
    return " ".join(f"{path_name(path)}={format_value(value, compact)}" for path, value in point.items())


def label(point: dict) -> str:
    """The label of a benchmark configuration: :func:`point_text`, or ``"base"`` for the empty point."""
    return point_text(point) or "base"
