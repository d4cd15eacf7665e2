"""The body's surface as NURBS: the least-squares fit of the deformation map at the surface samples.

The mechanics moves the deformation map ``x(X) = Gamma(X) Pi q``; the control points q only feed it. Where
the error term ties the parts' surfaces to the map (the paper's ``blend``) the control points' surface is
close to the map's. With the ``kernel`` term nothing ties them: a motion of q that the blend of the parts'
fits cancels has almost neither mass nor stiffness, so any load that is not uniform (a contact) moves q along
it by a lot while the map barely moves. Measured on a 10 x 10 x 5 cm block resting on a slope: the map 0.74 mm
above the plane, the control points' surface 1.1 cm inside it.

So the surface a writer writes and a contact term touches is, per part, the NURBS surface that fits the map
best over the part's surface samples (area-weighted least squares), the prescribed control points kept::

    q_fit = R q,    R = I + C,    C_p = argmin_C sum_{s in p} a_s |J_s (q + C q) - Sq_s q|^2   (free rows of p)

It depends on q only through the map at the samples (``Sq q``) and the prescribed points, so motions the map
does not carry do not move it; at rest, and for any motion the map reproduces on a part's surface (rigid
motions, affine maps), it gives back q. Where a part's samples do not determine all its control points,
the correction is the least-norm one and the rest of q is kept. Written by hand: a block-diagonal
least-squares fit, a few dense solves per part.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def surface_fit_operator(J: sp.spmatrix, Sq: sp.spmatrix, areas: np.ndarray, sample_parts: np.ndarray,
                         part_offsets: np.ndarray, fixed: np.ndarray) -> sp.csr_matrix:
    """R (N, N) CSR: the control points ``R q`` of each part's area-weighted least-squares fit of the map.

    J, Sq:        (S, N) the control points' surface and the deformation map at the surface samples
    areas:        (S,) sample areas; sample_parts (S,) the part of each sample
    part_offsets: (P + 1,) each part's first control point (part p owns ``part_offsets[p]:part_offsets[p+1]``)
    fixed:        (c,) prescribed control points: their rows of R are the identity's
    """
    J, Sq = sp.csr_matrix(J), sp.csr_matrix(Sq)
    N = J.shape[1]
    free = np.ones(N, dtype=bool)
    free[np.asarray(fixed, dtype=np.int64)] = False
    D = sp.csr_matrix(Sq - J)
    order = np.argsort(sample_parts, kind="stable")
    bounds = np.searchsorted(sample_parts[order], np.arange(len(part_offsets)))
    rows, cols, vals = [], [], []
    for p in range(len(part_offsets) - 1):
        s = order[bounds[p]:bounds[p + 1]]
        c = np.arange(part_offsets[p], part_offsets[p + 1])
        c = c[free[c]]
        if s.size == 0 or c.size == 0:
            continue
        w = np.sqrt(areas[s])
        Dp = sp.csr_matrix(sp.diags(w) @ D[s])
        used = np.unique(Dp.indices)  # the columns (control points) the part's mismatch depends on
        if used.size == 0:
            continue
        A = w[:, None] * J[s][:, c].toarray()
        Cp = np.linalg.lstsq(A, Dp[:, used].toarray(), rcond=None)[0]  # (|c|, |used|)
        r, k = np.nonzero(Cp)
        rows.append(c[r])
        cols.append(used[k])
        vals.append(Cp[r, k])
    if not rows:
        return sp.identity(N, format="csr")
    C = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(N, N))
    return sp.csr_matrix(sp.identity(N, format="csr") + C)
