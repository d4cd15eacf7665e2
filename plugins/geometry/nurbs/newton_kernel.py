"""Closest points on a NURBS surface by Newton's method: a taichi kernel (f64) per point.

The kernel runs, for each query point, the iterations of
:func:`~smem_plugins.geometry.nurbs.surface._newton_closest` (the numpy path) with the same
arithmetic in the same order: the basis functions and their derivatives (P&T A2.1, A2.3), the
homogeneous sums (v first, then u), the rational derivatives (A4.4), the safeguarded Newton step on
``|S(u, v) - X|^2`` with the active set on the domain bounds, the step limit, the Armijo backtracking
along the projected path, the same stopping rules, and the escape from a pole held on a bound (the best of
the escape's 68 candidates, one per pass). A point whose iteration needs what the kernel leaves to numpy
(a Newton direction without decrease: steepest descent) stops there, and :func:`newton_closest_kernel`
reports the iteration it reached, so the numpy path goes on from that same state.

:func:`evaluate_kernel` gives the points at the parameters found (the numpy path's ``evaluate``, bit for
bit). Kernels compile per pair of degrees ``(pu, pv)`` on first use, after
:func:`smem_core.runtime.ensure_taichi`.
"""

from math import comb, perm

import numpy as np
import taichi as ti

from smem_core.runtime import ensure_taichi

f64 = ti.f64
i32 = ti.i32
_F2 = ti.types.ndarray(dtype=f64, ndim=2)
_F1 = ti.types.ndarray(dtype=f64, ndim=1)
_I1 = ti.types.ndarray(dtype=i32, ndim=1)

#: |x_u x x_v| below this fraction of max(|x_u|, |x_v|)^2 counts as a degenerate point (as in surface.py)
_DEGENERATE = 1e-10
#: highest degree per direction the kernel is compiled for (higher: the numpy path)
MAX_DEGREE = 5
#: status of a point the kernel finished (converged, stopped, or out of iterations)
DONE = -1


@ti.func
def _span(knots: ti.template(), p: ti.template(), n_ctrl, u):
    """Knot span of ``u`` as :func:`~smem_plugins.geometry.nurbs.basis.find_spans` (clamped knots)."""
    n = n_ctrl - 1
    count = 0  # searchsorted(knots, u, side="right") = number of knots <= u
    for i in range(n_ctrl + p + 1):
        if knots[i] <= u:
            count += 1
    span = ti.min(ti.max(count - 1, p), n)
    end = knots[n + 1]
    if u >= end:
        last = 0  # searchsorted(knots, end, side="left") - 1
        for i in range(n_ctrl + p + 1):
            if knots[i] < end:
                last += 1
        span = last - 1
    return span


@ti.func
def _basis(knots: ti.template(), p: ti.template(), span, u, nder: ti.template()):
    """(nder + 1, p + 1) basis functions and derivatives at ``u`` (A2.3, the numpy path's order)."""
    ndu = ti.Matrix.zero(f64, p + 1, p + 1)
    ndu[0, 0] = 1.0
    left = ti.Vector.zero(f64, p + 1)
    right = ti.Vector.zero(f64, p + 1)
    for j in ti.static(range(1, p + 1)):
        left[j] = u - knots[span + 1 - j]
        right[j] = knots[span + j] - u
        saved = 0.0
        for r in ti.static(range(j)):
            ndu[j, r] = right[r + 1] + left[j - r]
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j, j] = saved
    ders = ti.Matrix.zero(f64, nder + 1, p + 1)
    for r in ti.static(range(p + 1)):
        ders[0, r] = ndu[r, p]
    nd = ti.static(min(nder, p))
    for r in ti.static(range(p + 1)):
        a = ti.Matrix.zero(f64, 2, p + 1)
        a[0, 0] = 1.0
        for k in ti.static(range(1, nd + 1)):
            d = 0.0
            s1, s2 = ti.static((k - 1) % 2, k % 2)  # the rows swap at every order
            rk, pk = ti.static(r - k, p - k)
            if ti.static(r >= k):
                a[s2, 0] = a[s1, 0] / ndu[pk + 1, rk]
                d += a[s2, 0] * ndu[rk, pk]
            j1 = ti.static(1 if rk >= -1 else -rk)
            j2 = ti.static(k - 1 if r - 1 <= pk else p - r)
            for j in ti.static(range(j1, j2 + 1)):
                a[s2, j] = (a[s1, j] - a[s1, j - 1]) / ndu[pk + 1, rk + j]
                d += a[s2, j] * ndu[rk + j, pk]
            if ti.static(r <= pk):
                a[s2, k] = -a[s1, k - 1] / ndu[pk + 1, r]
                d += a[s2, k] * ndu[r, pk]
            ders[k, r] = d
    for k in ti.static(range(1, nd + 1)):
        for r in ti.static(range(p + 1)):
            ders[k, r] *= ti.static(float(perm(p, k)))  # p (p - 1) ... (p - k + 1), exact
    return ders


