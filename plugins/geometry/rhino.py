"""Rhino .3dm files through rhino3dm: NURBS surfaces and Brep faces in, NURBS surfaces out.

Two Rhino conventions differ from the textbook form used by
:class:`NurbsSurface`:

- control points are homogeneous and *weighted*: ``Point4d(w x, w y, w z, w)``
  (checked: a rational patch evaluates ``PointAt`` from ``X / W``);
- knot vectors omit the first and the last ("superfluous") knot, so a Rhino
  vector has ``n + degree - 1`` knots; a clamped full vector is the Rhino
  vector with its first and last knot repeated once more.

Periodic (unclamped) surfaces are converted to clamped ones by knot
insertion at the ends of their domain (the same surface on the same domain).
The model's length unit is the file's ``Settings.ModelUnitSystem``, and a
written file's unit system is the model's length unit.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_core.stages import ModelFileSource

from .model_io import PATH, atomic_write, check_model, clamp_knots, is_clamped, part_error, require_file
from .nurbs.surface import NurbsSurface


#: rhino3dm UnitSystem member name by smem length unit
RHINO_UNITS = {"m": "Meters", "dm": "Decimeters", "cm": "Centimeters", "mm": "Millimeters", "um": "Microns",
               "nm": "Nanometers", "km": "Kilometers", "in": "Inches", "ft": "Feet", "yd": "Yards", "mi": "Miles",
               "mil": "Mils", "uin": "Microinches"}


def unit_from_rhino(system) -> tuple[str | None, str | None]:
    """``(length unit, warning)`` of a rhino3dm UnitSystem (None for none, unset or one smem does not know)."""
    name = getattr(system, "name", str(system))
    for unit, rhino_name in RHINO_UNITS.items():
        if name == rhino_name:
            return unit, None
    if name in ("None", "Unset"):
        return None, None
    return None, f"the file's unit system {name} is not one smem knows; the coordinates are read in no declared unit"


def unit_to_rhino(unit: str | None):
    """The rhino3dm UnitSystem of an smem length unit (``UnitSystem.None`` for None)."""
    import rhino3dm

    if unit is None:
        return getattr(rhino3dm.UnitSystem, "None")
    if unit not in RHINO_UNITS:
        raise GeometryError(f"Rhino has no unit system for {unit!r}; valid: {', '.join(RHINO_UNITS)}")
    return getattr(rhino3dm.UnitSystem, RHINO_UNITS[unit])


def _homogeneous(srf) -> np.ndarray:
    """(nu, nv, 4) weighted control points ``(w x, w y, w z, w)`` of a rhino3dm NurbsSurface."""
    pts = srf.Points
    nu, nv = pts.CountU, pts.CountV
    out = np.empty((nu, nv, 4))
    for i in range(nu):
        for j in range(nv):
            q = pts[(i, j)]
            out[i, j] = (q.X, q.Y, q.Z, q.W)
    if not srf.IsRational:
        out[..., 3] = 1.0
    return out


def nurbs_from_rhino(srf, name: str = "") -> tuple[NurbsSurface, bool]:
    """A :class:`NurbsSurface` from a rhino3dm NurbsSurface; also whether it had to be clamped."""
    Pw = _homogeneous(srf)
    degrees = (srf.OrderU - 1, srf.OrderV - 1)
    knots, clamped = [], False
    for axis, (kl, p) in enumerate(zip((srf.KnotsU, srf.KnotsV), degrees)):
        k = np.array([kl[i] for i in range(len(kl))], dtype=float)
        full = np.concatenate([k[:1], k, k[-1:]])
        if not is_clamped(p, full):
            full, moved = clamp_knots(p, full, np.moveaxis(Pw, axis, 0))
            Pw = np.moveaxis(moved, 0, axis)
            clamped = True
        knots.append(full)
    w = Pw[..., 3]
    rational = bool(srf.IsRational)
    grid = Pw[..., :3] / w[..., None] if rational else Pw[..., :3]
    return NurbsSurface(degrees, (knots[0], knots[1]), grid, w if rational else None, name=name), clamped


def _transposed(s: NurbsSurface) -> NurbsSurface:
    """The same surface with u and v swapped: its normal ``x_u x x_v`` points the other way."""
    return NurbsSurface(
        s.degrees[::-1], s.knots[::-1], np.transpose(s.grid, (1, 0, 2)), s.weights.T, name=s.name
    )


def read_3dm(path: str | os.PathLike) -> Model:
    """Read the NURBS surfaces, other surfaces (converted to NURBS) and Brep / extrusion faces of a .3dm.

    A trimmed Brep face contributes its untrimmed underlying surface (counted
    in one warning); a face whose orientation is reversed in its Brep is
    turned (u and v swapped) so that its normal is the face's normal. Meshes
    and SubD objects are not read (counted in warnings).
    """
    import rhino3dm

    p = require_file(path)
    src = str(p)
    try:
        f = rhino3dm.File3dm.Read(src)
    except Exception as e:  # rhino3dm raises RuntimeError and others on unreadable input
        raise GeometryError(f"not a readable Rhino .3dm file ({type(e).__name__}: {e})", source=src) from None
    if f is None:
        raise GeometryError("not a readable Rhino .3dm file (rhino3dm could not open it)", source=src)

    parts: list[NurbsSurface] = []
    trimmed = reversed_faces = clamped = 0
    skipped: dict[str, int] = {}

    def add(srf, name: str, flip: bool = False) -> None:
        nonlocal clamped
        index = len(parts)
        ns = srf.ToNurbsSurface() if not isinstance(srf, rhino3dm.NurbsSurface) else srf
        if ns is None:
            raise GeometryError(f"surface {name!r} has no NURBS form", source=src, part=index)
        try:
            s, was_clamped = nurbs_from_rhino(ns, name)
        except GeometryError as e:
            raise part_error(e, src, index) from None
        clamped += was_clamped
        parts.append(_transposed(s) if flip else s)

    for obj in f.Objects:
        g, name = obj.Geometry, obj.Attributes.Name or ""
        if isinstance(g, rhino3dm.Extrusion):
            g = g.ToBrep(False)
        if isinstance(g, rhino3dm.Brep):
            faces = g.Faces
            for k in range(len(faces)):
                face = faces[k]
                if not face.DuplicateFace(False).IsSurface:
                    trimmed += 1
                flip = bool(face.OrientationIsReversed)
                reversed_faces += flip
                add(face.UnderlyingSurface(), f"{name}.{k}" if name else f"brep face {k}", flip)
        elif isinstance(g, rhino3dm.Surface):
            add(g, name)
        elif isinstance(g, (rhino3dm.Mesh, rhino3dm.SubD, rhino3dm.InstanceReference)):
            kind = type(g).__name__
            skipped[kind] = skipped.get(kind, 0) + 1
    if not parts:
        found = ", ".join(f"{n} {k}" for k, n in skipped.items()) or "no surfaces"
        raise GeometryError(
            f"no NURBS surface, surface or Brep in the file (found {found}); save the model's surfaces as NURBS",
            source=src,
        )
    warnings = []
    if trimmed:
        warnings.append(f"{trimmed} trimmed Brep faces: their untrimmed underlying surfaces are used")
    if clamped:
        warnings.append(
            f"{clamped} periodic (unclamped) surfaces were clamped by knot insertion (same shape and domain)"
        )
    for kind, n in skipped.items():
        warnings.append(f"{n} {kind} objects are not read: only surfaces and Breps become parts")
    unit, unit_note = unit_from_rhino(f.Settings.ModelUnitSystem)
    if unit_note:
        warnings.append(unit_note)
    model = Model(parts=parts, source=src, warnings=warnings, length_unit=unit)
    check_model(model, src)
    return model


def nurbs_to_rhino(s: NurbsSurface):
    """A rhino3dm NurbsSurface equal to ``s`` (weighted control points, knots without the end ones)."""
    import rhino3dm

    (pu, pv), (ku, kv) = s.degrees, s.knots
    grid, w = np.asarray(s.grid, dtype=float), np.asarray(s.weights, dtype=float)
    nu, nv = w.shape
    rational = not bool(np.all(w == 1.0))
    ns = rhino3dm.NurbsSurface.Create(3, rational, pu + 1, pv + 1, nu, nv)
    for kl, k in ((ns.KnotsU, ku), (ns.KnotsV, kv)):
        for i, x in enumerate(np.asarray(k, dtype=float)[1:-1]):
            kl[i] = float(x)
    hw = grid * w[..., None] if rational else grid
    pts = ns.Points
    for i in range(nu):
        for j in range(nv):
            x, y, z = hw[i, j]
            pts[(i, j)] = rhino3dm.Point4d(float(x), float(y), float(z), float(w[i, j]) if rational else 1.0)
    return ns


def write_3dm(model: Model, path: str | os.PathLike, version: int = 0) -> None:
    """Write the NURBS parts of ``model`` as Rhino NurbsSurface objects (named after the parts).

    ``version``: 3dm archive version (0: the newest rhino3dm writes). The
    file's unit system is the model's length unit (none where the model has
    none). The file appears only when complete.
    """
    import rhino3dm

    target = str(path)
    check_model(model, target)
    f = rhino3dm.File3dm()
    try:
        f.Settings.ModelUnitSystem = unit_to_rhino(model.length_unit)
    except GeometryError as e:
        raise GeometryError(str(e), source=target) from None
    for i, part in enumerate(model.parts):
        if not isinstance(part, NurbsSurface):
            raise GeometryError(
                f"the .3dm writer writes NURBS surfaces; this is a {part.family!r} part (write .json to keep it)",
                source=target,
                part=i,
            )
        ns = nurbs_to_rhino(part)
        if not ns.IsValid:
            raise GeometryError("rhino3dm reports the surface invalid", source=target, part=i)
        attr = rhino3dm.ObjectAttributes()
        attr.Name = part.name
        f.Objects.AddSurface(ns, attr)

    def write(tmp: str) -> None:
        if not f.Write(tmp, int(version)):
            raise GeometryError("rhino3dm could not write the file", source=target)

    atomic_write(Path(path), write)


class Rhino3dmSource(ModelFileSource):
    """NURBS surfaces and Brep faces of a Rhino .3dm file."""

    type = "rhino3dm"
    params = PATH
    suffixes = (".3dm",)
    write_suffixes = (".3dm",)

    def read(self, path: Path) -> Model:
        return read_3dm(path)

    @classmethod
    def write_file(cls, model: Model, path) -> None:
        write_3dm(model, path)
