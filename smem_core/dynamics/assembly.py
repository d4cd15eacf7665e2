"""Fast assembly of the elastic stiffness ``K = sum_k v_k G_k^T dP/dF_k G_k`` as a dense matrix.

The deformation gradient at point k depends on the control points of a
*stencil*: every part with non-zero weight at the point and every part that
shares a deformation origin with one of those. The stencils are wide (about
70 control points per point on an 8-slab beam) and the assembled stiffness is
30-40 % full, so a general sparse product ``G^T B G`` spends its time on index
bookkeeping. Points with the same stencil form a *group*; within a group the
gradient operator is a dense (m, 3, s) array ``g`` (m points, the derivative
direction d, s control points), and since F's components share it
(``F[c, d] = sum_j g[d, j] Q[j, c]``)::

    K[(j, c), (l, e)] = sum_k sum_{d, f} g_k[d, j] A_k[c, d, e, f] g_k[f, l],   A_k = v_k dP/dF_k

which for the six pairs ``c <= e`` is one batched 3x3 product and one BLAS
matrix product per group, ``(s, 3m) @ (3m, 6s)``. The blocks ``K^{ce}`` are
added into dense (n, n) arrays over the free control points and interleaved
into the (3n, 3n) matrix once. ``K^{ec} = (K^{ce})^T`` because ``A`` is
symmetric.

Since the gradient operator is ``G Pi`` (G on the fits' n_z coefficients), the
same sums can run on G's coefficient stencils, ``H^{ce}`` (n_z, n_z), mapped once
to ``K^{ce} = Pi_f^T H^{ce} Pi_f``; where the fits have fewer coefficients than
the control points they read, that is far fewer products and block entries.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..timing import stage

_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
#: largest number of free control points n for which the sparse path sums each (n, n) pair block
#: densely (:meth:`StencilAssembler.assemble_sparse`, 8 n^2 bytes per block); above it the
#: elastic energy's general block-sparse product is used
SPARSE_DENSE_BLOCK_LIMIT = 6000


#: the most bytes of group blocks held before they are summed into place
CHUNK_BYTES = 256 * 2 ** 20


class StencilAssembler:
    """Dense stiffness over the free control points from per-point tangents.

    Dq: (3k, N) scalar gradient operator (row ``d k + i``: d/dX_d at point i);
    free: (n,) indices of the free control points (columns of the result, in this order).
    With ``Pi`` (n_z, N), the fits' operator, Dq is instead G (3k, n_z) on the fits' coefficients (the
    gradient operator is ``G Pi``): the groups are then those of the coefficient stencils, the blocks are
    summed over the n_z coefficients and mapped once, ``K^{ce} = Pi_f^T H^{ce} Pi_f`` with
    ``Pi_f = Pi[:, free]`` (on the 72-part creature a point's coefficient stencil is a third of its
    control-point stencil: 9 times fewer products). :meth:`cheaper` picks the cheaper of the two.
    Constructing precomputes the groups and their dense operators (constant).
    """

    def __init__(self, Dq: sp.csr_matrix, free: np.ndarray, Pi: sp.spmatrix | None = None):
        Dq = sp.csr_matrix(Dq)
        k = Dq.shape[0] // 3
        self.k = k
        self.free = np.asarray(free, dtype=np.int64)
        self.n = int(self.free.size)
        if Pi is None:
            self.N = Dq.shape[1]
            self.columns = self.free  # the groups' columns: the free control points
            self.Pi_free = None
        else:
            Pi = sp.csr_matrix(Pi, dtype=float)
            if Pi.shape[0] != Dq.shape[1]:
                raise ValueError(f"G has {Dq.shape[1]} columns but Pi {Pi.shape[0]} rows")
            self.N = Pi.shape[1]
            self.columns = np.arange(Dq.shape[1])  # every coefficient
            self.Pi_free = sp.csr_matrix(Pi[:, self.free])
            self._PiT_free = self.Pi_free.T.tocsr()
        self.groups = _groups(Dq, k, self.columns, Dq.shape[1])
        self.flops = int(sum(36 * len(p) * len(c) ** 2 for p, c, _ in self.groups))
        if self.Pi_free is not None:
            self.flops += 12 * self.Pi_free.nnz * (self.Pi_free.shape[0] + self.n)  # the six mappings

    @classmethod
    def cheaper(cls, G: sp.csr_matrix, Pi: sp.spmatrix, free: np.ndarray, Dq) -> "StencilAssembler":
        """The assembler on the coefficients (G, Pi) unless the one on the control points needs fewer
        products; ``Dq()`` gives ``G Pi`` (3k, N), formed only then. The control-point stencil of a point is
        the free control points its coefficients' rows of Pi reach."""
        on_coefficients = cls(G, free, Pi)
        reach = on_coefficients.Pi_free
        flops = 0
        for pts, cols, _ in on_coefficients.groups:
            s = np.unique(reach[cols].indices).size
            flops += 36 * len(pts) * s * s
        if flops < on_coefficients.flops:
            return cls(Dq(), free)
        return on_coefficients

    @property
    def n_groups(self) -> int:
        return len(self.groups)

    def _pair_blocks(self, A: np.ndarray) -> np.ndarray:
        """(6, C * C) the flattened (C, C) blocks ``K^{ce}`` (C = n) or ``H^{ce}`` (C = n_z, with Pi) for the six
        pairs ``c <= e`` (see the module docs).

        The groups' (s, s) blocks are gathered and summed into place by one bincount per pair, in chunks of at
        most :data:`CHUNK_BYTES`: holding every group's blocks at once took sum_g 6 s_g^2 doubles (24 GB on a
        72-part model whose stencils reach a thousand control points); a small model is one chunk.
        """
        A5 = np.asarray(A, dtype=float).reshape(-1, 3, 3, 3, 3)
        ci = np.array([c for c, _ in _PAIRS])
        ei = np.array([e for _, e in _PAIRS])
        n = self.columns.size
        out = np.zeros((6, n * n))
        pieces, targets, held = [], [], 0

        def flush():
            if pieces:
                vals, tg = np.concatenate(pieces, axis=1), np.concatenate(targets)
                for p in range(6):
                    out[p] += np.bincount(tg, weights=vals[p], minlength=n * n)
                pieces.clear()
                targets.clear()

        for pts, cols, g in self.groups:
            m, s = g.shape[0], g.shape[2]
            Ag = A5[pts][:, ci, :, ei, :]                      # (6, m, 3, 3): [p, k, d, f]
            T = np.matmul(Ag.transpose(1, 0, 2, 3).reshape(m, 18, 3), g)   # (m, 18, s): [k, (p, d), l]
            T = T.reshape(m, 6, 3, s).transpose(0, 2, 1, 3).reshape(3 * m, 6 * s)
            Kg = g.reshape(3 * m, s).T @ T                     # (s, 6 s): [j, (p, l)]
            pieces.append(Kg.reshape(s, 6, s).transpose(1, 0, 2).reshape(6, s * s))
            targets.append((cols[:, None] * n + cols[None, :]).reshape(-1))
            held += 7 * 8 * s * s  # six values and one target per entry
            if held > CHUNK_BYTES:
                flush()
                held = 0
        flush()
        return out

    def _free_blocks(self, A: np.ndarray) -> np.ndarray:
        """(6, n, n) the blocks ``K^{ce}`` over the free control points (mapped by ``Pi_f`` where the groups
        are on the coefficients)."""
        n = self.n
        if self.Pi_free is None:
            return self._pair_blocks(A).reshape(6, n, n)
        nz = self.columns.size
        H = self._pair_blocks(A).reshape(6, nz, nz)
        out = np.empty((6, n, n))
        for p in range(6):
            out[p] = np.asarray(self._PiT_free @ (self._PiT_free @ H[p]).T).T  # Pi_f^T H Pi_f
        return out

    def assemble_sparse(self, A: np.ndarray) -> sp.csr_matrix:
        """The same matrix as :meth:`assemble` in CSR form, (3n, 3n).

        Each pair's (n, n) block is summed densely (n^2 values at a time, not (3n)^2) and only its
        non-zeros are kept, so this is the sparse path's assembly for systems too large to hold
        densely but whose control points fit ``n^2`` doubles (see :data:`SPARSE_DENSE_BLOCK_LIMIT`).
        """
        n = self.n
        blocks = self._free_blocks(A).reshape(6, n * n)
        rows, cols, data = [], [], []
        for p, (c, e) in enumerate(_PAIRS):
            block = blocks[p]
            nz = np.flatnonzero(block)
            i, j = np.divmod(nz, n)
            rows.append(3 * i + c)
            cols.append(3 * j + e)
            data.append(block[nz])
            if c != e:
                rows.append(3 * j + e)
                cols.append(3 * i + c)
                data.append(block[nz])
        K = sp.coo_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(3 * n, 3 * n))
        return K.tocsr()

    @stage("hessian_assembly")
    def assemble(self, A: np.ndarray) -> np.ndarray:
        """(3n, 3n) dense ``sum_k G_k^T A_k G_k`` over the free control points' DOFs (interleaved x, y, z).

        A: (k, 9, 9) per-point tangents already multiplied by the volumes
        (``A[k, 3c + d, 3e + f]``).
        """
        n = self.n
        blocks = self._free_blocks(A)
        K = np.empty((n, 3, n, 3))
        for p, (c, e) in enumerate(_PAIRS):
            K[:, c, :, e] = blocks[p]
            if c != e:
                K[:, e, :, c] = blocks[p].T
        return K.reshape(3 * n, 3 * n)


