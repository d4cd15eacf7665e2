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
    Constructing precomputes the groups and their dense operators (constant).
    """

    def __init__(self, Dq: sp.csr_matrix, free: np.ndarray):
        Dq = sp.csr_matrix(Dq)
        N = Dq.shape[1]
        k = Dq.shape[0] // 3
        self.k, self.N = k, N
        self.free = np.asarray(free, dtype=np.int64)
        self.n = int(self.free.size)
        local = np.full(N, -1, dtype=np.int64)
        local[self.free] = np.arange(self.n)
        # per point: the free control points its F depends on
        S = (abs(Dq[:k]) + abs(Dq[k:2 * k]) + abs(Dq[2 * k:])).tocsr()
        S.sort_indices()
        keys: dict[bytes, list[int]] = {}
        for i in range(k):
            cols = local[S.indices[S.indptr[i]:S.indptr[i + 1]]]
            cols = cols[cols >= 0]
            if cols.size:
                keys.setdefault(cols.tobytes(), []).append(i)
        D3 = [sp.csr_matrix(Dq[d * k:(d + 1) * k][:, self.free]) for d in range(3)]
        self.groups = []
        for key, pts in keys.items():
            cols = np.frombuffer(key, dtype=np.int64).copy()
            pts = np.asarray(pts, dtype=np.int64)
            g = np.stack([D3[d][pts][:, cols].toarray() for d in range(3)], axis=1)  # (m, 3, s)
            self.groups.append((pts, cols, np.ascontiguousarray(g)))
        self.flops = int(sum(36 * len(p) * len(c) ** 2 for p, c, _ in self.groups))

    @property
    def n_groups(self) -> int:
        return len(self.groups)

    def _pair_blocks(self, A: np.ndarray) -> np.ndarray:
        """(6, n * n) the flattened (n, n) blocks ``K^{ce}`` for the six pairs ``c <= e`` (see the module docs).

        The groups' (s, s) blocks are gathered and summed into place by one bincount per pair, in chunks of at
        most :data:`CHUNK_BYTES`: holding every group's blocks at once took sum_g 6 s_g^2 doubles (24 GB on a
        72-part model whose stencils reach a thousand control points); a small model is one chunk.
        """
        A5 = np.asarray(A, dtype=float).reshape(-1, 3, 3, 3, 3)
        ci = np.array([c for c, _ in _PAIRS])
        ei = np.array([e for _, e in _PAIRS])
        n = self.n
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

    def assemble_sparse(self, A: np.ndarray) -> sp.csr_matrix:
        """The same matrix as :meth:`assemble` in CSR form, (3n, 3n).

        Each pair's (n, n) block is summed densely (n^2 values at a time, not (3n)^2) and only its
        non-zeros are kept, so this is the sparse path's assembly for systems too large to hold
        densely but whose control points fit ``n^2`` doubles (see :data:`SPARSE_DENSE_BLOCK_LIMIT`).
        """
        n = self.n
        blocks = self._pair_blocks(A)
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
        blocks = self._pair_blocks(A).reshape(6, n, n)
        K = np.empty((n, 3, n, 3))
        for p, (c, e) in enumerate(_PAIRS):
            K[:, c, :, e] = blocks[p]
            if c != e:
                K[:, e, :, c] = blocks[p].T
        return K.reshape(3 * n, 3 * n)
