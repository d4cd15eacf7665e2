"""Exact solids built from NURBS surfaces, every part oriented outward (``x_u x x_v`` points out).

Curved solids are rational quadratic surfaces of revolution about the z axis
(Piegl & Tiller, *The NURBS Book*, ch. 7-8): a profile curve in the (r, z)
half-plane times the 9-point rational quadratic unit circle. With profile
``(r(u), z(u))`` the surface is ``(r cos t, r sin t, z)`` and
``x_u x x_v ~ r (-z' cos t, -z' sin t, r')``: a profile that runs clockwise
around the enclosed region (seen with r to the right, z up) faces outward.
Lengths are in model units.
"""
from __future__ import annotations

import numpy as np

from smem_core.errors import GeometryError
from smem_core.geometry import Model
from smem_core.params import Param
from smem_core.stages import GeometrySource

from .nurbs import NurbsSurface

_S = np.sqrt(0.5)
#: 9-point rational quadratic unit circle, counter-clockwise from (1, 0): points (9, 2), weights (9,)
_CIRCLE = np.array([[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1], [1, 0]], dtype=float)
_CIRCLE_W = np.array([1, _S, 1, _S, 1, _S, 1, _S, 1])
_CIRCLE_KNOTS = np.array([0, 0, 0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1, 1, 1])
_HALF_KNOTS = np.array([0, 0, 0, 0.5, 0.5, 1, 1, 1])