#: rows per chunk in :func:`weighted_gram`
GRAM_CHUNK_ROWS = 2048


def weighted_gram(D: sp.csr_matrix, w: np.ndarray) -> sp.csr_matrix:
    """``D^T diag(w) D`` (C, C), CSR, for D (k, C) and w (k,): the fits' mass ``Gamma^T (rho v) Gamma``.

    Summed densely over chunks of :data:`GRAM_CHUNK_ROWS` rows, each on the columns it stores (one BLAS product
    per chunk); a general sparse product spent 11 s on the 87,192 rows of the 72-part creature (240 stored per
    row: 5e9 products), this 4 s. Where C is above :data:`SPARSE_DENSE_BLOCK_LIMIT` (a dense (C, C) would not
    fit), the sparse product. Entries no row couples stay structural zeros.
    """
    D = sp.csr_matrix(D)
    w = np.asarray(w, dtype=float)
    k, C = D.shape
    if C > SPARSE_DENSE_BLOCK_LIMIT:
        return sp.csr_matrix(D.T @ sp.diags(w) @ D)
    H = np.zeros(C * C)
    local = np.full(C, -1, dtype=np.int64)
    for r0 in range(0, k, GRAM_CHUNK_ROWS):
        B = D[r0:r0 + GRAM_CHUNK_ROWS]
        cols = np.unique(B.indices)
        local[cols] = np.arange(cols.size)
        Bd = sp.csr_matrix((B.data, local[B.indices], B.indptr), shape=(B.shape[0], cols.size)).toarray()
        H[(cols[:, None] * C + cols[None, :]).reshape(-1)] += (Bd.T @ (w[r0:r0 + B.shape[0], None] * Bd)).reshape(-1)
    return sp.csr_matrix(H.reshape(C, C))


