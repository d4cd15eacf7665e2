"""STEP (.step, .stp) and OpenCASCADE B-rep (.brep) files through OpenCASCADE (the optional ``cad`` extra).

Every face of the shape becomes one part: the face's surface is converted to a B-spline
surface (``BRepBuilderAPI_NurbsConvert``, then ``GeomConvert``; periodic ones made
non-periodic, which clamps their knots) and trimmed by the face's wires, outer wire first,
each taken edge by edge in wire order as the edge's curve on the face (pcurve) sampled at
parameters chosen once per edge from its 3-D curve (``GCPnts_TangentialDeflection``), so two
faces sharing an edge get the same points along it and their tessellations meet. A face
whose orientation is reversed in the shape has its ``u`` and ``v`` swapped, so that every
part's ``x_u x x_v`` points out of the solid.

STEP coordinates are read in millimetres (OpenCASCADE converts the file's unit); a B-rep file
declares no unit. Without cadquery-ocp installed, reading says which extra to install.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_core.stages import ModelFileSource

from .model_io import PATH, check_model, clamp_knots, is_clamped, part_error, require_file
from .nurbs.surface import NurbsSurface
from .nurbs.trimmed import TrimmedNurbsSurface, unwrap_loop, warn_trims

#: angle between the tangents at successive points of a sampled edge [rad]
ANGULAR_DEFLECTION = 0.04
#: chord height of a sampled edge, as a fraction of the shape's bounding-box diagonal
CHORD_DEFLECTION = 1e-5
#: points along a degenerated edge (a pole or an apex, where only the pcurve exists)
DEGENERATE_POINTS = 17

INSTALL_HINT = "install the optional extra: pip install 'smem[cad]' (it brings cadquery-ocp, OpenCASCADE for Python)"


def _occ():
    try:
        import OCP  # noqa: F401
    except ImportError:
        return False
    return True


def read_shape(path: Path):
    """The OpenCASCADE shape of a .step/.stp or .brep file and its length unit (None for .brep)."""
    if not _occ():
        raise GeometryError(f"reading {path.suffix} files needs OpenCASCADE: {INSTALL_HINT}", source=str(path))
    suffix = path.suffix.lower()
    if suffix == ".brep":
        from OCP.BRep import BRep_Builder
        from OCP.BRepTools import BRepTools
        from OCP.TopoDS import TopoDS_Shape

        shape = TopoDS_Shape()
        ok = BRepTools.Read_s(shape, str(path), BRep_Builder())
        if not ok or shape.IsNull():
            raise GeometryError("not a readable OpenCASCADE B-rep file", source=str(path))
        return shape, None
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader

    reader = STEPControl_Reader()
    status = reader.ReadFile(str(path))
    if status != IFSelect_RetDone:
        raise GeometryError(f"not a readable STEP file (OpenCASCADE status {status})", source=str(path))
    reader.TransferRoots()
    shape = reader.OneShape()
    if shape.IsNull():
        raise GeometryError("the STEP file holds no shape", source=str(path))
    return shape, "mm"


def _bspline_surface(face):
    """(degrees, knots, (nu, nv, 3) grid, (nu, nv) weights) of a face's surface as a clamped B-spline."""
    from OCP.BRep import BRep_Tool
    from OCP.GeomConvert import GeomConvert

    bs = GeomConvert.SurfaceToBSplineSurface_s(BRep_Tool.Surface_s(face))
    if bs.IsUPeriodic():
        bs.SetUNotPeriodic()
    if bs.IsVPeriodic():
        bs.SetVNotPeriodic()
    nu, nv = bs.NbUPoles(), bs.NbVPoles()
    grid = np.empty((nu, nv, 3))
    w = np.empty((nu, nv))
    for i in range(nu):
        for j in range(nv):
            p = bs.Pole(i + 1, j + 1)
            grid[i, j] = (p.X(), p.Y(), p.Z())
            w[i, j] = bs.Weight(i + 1, j + 1)
    ku = np.repeat([bs.UKnot(i) for i in range(1, bs.NbUKnots() + 1)],
                   [bs.UMultiplicity(i) for i in range(1, bs.NbUKnots() + 1)])
    kv = np.repeat([bs.VKnot(i) for i in range(1, bs.NbVKnots() + 1)],
                   [bs.VMultiplicity(i) for i in range(1, bs.NbVKnots() + 1)])
    degrees, knots = (bs.UDegree(), bs.VDegree()), [ku, kv]
    for axis, p in enumerate(degrees):  # a periodic surface made non-periodic keeps unclamped knots
        if not is_clamped(p, knots[axis]):
            Pw = np.concatenate([grid * w[..., None], w[..., None]], axis=2)
            knots[axis], moved = clamp_knots(p, knots[axis], np.moveaxis(Pw, axis, 0))
            Pw = np.moveaxis(moved, 0, axis)
            grid, w = Pw[..., :3] / Pw[..., 3:], Pw[..., 3]
    return degrees, (knots[0], knots[1]), grid, w


def _edge_params(edge, chord: float, cache: dict) -> np.ndarray:
    """Sample parameters of an edge, increasing, computed once per edge (shared by its faces)."""
    from OCP.BRep import BRep_Tool

    bucket = cache.setdefault(hash(edge), [])  # the hash ignores orientation; IsSame tells edges apart
    for other, t in bucket:
        if other.IsSame(edge):
            return t
    first, last = BRep_Tool.Range_s(edge)
    if BRep_Tool.Degenerated_s(edge):
        t = np.linspace(first, last, DEGENERATE_POINTS)
    else:
        from OCP.BRepAdaptor import BRepAdaptor_Curve
        from OCP.GCPnts import GCPnts_TangentialDeflection

        sampler = GCPnts_TangentialDeflection(BRepAdaptor_Curve(edge), ANGULAR_DEFLECTION, chord, 2)
        t = np.sort([sampler.Parameter(i) for i in range(1, sampler.NbPoints() + 1)])
        t[0], t[-1] = first, last
    bucket.append((edge, t))
    return t