@ti.func
def _surface(pw: ti.template(), ku: ti.template(), kv: ti.template(), nu, nv, u, v,
             pu: ti.template(), pv: ti.template(), order: ti.template()):
    """((order + 1)(order + 2) / 2, 3) ``S, S_u, S_v[, S_uu, S_uv, S_vv]`` at (u, v) as the numpy path."""
    su = _span(ku, pu, nu, u)
    sv = _span(kv, pv, nv, v)
    Nu = _basis(ku, pu, su, u, order)
    Nv = _basis(kv, pv, sv, v, order)
    base = (su - pu) * nv + (sv - pv)
    # T[l * (pu + 1) + a] = sum_b Nv[l, b] Pw[iu_a, iv_b]
    T = ti.Matrix.zero(f64, (order + 1) * (pu + 1), 4)
    for a in ti.static(range(pu + 1)):
        for b in ti.static(range(pv + 1)):
            row = base + a * nv + b
            for l in ti.static(range(order + 1)):
                for c in ti.static(range(4)):
                    term = Nv[l, b] * pw[row, c]
                    if ti.static(b == 0):
                        T[l * (pu + 1) + a, c] = term
                    else:
                        T[l * (pu + 1) + a, c] += term
    # A[(k, l)] = sum_a Nu[k, a] T[l][a], rows in the order of _index
    A = ti.Matrix.zero(f64, ti.static(_count(order)), 4)
    for l in ti.static(range(order + 1)):
        for k in ti.static(range(order + 1 - l)):
            for c in ti.static(range(4)):
                acc = Nu[k, 0] * T[l * (pu + 1), c]
                for a in ti.static(range(1, pu + 1)):
                    acc += Nu[k, a] * T[l * (pu + 1) + a, c]
                A[ti.static(_index(k, l)), c] = acc
    S = ti.Matrix.zero(f64, ti.static(_count(order)), 3)
    for k in ti.static(range(order + 1)):
        for l in ti.static(range(order + 1 - k)):
            for c in ti.static(range(3)):
                val = A[ti.static(_index(k, l)), c]
                for j in ti.static(range(1, l + 1)):
                    val -= (ti.static(float(comb(l, j))) * A[ti.static(_index(0, j)), 3]
                            * S[ti.static(_index(k, l - j)), c])
                for i in ti.static(range(1, k + 1)):
                    val -= (ti.static(float(comb(k, i))) * A[ti.static(_index(i, 0)), 3]
                            * S[ti.static(_index(k - i, l)), c])
                    for j in ti.static(range(1, l + 1)):
                        val -= (ti.static(float(comb(k, i) * comb(l, j))) * A[ti.static(_index(i, j)), 3]
                                * S[ti.static(_index(k - i, l - j)), c])
                S[ti.static(_index(k, l)), c] = val / A[ti.static(_index(0, 0)), 3]
    return S


def _count(order: int) -> int:
    return (order + 1) * (order + 2) // 2


def _index(k: int, l: int) -> int:
    """Row of d^(k+l) S / du^k dv^l: S, S_u, S_v, S_uu, S_uv, S_vv."""
    return {(0, 0): 0, (1, 0): 1, (0, 1): 2, (2, 0): 3, (1, 1): 4, (0, 2): 5}[k, l]


@ti.func
def _dot3(a, b):
    """``einsum("ij,ij->i")`` over 3 columns: numpy sums (a0 b0 + a2 b2) + a1 b1."""
    return (a[0] * b[0] + a[2] * b[2]) + a[1] * b[1]


@ti.func
def _norm3(a):
    """``np.linalg.norm(axis=1)`` over 3 columns."""
    return ti.sqrt((a[0] * a[0] + a[1] * a[1]) + a[2] * a[2])


@ti.func
def _row(S: ti.template(), i: ti.template()):
    return ti.Vector([S[i, 0], S[i, 1], S[i, 2]], dt=f64)


@ti.func
def _rint(x):
    """Round half to even (``np.round``)."""
    r = ti.floor(x)
    frac = x - r
    if frac > 0.5 or (frac == 0.5 and ti.floor(0.5 * r) * 2.0 != r):
        r += 1.0
    return r