#: points per chunk in :func:`_groups` (bounds its index arrays to a few times this many stencil entries)
GROUP_CHUNK_POINTS = 4096


def _groups(D: sp.csr_matrix, k: int, columns: np.ndarray, width: int) -> list:
    """``[(points, cols, g)]``: the points (m,) of D's rows whose stencil (the columns of ``columns`` (C,),
    of D's ``width``, that any of a point's rows ``d k + i`` stores non-zero; D has b k rows, b blocks) is
    ``cols`` (s,), local indices into ``columns`` in the order of D's columns, and g (m, b, s) their dense
    rows. Groups come in the order of their first point, each one's points ascending.

    Vectorised (a loop over the points took 12 s on the 87,192 points of the 72-part creature): a stencil
    is keyed by its size and two sums of random 64-bit labels of its columns; the points of one key are a
    group once every column of each is found in the group's stencil (equal sizes: equal sets). A key that two
    different stencils share, about one chance in 2^128 per pair, is caught there and new labels are drawn.
    """
    D = sp.csr_matrix(D)
    if not D.has_canonical_format:
        D = D.copy()
        D.sum_duplicates()
    blocks = D.shape[0] // k
    local = np.full(width, -1, dtype=np.int64)
    local[columns] = np.arange(columns.size)
    U = None  # the stencils: (k, width) pattern, the union over the blocks
    for b in range(blocks):
        lo, hi = D.indptr[b * k], D.indptr[(b + 1) * k]
        keep = (D.data[lo:hi] != 0) & (local[D.indices[lo:hi]] >= 0)
        B = sp.csr_matrix((keep.astype(float), D.indices[lo:hi], D.indptr[b * k:(b + 1) * k + 1] - lo),
                          shape=(k, width))
        if not keep.all():
            B = B.copy()  # not D's indices, which eliminate_zeros would rewrite
            B.eliminate_zeros()
        U = B if U is None else U + B
    U = sp.csr_matrix(U)
    U.sum_duplicates()
    size = np.diff(U.indptr).astype(np.int64)
    pts_has = np.flatnonzero(size > 0)
    if pts_has.size == 0:
        return []
    group, reps, gkey = _group_stencils(U, size, pts_has, width)
    s = size[reps]
    m = np.bincount(group[pts_has], minlength=reps.size)
    members = pts_has[np.argsort(group[pts_has], kind="stable")]  # by group, points ascending
    pstart = np.cumsum(m) - m
    within = np.zeros(k, dtype=np.int64)
    within[members] = np.arange(members.size) - np.repeat(pstart, m)
    gsize = m * blocks * s
    goff = np.cumsum(gsize) - gsize
    cstart = np.cumsum(s) - s
    flat = np.zeros(int(gsize.sum()))
    every = columns.size == width  # every column kept (the fits' coefficients)
    for b in range(blocks):
        for r0 in range(0, k, GROUP_CHUNK_POINTS):
            r1 = min(k, r0 + GROUP_CHUNK_POINTS)
            rows = np.arange(r0, r1)
            lo, hi = D.indptr[b * k + r0], D.indptr[b * k + r1]
            stored = np.diff(D.indptr[b * k + r0:b * k + r1 + 1])
            v, keep = D.data[lo:hi], D.data[lo:hi] != 0
            if not every:
                keep &= local[D.indices[lo:hi]] >= 0
            kept = stored if keep.all() else np.bincount(np.repeat(rows - r0, stored)[keep], minlength=r1 - r0)
            g = np.maximum(group[rows], 0)  # a row without a group keeps nothing
            base = goff[g] + (within[rows] * blocks + b) * s[g]  # where the row's dense row starts in flat
            if np.array_equal(kept, size[r0:r1]):
                # the row stores its whole stencil, in the stencil's order
                at = np.repeat(base - (np.cumsum(kept) - kept), kept) + np.arange(int(kept.sum()))
            else:
                # the column's place in the point's stencil: keys (row, column) ascend in both
                r, c = np.repeat(rows, stored)[keep], D.indices[lo:hi][keep]
                ukey = np.repeat(rows, size[r0:r1]) * width + U.indices[U.indptr[r0]:U.indptr[r1]]
                at = np.repeat(base, kept) + np.searchsorted(ukey, r * width + c) + U.indptr[r0] - U.indptr[r]
            flat[at] = v[keep]
    gcols = gkey % width
    out = []
    for j in range(reps.size):
        cols = local[gcols[cstart[j]:cstart[j] + s[j]]]
        out.append((members[pstart[j]:pstart[j] + m[j]], cols,
                    flat[goff[j]:goff[j] + gsize[j]].reshape(m[j], blocks, s[j])))
    return out


