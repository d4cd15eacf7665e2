"""Refinement of a model: parts split into exact sub-patches (the scene's ``geometry.refine``).

A part that can be split offers ``split(nu, nv) -> list[Part]`` (pieces of equal parameter
length, exact in geometry: knot insertion for NURBS) and ``iso_lengths() -> (lu, lv)`` (its longest
iso-curves per direction, model length). Parts without them (triangle meshes) stay whole.
"""
from __future__ import annotations

import math
from dataclasses import replace

from .errors import GeometryError
from .geometry import Model


def split_counts(part, u: int = 1, v: int = 1, length: float | None = None) -> tuple[int, int]:
    """Pieces per direction for one part: ``(u, v)``, or from ``length`` [model length] when given."""
    if length is None:
        return int(u), int(v)
    lu, lv = part.iso_lengths()
    return max(1, math.ceil(lu / length - 1e-9)), max(1, math.ceil(lv / length - 1e-9))


def refine_model(model: Model, spec: dict | None) -> tuple[Model, dict | None]:
    """``model`` with every selected part split as ``spec`` says; ``(model, report)``.

    spec: ``{"u": int, "v": int, "length": float | None, "parts": [names] | None}`` (the scene's
    ``geometry.refine``); None or all counts 1 leaves the model as it is (report None). Parts that
    cannot be split are kept whole; naming one in ``parts`` is an error. The report holds the parts
    and DOFs before and after.
    """
    if not spec:
        return model, None
    u, v = int(spec.get("u", 1)), int(spec.get("v", 1))
    length = spec.get("length")
    names = spec.get("parts")
    if length is None and u == 1 and v == 1:
        return model, None
    if names is not None:
        known = {p.name for p in model.parts}
        missing = [n for n in names if n not in known]
        if missing:
            raise GeometryError(f"geometry.refine.parts names {', '.join(repr(n) for n in missing)}, which the "
                                f"model does not have; its parts are {', '.join(sorted(repr(n) for n in known))}")
    parts = []
    for p in model.parts:
        if names is not None and p.name not in names:
            parts.append(p)
            continue
        if not hasattr(p, "split"):
            if names is not None:
                raise GeometryError("geometry.refine: this part cannot be split (only NURBS surfaces are refined "
                                    f"by knot insertion; it is a {type(p).__name__})", part=p.name)
            parts.append(p)
            continue
        parts.extend(p.split(*split_counts(p, u, v, None if length is None else float(length))))
    out = replace(model, parts=parts, warnings=list(model.warnings))
    return out, {"before": {"parts": len(model.parts), "dofs": model.n_dofs},
                 "after": {"parts": len(out.parts), "dofs": out.n_dofs}}
