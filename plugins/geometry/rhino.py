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

import json
import os
import warnings as _warnings
from pathlib import Path

import numpy as np

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_core.stages import ModelFileSource

from .model_io import PATH, atomic_write, check_model, clamp_knots, is_clamped, part_error, require_file
from .nurbs.surface import NurbsSurface
from .nurbs.trimmed import TrimmedNurbsSurface, unwrap_loop, warn_trims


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
    if isinstance(s, TrimmedNurbsSurface):
        return TrimmedNurbsSurface(s.degrees[::-1], s.knots[::-1], np.transpose(s.grid, (1, 0, 2)), s.weights.T,
                                   s.name, [L[:, ::-1] for L in s.loops])
    return NurbsSurface(
        s.degrees[::-1], s.knots[::-1], np.transpose(s.grid, (1, 0, 2)), s.weights.T, name=s.name
    )


#: user string of a written surface object that holds its trimming loops (JSON, see :func:`write_3dm`)
LOOPS_KEY = "smem.loops"
#: points per span of an edge's NURBS form when its 3-D curve is sampled for a trimming loop
EDGE_POINTS_PER_SPAN = 24


def _edge_points(brep, index: int, cache: dict) -> np.ndarray:
    """(k, 3) points along Brep edge ``index`` at parameters chosen once per edge (shared by its faces)."""
    key = (id(brep), index)
    if key in cache:
        return cache[key]
    edge = brep.Edges[index]
    dom = edge.Domain
    if edge.IsLinear():
        t = np.array([dom.T0, dom.T1])
    else:
        nc = edge.ToNurbsCurve()
        spans = max(int(nc.SpanCount) if nc is not None else 1, 1)
        t = np.linspace(dom.T0, dom.T1, max(17, EDGE_POINTS_PER_SPAN * spans + 1))
    pts = np.array([[q.X, q.Y, q.Z] for q in (edge.PointAt(float(x)) for x in t)])
    cache[key] = pts
    return pts


def _face_loops(brep, face, surface: NurbsSurface, cache: dict) -> list[np.ndarray]:
    """The trimming loops of a Brep face in ``surface``'s parameters, outer loop first.

    rhino3dm does not expose a trim's 2-D curve (``BrepTrim`` has only its edge, vertices and
    direction), so each trim's 3-D edge is sampled and projected onto the surface (closest
    points); trims without an edge (singular trims at a pole) are the straight segment between
    their neighbours. In a closed direction the loop is unwrapped by continuity (so a seam
    edge crossed twice lands at both ends of the domain) and shifted into the domain.
    """
    loops_in = list(face.Loops)
    loops_in.sort(key=lambda L: 0 if str(L.LoopType).endswith("Outer") else 1)
    out = []
    for L in loops_in:
        if not (str(L.LoopType).endswith("Outer") or str(L.LoopType).endswith("Inner")):
            continue  # slits and curves on the surface bound no region
        pts = []
        for trim in L.Trims:
            if trim.EdgeIndex < 0:
                continue
            xyz = _edge_points(brep, trim.EdgeIndex, cache)
            rev = trim.IsReversed() if callable(trim.IsReversed) else trim.IsReversed
            xyz = xyz[::-1] if rev else xyz
            pts.append(xyz if not pts else xyz[1:])
        if not pts:
            continue
        xyz = np.concatenate(pts)
        uv = unwrap_loop(surface, surface.closest_points(xyz)[1])
        uv[-1] = uv[0]  # the loop ends where it starts (its first and last point are one vertex)
        out.append(uv)
    return out


def read_3dm(path: str | os.PathLike) -> Model:
    """Read the NURBS surfaces, other surfaces (converted to NURBS) and Brep / extrusion faces of a .3dm.

    A trimmed Brep face becomes a :class:`TrimmedNurbsSurface` (loops from its edges projected
    onto the surface, :func:`_face_loops`); a surface object carrying the user string
    :data:`LOOPS_KEY` (written by :func:`write_3dm`) gets those loops back; a face whose orientation is reversed in its Brep is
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
    reversed_faces = clamped = 0
    skipped: dict[str, int] = {}
    edge_cache: dict = {}

    def add(srf, name: str, flip: bool = False, brep=None, face=None, loops=None) -> None:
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
        if brep is not None:
            loops = _face_loops(brep, face, s, edge_cache)
        if loops is not None:
            try:
                s = TrimmedNurbsSurface.from_surface(s, loops)
            except GeometryError as e:
                raise part_error(e, src, index) from None
        parts.append(_transposed(s) if flip else s)

    for obj in f.Objects:
        g, name = obj.Geometry, obj.Attributes.Name or ""
        if isinstance(g, rhino3dm.Extrusion):
            g = g.ToBrep(False)
        if isinstance(g, rhino3dm.Brep):
            faces = g.Faces
            for k in range(len(faces)):
                face = faces[k]
                trimmed = not face.DuplicateFace(False).IsSurface
                flip = bool(face.OrientationIsReversed)
                reversed_faces += flip
                add(face.UnderlyingSurface(), f"{name}.{k}" if name else f"brep face {k}", flip,
                    brep=g if trimmed else None, face=face)
        elif isinstance(g, rhino3dm.Surface):
            stored = obj.Attributes.GetUserString(LOOPS_KEY)
            loops = None
            if stored:
                try:
                    loops = [np.array(L, dtype=float) for L in json.loads(stored)]
                except (ValueError, TypeError):
                    raise GeometryError(f"surface {name!r}: user string {LOOPS_KEY!r} is not a JSON list of loops",
                                        source=src, part=len(parts)) from None
            add(g, name, loops=loops)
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
    warn_trims(parts, warnings)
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
    n_trimmed = 0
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
        if isinstance(part, TrimmedNurbsSurface):
            attr.SetUserString(LOOPS_KEY, json.dumps([np.asarray(L, dtype=float).tolist() for L in part.loops]))
            n_trimmed += 1
        f.Objects.AddSurface(ns, attr)
    if n_trimmed:
        _warnings.warn(
            f"{target}: {n_trimmed} trimmed parts are written as their untrimmed NURBS surfaces with the trimming "
            f"loops in the object's user string {LOOPS_KEY!r} (read back by smem); rhino3dm cannot build trimmed "
            "Brep faces (its Brep has no way to add trims or loops, and BrepTrim no 2-D curve)", stacklevel=2)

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