def _group_stencils(U: sp.csr_matrix, size: np.ndarray, pts_has: np.ndarray, width: int, seed: int = 0) -> tuple:
    """Points of equal stencils (the rows of the sorted pattern U (k, width) with ``size`` (k,) entries;
    ``pts_has``: the rows with any): ``(group (k,), reps (n_g,), gkey)``: each row's group (-1: none),
    numbered in the order of their first row ``reps``, and ``gkey`` the groups' stencils concatenated as
    sorted keys ``group * width + column``. See :func:`_groups` for the keys and the check."""
    k = size.size
    while True:
        labels = np.random.default_rng(seed).integers(-2 ** 63, 2 ** 63 - 1, size=(2, width), dtype=np.int64)
        sums = [np.add.reduceat(lab[U.indices], U.indptr[pts_has]) for lab in labels]  # wraps around: a hash
        _, first, inverse = np.unique(np.stack([size[pts_has], *sums], axis=1), axis=0, return_index=True,
                                      return_inverse=True)
        order = np.argsort(first, kind="stable")  # groups by first point
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        group = np.full(k, -1, dtype=np.int64)
        group[pts_has] = rank[np.asarray(inverse).reshape(-1)]
        reps = pts_has[first[order]]
        s = size[reps]
        starts = np.repeat(U.indptr[reps] - (np.cumsum(s) - s), s) + np.arange(int(s.sum()))
        gkey = np.repeat(np.arange(reps.size), s) * width + U.indices[starts]
        if _same_as_first(U, size, group, reps):
            return group, reps, gkey
        seed += 1


def _same_as_first(U: sp.csr_matrix, size: np.ndarray, group: np.ndarray, reps: np.ndarray) -> bool:
    """Whether every row of U with a group stores the same columns as its group's first row (``reps``);
    the rows of a group have the same ``size``."""
    k = U.shape[0]
    for r0 in range(0, k, GROUP_CHUNK_POINTS):
        r1 = min(k, r0 + GROUP_CHUNK_POINTS)
        n = size[r0:r1]
        lo = U.indptr[r0]
        first = U.indptr[reps[np.maximum(group[r0:r1], 0)]]  # rows without a group store nothing
        at = np.repeat(first - (U.indptr[r0:r1] - lo), n) + np.arange(int(n.sum()))
        if not np.array_equal(U.indices[at], U.indices[lo:U.indptr[r1]]):
            return False
    return True