@ti.func
def _wrappable(p, lo, width, periodic):
    """Whether :func:`_project` reproduces ``np.mod`` for ``p``: ``p - lo`` within (-width, 2 width)."""
    a = p - lo
    return periodic == 0 or (a > -width and a < 2.0 * width)


@ti.func
def _project(p, lo, hi, width, periodic):
    """One parameter brought into [lo, hi] (clamped, or wrapped where closed), as ``_ParamBox.project``.

    Wrapping is ``lo + np.mod(p - lo, width)`` for ``p - lo`` in (-width, 2 width) (:func:`_wrappable`),
    where C's ``fmod`` is ``a``, or ``a - width`` exactly, and numpy adds the divisor to a negative one.
    """
    out = ti.min(ti.max(p, lo), hi)
    if periodic != 0:
        a = p - lo
        m = a
        if a >= width:
            m = a - width
        elif a < 0.0:
            m = a + width
        if m == 0.0:
            m = 0.0  # numpy gives a zero remainder the divisor's sign
        out = lo + m
        if p == hi:
            out = p
    return out


@ti.func
def _pdiff(a, b, width, periodic):
    """Shortest parameter difference ``a - b`` (``_ParamBox.diff``)."""
    d = a - b
    if periodic != 0:
        d = d - width * _rint(d / width)
    return d


#: the escape's candidates: 4 steps of the other parameter towards the centre, 17 of the degenerate one
ESCAPE_CANDIDATES = 68


@ti.func
def _escape_candidate(e, deg, x0, x1, lo0, lo1, hi0, hi1):
    """Candidate e (0 ... 67) of surface._escape at a pole of x = (x0, x1): the other parameter moved
    1e-2, 1e-4, 1e-6, 1e-8 of the way to the domain centre (level e // 17), the degenerate one (axis deg)
    at e % 17 sixteenths across the domain."""
    level = e // 17
    t = ti.select(level == 0, 1e-2, ti.select(level == 1, 1e-4, ti.select(level == 2, 1e-6, 1e-8)))
    s = ti.cast(e % 17, f64) * 0.0625  # np.linspace(0, 1, 17), exact
    c0 = (lo0 + hi0) / 2.0
    c1 = (lo1 + hi1) / 2.0
    q0, q1 = 0.0, 0.0
    if deg == 0:
        q0 = lo0 + (hi0 - lo0) * s
        q1 = x1 + t * (c1 - x1)
    else:
        q0 = x0 + t * (c0 - x0)
        q1 = lo1 + (hi1 - lo1) * s
    return q0, q1