def _loop(wire, face, chord: float, cache: dict, surface) -> np.ndarray:
    """(n + 1, 2) closed polyline of one wire of ``face`` in the face's parameter space."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepTools import BRepTools_WireExplorer
    from OCP.TopAbs import TopAbs_REVERSED

    pts = []
    ex = BRepTools_WireExplorer(wire, face)
    while ex.More():
        edge = ex.Current()
        curve = BRep_Tool.CurveOnSurface_s(edge, face, 0.0, 0.0)
        t = _edge_params(edge, chord, cache)
        if edge.Orientation() == TopAbs_REVERSED:
            t = t[::-1]
        if curve is not None:
            xy = np.array([(p.X(), p.Y()) for p in (curve.Value(float(s)) for s in t)])
        elif BRep_Tool.Degenerated_s(edge):
            ex.Next()
            continue  # no curve at all: the neighbours' ends are joined by a straight segment
        else:  # an edge without a curve on this face: its 3-D points projected onto the surface
            from OCP.BRepAdaptor import BRepAdaptor_Curve

            c3 = BRepAdaptor_Curve(edge)
            xyz = np.array([(p.X(), p.Y(), p.Z()) for p in (c3.Value(float(s)) for s in t)])
            xy = unwrap_loop(surface, surface.closest_points(xyz)[1])
        pts.append(xy if not pts else xy[1:])
        ex.Next()
    if not pts:
        return np.zeros((0, 2))
    loop = np.concatenate(pts)
    return loop


def model_from_shape(shape, src: str, unit: str | None) -> Model:
    """One trimmed NURBS part per face of an OpenCASCADE shape (see the module docs)."""
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib
    from OCP.BRepBuilderAPI import BRepBuilderAPI_NurbsConvert
    from OCP.BRepTools import BRepTools
    from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED, TopAbs_WIRE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    try:
        nurbs = BRepBuilderAPI_NurbsConvert(shape, True).Shape()
    except Exception as e:  # OpenCASCADE raises its own exception types (Standard_DomainError, ...)
        raise GeometryError(f"OpenCASCADE could not convert the shape's faces to NURBS ({type(e).__name__}: {e})",
                            source=src) from None
    box = Bnd_Box()
    BRepBndLib.Add_s(nurbs, box)
    if box.IsVoid():
        raise GeometryError("the shape has no geometry (no faces)", source=src)
    lo, hi = box.CornerMin(), box.CornerMax()
    chord = CHORD_DEFLECTION * float(np.linalg.norm([hi.X() - lo.X(), hi.Y() - lo.Y(), hi.Z() - lo.Z()]))
    cache: dict = {}
    parts, warnings = [], []
    ex = TopExp_Explorer(nurbs, TopAbs_FACE)
    index = 0
    while ex.More():
        face = TopoDS.Face(ex.Current())
        ex.Next()
        name = f"face {index}"
        try:
            degrees, knots, grid, w = _bspline_surface(face)
        except Exception as e:  # OpenCASCADE's own exception types
            raise GeometryError(f"OpenCASCADE could not convert the face to a B-spline surface ({type(e).__name__}: "
                                f"{e})", source=src, part=index) from None
        outer = BRepTools.OuterWire_s(face)
        wires = [outer]
        wx = TopExp_Explorer(face, TopAbs_WIRE)
        while wx.More():
            wire = TopoDS.Wire(wx.Current())
            if not wire.IsSame(outer):
                wires.append(wire)
            wx.Next()
        untrimmed = NurbsSurface(degrees, knots, grid, w, name=name)
        loops = [_loop(wire, face, chord, cache, untrimmed) for wire in wires]
        if face.Orientation() == TopAbs_REVERSED:  # swap u and v: x_u x x_v then points out of the solid
            degrees, knots = degrees[::-1], knots[::-1]
            grid, w = grid.transpose(1, 0, 2), w.T
            loops = [L[:, ::-1] for L in loops]
        rational = bool(np.ptp(w) > 1e-15 * w.max())
        try:
            part = TrimmedNurbsSurface(degrees, knots, grid, w if rational else None, name=name, loops=loops)
        except GeometryError as e:
            raise part_error(e, src, index) from None
        parts.append(part)
        index += 1
    if not parts:
        raise GeometryError("the shape has no faces", source=src)
    warn_trims(parts, warnings)
    model = Model(parts=parts, source=src, warnings=warnings, length_unit=unit)
    check_model(model, src)
    return model


def read_step(path: str | os.PathLike) -> Model:
    """Read a .step/.stp or .brep file: one trimmed NURBS part per face (see the module docs)."""
    p = require_file(path)
    shape, unit = read_shape(p)
    return model_from_shape(shape, str(p), unit)


class StepSource(ModelFileSource):
    """Faces of a STEP or OpenCASCADE B-rep file as trimmed NURBS surfaces (needs ``pip install smem[cad]``)."""

    type = "step"
    params = PATH
    suffixes = (".step", ".stp", ".brep")

    def read(self, path: Path) -> Model:
        return read_step(path)