def _positive(value: float, what: str, part: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise GeometryError(f"{what} must be a finite number > 0, got {value!r}", source=f"{part} generator")
    return value


def _center(center, part: str) -> np.ndarray:
    c = np.asarray(center, dtype=float).reshape(-1)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise GeometryError(f"center must be three finite numbers, got {center!r}", source=f"{part} generator")
    return c


def _revolve(profile: np.ndarray, weights: np.ndarray, knots: np.ndarray, degree: int,
             center: np.ndarray, name: str) -> NurbsSurface:
    """Surface of revolution about the z axis through ``center``.

    profile: (n, 2) control points ``(r, z)``; weights (n,); the circle is the v direction.
    """
    r, z = profile[:, 0], profile[:, 1]
    grid = np.empty((profile.shape[0], 9, 3))
    grid[:, :, 0] = r[:, None] * _CIRCLE[None, :, 0]
    grid[:, :, 1] = r[:, None] * _CIRCLE[None, :, 1]
    grid[:, :, 2] = z[:, None]
    return NurbsSurface((degree, 2), (knots, _CIRCLE_KNOTS), grid + center, np.outer(weights, _CIRCLE_W), name)


def sphere(radius: float = 1.0, center=(0.0, 0.0, 0.0)) -> Model:
    """A sphere: one rational biquadratic surface, meridian (north to south pole) x full circle."""
    R = _positive(radius, "radius", "sphere")
    c = _center(center, "sphere")
    profile = R * np.array([[0, 1], [1, 1], [1, 0], [1, -1], [0, -1]], dtype=float)
    w = np.array([1, _S, 1, _S, 1])
    return Model(parts=[_revolve(profile, w, _HALF_KNOTS, 2, c, "sphere")], source="generator:sphere")


def torus(major: float = 1.0, minor: float = 0.25, center=(0.0, 0.0, 0.0)) -> Model:
    """A ring torus about the z axis: one rational biquadratic surface, tube circle x full circle."""
    R = _positive(major, "major radius", "torus")
    a = _positive(minor, "minor radius", "torus")
    if not a < R:
        raise GeometryError(f"minor radius must be < major radius (a ring torus), got minor={a}, major={R}",
                            source="torus generator")
    c = _center(center, "torus")
    # tube circle clockwise in (r, z): (R + a cos t, -a sin t)
    tube = _CIRCLE * np.array([1.0, -1.0])
    profile = np.stack([R + a * tube[:, 0], a * tube[:, 1]], axis=1)
    return Model(parts=[_revolve(profile, _CIRCLE_W, _CIRCLE_KNOTS, 2, c, "torus")], source="generator:torus")


def _disk_profiles(rim: float, top: float, bottom: float) -> tuple[np.ndarray, np.ndarray]:
    """``(r, z)`` profiles of two flat disk caps of radius ``rim`` at heights ``top`` (centre -> rim: normal +z)
    and ``bottom`` (rim -> centre: normal -z), to be revolved (the edge at the centre collapses)."""
    return (np.array([[0.0, top], [0.5 * rim, top], [rim, top]]),
            np.array([[rim, bottom], [0.5 * rim, bottom], [0.0, bottom]]))


def cylinder(radius: float = 0.5, height: float = 1.0, center=(0.0, 0.0, 0.0)) -> Model:
    """A closed cylinder along z, centred at ``center``: three rational biquadratic parts.

    Lateral surface: the segment from top to bottom rim (degree 2, elevated
    line) revolved. Caps: the radius from the axis to the rim revolved, a
    degenerate patch whose edge ``u = 0`` collapses to the centre of the disk.
    """
    R = _positive(radius, "radius", "cylinder")
    h = _positive(height, "height", "cylinder")
    c = _center(center, "cylinder")
    w = np.ones(3)
    knots = np.array([0, 0, 0, 1, 1, 1], dtype=float)
    top, bot = 0.5 * h, -0.5 * h
    lateral = np.array([[R, top], [R, 0.0], [R, bot]])
    cap_top, cap_bot = _disk_profiles(R, top, bot)
    parts = [
        _revolve(lateral, w, knots, 2, c, "lateral"),
        _revolve(cap_top, w, knots, 2, c, "cap_top"),
        _revolve(cap_bot, w, knots, 2, c, "cap_bottom"),
    ]
    return Model(parts=parts, source="generator:cylinder")


def truncated_sphere(radius: float = 0.5, half_height: float = 0.3, center=(0.0, 0.0, 0.0)) -> Model:
    """The part of a sphere between the planes ``z = +-half_height`` through ``center``: three rational
    biquadratic parts, a solid with two flat faces (a ball squeezed between plates).

    Lateral surface ``zone``: the meridian arc from the top rim to the bottom rim, one rational quadratic
    piece (its middle control point where the end tangents meet, at ``(R / cos a, 0)`` with weight ``cos a``,
    ``sin a = h / R``), revolved. Caps ``cap_top`` / ``cap_bottom``: disks of radius ``sqrt(R^2 - h^2)``
    as those of :func:`cylinder`.
    """
    R = _positive(radius, "radius", "truncated_sphere")
    h = _positive(half_height, "half height", "truncated_sphere")
    if not h < R:
        raise GeometryError(f"half height must be < radius, got half_height={h}, radius={R}",
                            source="truncated_sphere generator")
    c = _center(center, "truncated_sphere")
    rim = float(np.sqrt(R * R - h * h))
    cos_a = rim / R
    knots = np.array([0, 0, 0, 1, 1, 1], dtype=float)
    zone = np.array([[rim, h], [R / cos_a, 0.0], [rim, -h]])  # top rim -> bottom rim: faces outward
    cap_top, cap_bot = _disk_profiles(rim, h, -h)
    parts = [
        _revolve(zone, np.array([1.0, cos_a, 1.0]), knots, 2, c, "zone"),
        _revolve(cap_top, np.ones(3), knots, 2, c, "cap_top"),
        _revolve(cap_bot, np.ones(3), knots, 2, c, "cap_bottom"),
    ]
    return Model(parts=parts, source="generator:truncated_sphere")


def tube(inner: float = 0.4, outer: float = 0.5, height: float = 1.0, center=(0.0, 0.0, 0.0)) -> Model:
    """A hollow tube along z, centred at ``center``: four rational biquadratic parts.

    The outer and inner lateral surfaces (the inner one facing the axis) and two annular caps, each the
    segment of its profile revolved about z; normals point out of the solid.
    """
    a = _positive(inner, "inner radius", "tube")
    b = _positive(outer, "outer radius", "tube")
    if not a < b:
        raise GeometryError(f"inner radius must be < outer radius, got inner={a}, outer={b}", source="tube generator")
    h = _positive(height, "height", "tube")
    c = _center(center, "tube")
    w = np.ones(3)
    knots = np.array([0, 0, 0, 1, 1, 1], dtype=float)
    top, bot = 0.5 * h, -0.5 * h
    mid = 0.5 * (a + b)
    parts = [
        _revolve(np.array([[b, top], [b, 0.0], [b, bot]]), w, knots, 2, c, "outer"),
        _revolve(np.array([[a, bot], [a, 0.0], [a, top]]), w, knots, 2, c, "inner"),
        _revolve(np.array([[a, top], [mid, top], [b, top]]), w, knots, 2, c, "cap_top"),
        _revolve(np.array([[b, bot], [mid, bot], [a, bot]]), w, knots, 2, c, "cap_bottom"),
    ]
    return Model(parts=parts, source="generator:tube")


def _arc(angle: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rational quadratic arc of the unit circle from (1, 0) counter-clockwise by ``angle`` [rad], 0 < angle < 2 pi,
    in ``n = ceil(angle / (pi/2))`` equal pieces joined by double knots: points (2n+1, 2), weights (2n+1,),
    knots (2n+4,) on [0, 1] (The NURBS Book, algorithm A7.1)."""
    n = max(int(np.ceil(angle / (0.5 * np.pi) - 1e-12)), 1)
    half = 0.5 * angle / n
    t = np.linspace(0.0, angle, 2 * n + 1)
    points = np.stack([np.cos(t), np.sin(t)], axis=1)
    weights = np.ones(2 * n + 1)
    points[1::2] /= np.cos(half)  # the middle control point of each piece: where its end tangents meet
    weights[1::2] = np.cos(half)
    inner = np.repeat(np.arange(1, n) / n, 2)
    knots = np.concatenate([[0.0, 0.0, 0.0], inner, [1.0, 1.0, 1.0]])
    return points, weights, knots


def torus_arc(major: float = 1.0, minor: float = 0.05, angle: float = 90.0, center=(0.0, 0.0, 0.0)) -> Model:
    """A curved beam: the part of a ring torus about the z axis between the azimuths 0 and ``angle`` [degrees],
    closed by two flat disk caps; three rational biquadratic parts.

    The tube's centre line is the arc ``center + major (cos t, sin t, 0)``, t in [0, angle]. Part ``side``: u
    along the arc (one rational quadratic piece per quarter turn or less, so ``geometry.refine.u`` cuts it into
    segments along the arc), v around the tube (the 9-point circle). Caps (as those of :func:`cylinder`, the
    edge u = 0 collapsed to the disk's centre): ``cap_start`` in the plane y = 0 (normal -y) and ``cap_end`` in
    the plane at azimuth ``angle`` (normal along the arc).
    """
    R = _positive(major, "major radius", "torus_arc")
    a = _positive(minor, "minor radius", "torus_arc")
    if not a < R:
        raise GeometryError(f"minor radius must be < major radius, got minor={a}, major={R}",
                            source="torus_arc generator")
    deg = float(angle)
    if not (np.isfinite(deg) and 0.0 < deg < 360.0):
        raise GeometryError(f"angle must be a number of degrees in (0, 360), got {angle!r}",
                            source="torus_arc generator")
    c = _center(center, "torus_arc")
    arc, arc_w, arc_knots = _arc(np.radians(deg))
    # tube circle counter-clockwise in (r, z) with u along increasing azimuth: x_u x x_v points out of the tube
    r = R + a * _CIRCLE[:, 0]
    z = a * _CIRCLE[:, 1]
    grid = np.empty((arc.shape[0], 9, 3))
    grid[:, :, 0] = arc[:, None, 0] * r[None, :]
    grid[:, :, 1] = arc[:, None, 1] * r[None, :]
    grid[:, :, 2] = z[None, :]
    side = NurbsSurface((2, 2), (arc_knots, _CIRCLE_KNOTS), grid + c, np.outer(arc_w, _CIRCLE_W), "side")
    t1 = np.radians(deg)
    e_end = np.array([np.cos(t1), np.sin(t1), 0.0])
    ez = np.array([0.0, 0.0, 1.0])
    # a disk cap of radius a about R e, spanned by (e1, e2): normal e1 x e2
    caps = [("cap_start", np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), ez),  # x cross z = -y
            ("cap_end", e_end, ez, e_end)]  # z cross e = the arc's direction at its end
    parts = [side]
    knots = np.array([0, 0, 0, 1, 1, 1], dtype=float)
    for name, e, e1, e2 in caps:
        rho = np.array([0.0, 0.5 * a, a])
        cap = R * e + rho[:, None, None] * (_CIRCLE[None, :, 0, None] * e1 + _CIRCLE[None, :, 1, None] * e2)
        parts.append(NurbsSurface((2, 2), (knots, _CIRCLE_KNOTS), cap + c, np.outer(np.ones(3), _CIRCLE_W), name))
    return Model(parts=parts, source="generator:torus_arc")


def _renamed(part: NurbsSurface, name: str) -> NurbsSurface:
    return NurbsSurface(part.degrees, part.knots, part.grid, part.weights, name)


def _frame(direction: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking +z to the unit vector ``direction``."""
    z = np.array([0.0, 0.0, 1.0])
    d = direction / np.linalg.norm(direction)
    v, c = np.cross(z, d), float(z @ d)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    V = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + V + V @ V * ((1.0 - c) / s ** 2)


def creature(legs: int = 6, body_radius: float = 0.3, leg_radius: float = 0.06, leg_length: float = 0.8,
             segments: int = 6, body_pieces: int = 4, droop: float = 0.5) -> Model:
    """A body with legs, as an artist might block one out: a sphere split into ``body_pieces`` x
    ``body_pieces`` patches and ``legs`` closed cylinders (each ``segments`` lateral patches and two caps)
    radiating from it, tilted down by ``droop`` (the z component of the leg direction before normalising),
    each starting inside the body (overlapping it, not joined). Parts are named ``body[i,j]`` and
    ``leg<k>:lateral[i,0]`` / ``leg<k>:cap_top`` / ``leg<k>:cap_bottom``.
    """
    from smem_core.refinement import refine_model

    n_legs = _count(legs, "legs", "creature", minimum=0)
    rb = _positive(body_radius, "body radius", "creature")
    rl = _positive(leg_radius, "leg radius", "creature")
    ll = _positive(leg_length, "leg length", "creature")
    seg = _count(segments, "segments", "creature")
    pieces = _count(body_pieces, "body pieces", "creature")
    if not rl < rb:
        raise GeometryError(f"leg radius must be < body radius, got {rl} and {rb}", part="creature")
    body, _ = refine_model(sphere(rb), {"u": pieces, "v": pieces})
    parts = [_renamed(p, p.name.replace("sphere", "body")) for p in body.parts]
    for k in range(n_legs):
        a = 2.0 * np.pi * k / max(n_legs, 1)
        d = np.array([np.cos(a), np.sin(a), -float(droop)])
        d /= np.linalg.norm(d)
        leg, _ = refine_model(cylinder(rl, ll), {"u": seg, "parts": ["lateral"]})
        placed = leg.transformed(_frame(d), d * (0.8 * rb + 0.5 * ll))
        parts += [_renamed(p, f"leg{k}:{p.name}") for p in placed.parts]
    return Model(parts=parts, source="generator:creature")


def flat_patch(origin, edge_u, edge_v, degree: int = 1, name: str = "") -> NurbsSurface:
    """The parallelogram ``origin + s edge_u + t edge_v``, s, t in [0, 1], as a flat B-spline patch.

    degree 1: bilinear (2 x 2 control points); degree p > 1: the degree-elevated
    patch, whose (p+1) x (p+1) control net is the evenly spaced grid. Normal ``edge_u x edge_v``.
    """
    p = int(degree)
    if p < 1:
        raise GeometryError(f"degree must be >= 1, got {degree!r}", part=name or "<unnamed>")
    s = np.linspace(0.0, 1.0, p + 1)
    o, eu, ev = (np.asarray(a, dtype=float) for a in (origin, edge_u, edge_v))
    grid = o + s[:, None, None] * eu + s[None, :, None] * ev
    knots = np.concatenate([np.zeros(p + 1), np.ones(p + 1)])
    return NurbsSurface((p, p), (knots, knots), grid, None, name)


#: box faces: (name, axis of the normal, side 0 = lower / 1 = upper, in-plane axes (a, b) with e_a x e_b = outward)
_FACES = (
    ("xmin", 0, 0, (2, 1)),
    ("xmax", 0, 1, (1, 2)),
    ("ymin", 1, 0, (0, 2)),
    ("ymax", 1, 1, (2, 0)),
    ("zmin", 2, 0, (1, 0)),
    ("zmax", 2, 1, (0, 1)),
)


def _face_patches(lower: np.ndarray, upper: np.ndarray, face: tuple, divisions: int, degree: int,
                  prefix: str = "") -> list[NurbsSurface]:
    """``divisions x divisions`` outward flat patches tiling one face of the box [lower, upper]."""
    name, axis, side, (a, b) = face
    size = upper - lower
    parts = []
    for i in range(divisions):
        for j in range(divisions):
            o = lower.copy()
            o[axis] = upper[axis] if side else lower[axis]
            o[a] += size[a] * i / divisions
            o[b] += size[b] * j / divisions
            eu = np.zeros(3)
            ev = np.zeros(3)
            eu[a] = size[a] / divisions
            ev[b] = size[b] / divisions
            label = f"{prefix}{name}" if divisions == 1 else f"{prefix}{name}_{i}_{j}"
            parts.append(flat_patch(o, eu, ev, degree, label))
    return parts


def _corners(lower, upper, part: str) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(lower, dtype=float).reshape(-1)
    hi = np.asarray(upper, dtype=float).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise GeometryError(f"lower and upper must be three finite numbers each, got {lower!r}, {upper!r}", source=f"{part} generator")
    if np.any(hi <= lo):
        raise GeometryError(f"upper must exceed lower in every coordinate, got lower={lo.tolist()}, "
                            f"upper={hi.tolist()}", source=f"{part} generator")
    return lo, hi


def _count(value, what: str, part: str, minimum: int = 1) -> int:
    if int(value) != value or int(value) < minimum:
        raise GeometryError(f"{what} must be an integer >= {minimum}, got {value!r}", source=f"{part} generator")
    return int(value)


def box(lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0), divisions: int = 1, degree: int = 1) -> Model:
    """An axis-aligned box: ``6 * divisions^2`` separate flat patches of the given degree.

    Part order: faces xmin, xmax, ymin, ymax, zmin, zmax; within a face, row-major tiles.
    """
    lo, hi = _corners(lower, upper, "box")
    n = _count(divisions, "divisions", "box")
    p = _count(degree, "degree", "box")
    parts = [pt for face in _FACES for pt in _face_patches(lo, hi, face, n, p)]
    return Model(parts=parts, source="generator:box")


_AXES = {"x": 0, "y": 1, "z": 2}


def slab_beam(length: float = 1.0, width: float = 0.1, height: float = 0.1, slabs: int = 8, degree: int = 1,
              axis: str = "x") -> Model:
    """A beam from 0 to ``length`` along ``axis``, cut into ``slabs`` unjoined slabs (docs/convergence.md, "Setup").

    Cross-section: ``[-width/2, width/2]`` along the next axis (cyclic: x -> y
    -> z -> x) and ``[-height/2, height/2]`` along the one after. Parts: the
    four side faces of slab 0, slab 1, ... (each slab: the faces at the lower
    and upper width, then lower and upper height), then the end caps at 0 and
    at ``length``: ``4 * slabs + 2`` flat patches of the given degree.
    """
    L = _positive(length, "length", "slab_beam")
    w = _positive(width, "width", "slab_beam")
    h = _positive(height, "height", "slab_beam")
    n = _count(slabs, "slabs", "slab_beam")
    p = _count(degree, "degree", "slab_beam")
    if axis not in _AXES:
        raise GeometryError(f"axis must be one of 'x', 'y', 'z', got {axis!r}", source="slab_beam generator")
    # build along x, then permute coordinates cyclically (a rotation: orientation kept)
    lo = np.array([0.0, -0.5 * w, -0.5 * h])
    hi = np.array([L, 0.5 * w, 0.5 * h])
    parts = []
    for k in range(n):
        slo, shi = lo.copy(), hi.copy()
        slo[0], shi[0] = L * k / n, L * (k + 1) / n
        for face in _FACES[2:]:
            parts += _face_patches(slo, shi, face, 1, p, prefix=f"slab{k}_")
    parts += _face_patches(lo, hi, _FACES[0], 1, p, prefix="end_")
    parts += _face_patches(lo, hi, _FACES[1], 1, p, prefix="end_")
    shift = _AXES[axis]
    if shift:
        perm = (np.arange(3) + shift) % 3  # old coordinate i -> new coordinate perm[i]
        parts = [pt.with_control_points(_permute(pt.control_points, perm)) for pt in parts]
    return Model(parts=parts, source="generator:slab_beam")


def _permute(points: np.ndarray, perm: np.ndarray) -> np.ndarray:
    out = np.empty_like(points)
    out[:, perm] = points
    return out


# ------------------------------------------------------------------ stages
def _at_geometry(load):
    """A generator's error gets the JSON path of its scene object (``$.geometry: box generator: ...``)."""
    import functools

    @functools.wraps(load)
    def wrapper(self):
        try:
            return load(self)
        except GeometryError as exc:
            if not str(exc).startswith("$."):
                exc.args = (f"$.geometry: {exc}",)
            raise

    return wrapper


_LEN = "m"
_CENTER = Param("vector3", "centre of the solid", default=[0.0, 0.0, 0.0], unit=_LEN)


class SphereSource(GeometrySource):
    """A sphere made of one rational biquadratic NURBS surface."""

    type = "sphere"
    params = {
        "radius": Param("number", "radius of the sphere", default=1.0, unit=_LEN, exclusive_minimum=0),
        "center": _CENTER,
    }

    @_at_geometry
    def load(self) -> Model:
        return sphere(self.config["radius"], self.config["center"])


class TorusSource(GeometrySource):
    """A ring torus about the z axis made of one rational biquadratic NURBS surface."""

    type = "torus"
    params = {
        "major": Param("number", "distance from the axis to the centre of the tube", default=1.0, unit=_LEN,
                       exclusive_minimum=0),
        "minor": Param("number", "radius of the tube (below the major radius)", default=0.25, unit=_LEN,
                       exclusive_minimum=0),
        "center": _CENTER,
    }

    @_at_geometry
    def load(self) -> Model:
        return torus(self.config["major"], self.config["minor"], self.config["center"])


class CylinderSource(GeometrySource):
    """A closed cylinder along z: lateral surface and two disk caps, rational biquadratic NURBS."""

    type = "cylinder"
    params = {
        "radius": Param("number", "radius of the cylinder", default=0.5, unit=_LEN, exclusive_minimum=0),
        "height": Param("number", "height along z", default=1.0, unit=_LEN, exclusive_minimum=0),
        "center": _CENTER,
    }

    @_at_geometry
    def load(self) -> Model:
        return cylinder(self.config["radius"], self.config["height"], self.config["center"])


class TruncatedSphereSource(GeometrySource):
    """A sphere cut by the planes z = +-half_height: a rational biquadratic zone and two flat disk caps."""

    type = "truncated_sphere"
    params = {
        "radius": Param("number", "radius of the sphere", default=0.5, unit=_LEN, exclusive_minimum=0),
        "half_height": Param("number", "distance from the centre to each flat face (below the radius)",
                             default=0.3, unit=_LEN, exclusive_minimum=0),
        "center": _CENTER,
    }

    @_at_geometry
    def load(self) -> Model:
        c = self.config
        return truncated_sphere(c["radius"], c["half_height"], c["center"])


class TubeSource(GeometrySource):
    """A hollow tube along z: outer and inner lateral surfaces and two annular caps, rational biquadratic NURBS."""

    type = "tube"
    params = {
        "inner": Param("number", "inner radius", default=0.4, unit=_LEN, exclusive_minimum=0),
        "outer": Param("number", "outer radius (above inner)", default=0.5, unit=_LEN, exclusive_minimum=0),
        "height": Param("number", "height along z", default=1.0, unit=_LEN, exclusive_minimum=0),
        "center": _CENTER,
    }

    @_at_geometry
    def load(self) -> Model:
        c = self.config
        return tube(c["inner"], c["outer"], c["height"], c["center"])


class TorusArcSource(GeometrySource):
    """A curved beam: a ring-torus arc about the z axis (rational biquadratic side patch) with two flat disk caps."""

    type = "torus_arc"
    params = {
        "major": Param("number", "radius of the arc of the tube's centre line (about the z axis)", default=1.0,
                       unit=_LEN, exclusive_minimum=0),
        "minor": Param("number", "radius of the tube's circular section (below the major radius)", default=0.05,
                       unit=_LEN, exclusive_minimum=0),
        "angle": Param("number", "angle of the arc from the plane y = 0, counter-clockwise about z",
                       default=90.0, unit="degree", exclusive_minimum=0, exclusive_maximum=360),
        "center": _CENTER,
    }

    @_at_geometry
    def load(self) -> Model:
        c = self.config
        return torus_arc(c["major"], c["minor"], c["angle"], c["center"])


class CreatureSource(GeometrySource):
    """A body with legs: a split sphere and closed cylinders radiating from it, overlapping, not joined."""

    type = "creature"
    params = {
        "legs": Param("integer", "number of legs", default=6, minimum=0, maximum=64),
        "body_radius": Param("number", "radius of the body sphere", default=0.3, unit=_LEN, exclusive_minimum=0),
        "leg_radius": Param("number", "radius of each leg (below the body radius)", default=0.06, unit=_LEN,
                            exclusive_minimum=0),
        "leg_length": Param("number", "length of each leg", default=0.8, unit=_LEN, exclusive_minimum=0),
        "segments": Param("integer", "lateral patches per leg along its length", default=6, minimum=1,
                          maximum=256),
        "body_pieces": Param("integer", "the body sphere is split into body_pieces x body_pieces patches",
                             default=4, minimum=1, maximum=64),
        "droop": Param("number", "downward tilt of the legs (z of their direction before normalising)",
                       default=0.5),
    }

    def load(self) -> Model:
        c = self.config
        return creature(c["legs"], c["body_radius"], c["leg_radius"], c["leg_length"], c["segments"],
                        c["body_pieces"], c["droop"])


class BoxSource(GeometrySource):
    """An axis-aligned box made of separate flat NURBS patches."""

    type = "box"
    params = {
        "lower": Param("vector3", "lower corner", default=[0.0, 0.0, 0.0], unit=_LEN),
        "upper": Param("vector3", "upper corner (above lower in every coordinate)", default=[1.0, 1.0, 1.0],
                       unit=_LEN),
        "divisions": Param("integer", "patches per face edge (6 * divisions^2 parts)", default=1, minimum=1),
        "degree": Param("integer", "degree of the flat patches (1 bilinear, 2 biquadratic, ...)", default=1,
                        minimum=1),
    }

    @_at_geometry
    def load(self) -> Model:
        c = self.config
        return box(c["lower"], c["upper"], c["divisions"], c["degree"])

    def estimate(self) -> list:
        """The parts it will make (6 divisions^2), for :mod:`smem_core.preflight`."""
        from smem_core.preflight import parts_estimate

        return [parts_estimate(6 * float(self.config["divisions"]) ** 2, "$.geometry.divisions",
                               "lower geometry.divisions")]


class SlabBeamSource(GeometrySource):
    """A beam cut into unjoined slabs: 4 side faces per slab plus two end caps."""

    type = "slab_beam"
    params = {
        "length": Param("number", "length along the beam axis (from 0)", default=1.0, unit=_LEN,
                        exclusive_minimum=0),
        "width": Param("number", "cross-section size along the next axis (cyclic)", default=0.1, unit=_LEN,
                       exclusive_minimum=0),
        "height": Param("number", "cross-section size along the axis after that", default=0.1, unit=_LEN,
                        exclusive_minimum=0),
        "slabs": Param("integer", "number of slabs (4 * slabs + 2 parts)", default=8, minimum=1),
        "degree": Param("integer", "degree of the flat patches (1 bilinear, 2 biquadratic)", default=1, minimum=1),
        "axis": Param("string", "beam axis", default="x", choices=("x", "y", "z")),
    }

    @_at_geometry
    def load(self) -> Model:
        c = self.config
        return slab_beam(c["length"], c["width"], c["height"], c["slabs"], c["degree"], c["axis"])

    def estimate(self) -> list:
        """The parts it will make (4 slabs + 2), for :mod:`smem_core.preflight`."""
        from smem_core.preflight import parts_estimate

        return [parts_estimate(4 * float(self.config["slabs"]) + 2, "$.geometry.slabs", "lower geometry.slabs")]


GENERATOR_SOURCES = (SphereSource, TorusSource, CylinderSource, TubeSource, BoxSource, SlabBeamSource,
                     CreatureSource, TorusArcSource, TruncatedSphereSource)