@ti.kernel
def _newton_kernel(pw: _F2, ku: _F1, kv: _F1, nu: i32, nv: i32, box: _F1, X: _F2, x: _F2, status: _I1,
                   max_iter: i32, pu: ti.template(), pv: ti.template()):
    lo0, lo1, hi0, hi1 = box[0], box[1], box[2], box[3]
    w0, w1 = hi0 - lo0, hi1 - lo1
    per0, per1 = ti.cast(box[4], i32), ti.cast(box[5], i32)
    half0, half1 = 0.5 * w0, 0.5 * w1
    for i in range(X.shape[0]):
        Xi = ti.Vector([X[i, 0], X[i, 1], X[i, 2]], dt=f64)
        st = DONE
        x0, x1 = x[i, 0], x[i, 1]
        it = 0
        if _wrappable(x0, lo0, w0, per0) and _wrappable(x1, lo1, w1, per1):
            x0 = _project(x0, lo0, hi0, w0, per0)
            x1 = _project(x1, lo1, hi1, w1, per1)
        else:  # a start far outside a closed direction: the numpy path wraps it
            st = 0
            it = max_iter
        # one loop, one evaluation per pass (the kernel compiles the surface once): a pass at the
        # iterate x takes the Newton step, a pass at a trial point q accepts it or halves the step;
        # derivatives at an accepted trial are those of the next iterate
        q0, q1 = x0, x1
        trial = False
        f, noise, g0, g1, d0, d1, t, xmax = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0
        h = 0
        # the escape from a pole (surface._escape): candidate e = 17 L + j of ESCAPE_CANDIDATES, one per pass
        esc, deg = -1, 0
        best_f, best0, best1, lvl_f, lvl0, lvl1 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        while it < max_iter:
            D = _surface(pw, ku, kv, nu, nv, q0, q1, pu, pv, 2)
            search = False  # whether a trial point q is next
            if esc >= 0:
                rc = _row(D, 0) - Xi
                fc = _dot3(rc, rc)
                if esc % 17 == 0 or fc < lvl_f:  # the first smallest of the level (argmin)
                    lvl_f, lvl0, lvl1 = fc, q0, q1
                if esc % 17 == 16 and lvl_f < best_f:
                    best_f, best0, best1 = lvl_f, lvl0, lvl1
                esc += 1
                if esc == ESCAPE_CANDIDATES:
                    if not best_f < f - noise:  # no candidate lowers f: the point stays where it is
                        break
                    moved = ti.max(ti.abs(_pdiff(best0, x0, w0, per0)) / w0,
                                   ti.abs(_pdiff(best1, x1, w1, per1)) / w1)
                    x0, x1 = best0, best1
                    q0, q1 = x0, x1
                    it += 1
                    esc = -1
                    if moved <= 1e-13:
                        break
                else:
                    q0, q1 = _escape_candidate(esc, deg, x0, x1, lo0, lo1, hi0, hi1)
            elif not trial:
                S, Su, Sv = _row(D, 0), _row(D, 1), _row(D, 2)
                Suu, Suv, Svv = _row(D, 3), _row(D, 4), _row(D, 5)
                r = S - Xi
                f = _dot3(r, r)
                # rounding noise of f: lets a Newton step whose decrease f cannot resolve be taken
                noise = 1e-14 * (f + ti.sqrt(f) * (_norm3(S) + _norm3(Xi)))
                g0, g1 = _dot3(Su, r), _dot3(Sv, r)
                G0, G1, G2 = _dot3(Su, Su), _dot3(Su, Sv), _dot3(Sv, Sv)
                H0, H1, H2 = G0 + _dot3(Suu, r), G1 + _dot3(Suv, r), G2 + _dot3(Svv, r)
                fix0 = per0 == 0 and ((x0 <= lo0 and g0 > 0.0) or (x0 >= hi0 and g0 < 0.0))
                fix1 = per1 == 0 and ((x1 <= lo1 and g1 > 0.0) or (x1 >= hi1 and g1 < 0.0))
                full_pd = H0 > 0.0 and H0 * H2 - H1 * H1 > 1e-12 * (H0 * H0 + H2 * H2)
                n = ti.Vector([Su[1] * Sv[2] - Su[2] * Sv[1], Su[2] * Sv[0] - Su[0] * Sv[2],
                               Su[0] * Sv[1] - Su[1] * Sv[0]], dt=f64)
                nsu, nsv = _norm3(Su), _norm3(Sv)
                ref = ti.max(nsu, nsv)
                degenerate = _norm3(n) <= _DEGENERATE * (ref * ref)
                pd = full_pd
                if not degenerate:
                    if fix1 and not fix0:
                        pd = H0 > 0.0
                    elif fix0 and not fix1:
                        pd = H2 > 0.0
                Auu = ti.select(pd, H0, G0)
                Auv = ti.select(pd, H1, G1)
                Avv = ti.select(pd, H2, G2)
                mu = 1e-12 * (Auu + Avv) + 1e-300
                Auu, Avv = Auu + mu, Avv + mu
                d0, d1 = 0.0, 0.0
                if not fix0 and not fix1:
                    det = Auu * Avv - Auv * Auv
                    d0 = (-Avv * g0 + Auv * g1) / det
                    d1 = (Auv * g0 - Auu * g1) / det
                elif fix1 and not fix0:
                    d0 = -g0 / Auu
                elif fix0 and not fix1:
                    d1 = -g1 / Avv
                scale = ti.min(1.0, ti.min(half0 / ti.max(ti.abs(d0), 1e-300),
                                           half1 / ti.max(ti.abs(d1), 1e-300)))
                d0, d1 = d0 * scale, d1 * scale
                pole = ((fix0 and not fix1 and nsv <= _DEGENERATE * nsu)
                        or (fix1 and not fix0 and nsu <= _DEGENERATE * nsv))
                if ti.max(ti.abs(d0) / w0, ti.abs(d1) / w1) <= 1e-13 and not degenerate:  # converged
                    x0 = _project(x0 + d0, lo0, hi0, w0, per0)
                    x1 = _project(x1 + d1, lo1, hi1, w1, per1)
                    break
                if pole and degenerate:  # the escape, over the next ESCAPE_CANDIDATES passes
                    esc, deg = 0, ti.select(nsu < nsv, 0, 1)
                    best_f = f - noise
                    q0, q1 = _escape_candidate(0, deg, x0, x1, lo0, lo1, hi0, hi1)
                elif pole or not ti.max(ti.abs(d0), ti.abs(d1)) > 0.0:  # steepest descent: numpy
                    st = it
                    break
                else:
                    t, h = 1.0, 0
                    xmax = ti.max(ti.abs(x0), ti.abs(x1))
                    search = True
            else:  # Armijo test of the trial point along the projected path
                e0 = _pdiff(q0, x0, w0, per0)
                e1 = _pdiff(q1, x1, w1, per1)
                rt = _row(D, 0) - Xi
                ft = _dot3(rt, rt)
                slope = ti.min(g0 * e0 + g1 * e1, 0.0)
                allow = ti.select(t == 1.0, noise, 0.0)
                if ft <= f + allow + 1e-4 * slope and ti.max(ti.abs(e0), ti.abs(e1)) > 0.0:
                    moved = ti.max(ti.abs(_pdiff(q0, x0, w0, per0)) / w0, ti.abs(_pdiff(q1, x1, w1, per1)) / w1)
                    x0, x1 = q0, q1
                    it += 1
                    trial = False
                    if moved <= 1e-13:
                        break
                else:
                    t *= 0.5
                    h += 1
                    search = True
            if search:
                # the trial step no longer changes the parameters, or 40 halvings: steepest descent in numpy
                if h >= 40 or not ti.max(ti.abs(t * d0), ti.abs(t * d1)) > 1e-16 * xmax:
                    st = it
                    break
                q0 = _project(x0 + t * d0, lo0, hi0, w0, per0)
                q1 = _project(x1 + t * d1, lo1, hi1, w1, per1)
                trial = True
        x[i, 0] = x0
        x[i, 1] = x1
        status[i] = st


@ti.kernel
def _evaluate_kernel(pw: _F2, ku: _F1, kv: _F1, nu: i32, nv: i32, x: _F2, out: _F2, pu: ti.template(),
                     pv: ti.template()):
    for i in range(x.shape[0]):
        S = _surface(pw, ku, kv, nu, nv, x[i, 0], x[i, 1], pu, pv, 0)
        for c in ti.static(range(3)):
            out[i, c] = S[0, c]


def evaluate_kernel(pw: np.ndarray, knots: tuple, degrees: tuple, x: np.ndarray) -> np.ndarray:
    """(k, 3) surface points at parameters x (k, 2), as ``NurbsSurface.evaluate`` computes them (the same
    sums in the same order). pw (nu, nv, 4), knots (ku, kv), degrees (pu, pv) <= MAX_DEGREE as
    :func:`newton_closest_kernel`."""
    ensure_taichi()
    pu, pv = (int(d) for d in degrees)
    nu, nv = pw.shape[:2]
    out = np.empty((x.shape[0], 3), dtype=np.float64)
    if x.shape[0]:
        _evaluate_kernel(np.ascontiguousarray(pw.reshape(-1, 4), dtype=np.float64),
                         np.ascontiguousarray(knots[0], dtype=np.float64),
                         np.ascontiguousarray(knots[1], dtype=np.float64), int(nu), int(nv),
                         np.ascontiguousarray(x, dtype=np.float64), out, pu, pv)
    return out


def newton_closest_kernel(pw: np.ndarray, knots: tuple, degrees: tuple, box: np.ndarray, X: np.ndarray,
                          x: np.ndarray, max_iter: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Newton closest-point iterations for many points on one surface.

    pw (nu, nv, 4) homogeneous control net ``(w P, w)``; knots (ku, kv); degrees (pu, pv) <= MAX_DEGREE;
    box (6,) ``lo_u, lo_v, hi_u, hi_v, closed_u, closed_v``; X (k, 3) query points; x (k, 2) start
    parameters. Returns (parameters (k, 2), status (k,)): status :data:`DONE` where the kernel finished,
    else the iteration the point stopped at, its parameters those at the start of that iteration.
    """
    ensure_taichi()
    pu, pv = (int(d) for d in degrees)
    nu, nv = pw.shape[:2]
    out = np.ascontiguousarray(x, dtype=np.float64).copy()
    status = np.empty(X.shape[0], dtype=np.int32)
    if X.shape[0]:
        _newton_kernel(np.ascontiguousarray(pw.reshape(-1, 4), dtype=np.float64),
                       np.ascontiguousarray(knots[0], dtype=np.float64),
                       np.ascontiguousarray(knots[1], dtype=np.float64), int(nu), int(nv),
                       np.ascontiguousarray(box, dtype=np.float64), np.ascontiguousarray(X, dtype=np.float64),
                       out, status, int(max_iter), pu, pv)
    return out, status
