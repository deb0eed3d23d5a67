"""The inner solve of an outer iteration by one sparse direct solve (``solver="direct"``).

With the correspondences and the robust weights frozen, every residual of :mod:`fitting.losses`
is affine in the cage ``x [N, 3]``: a scan point's footpoint ``q_i = sum_a b_ia R_{t_ia}`` and a
refined vertex ``R_k`` are rows of ``R = S x`` (``S = plan.matrix()``). The outer iteration's
energy is therefore a quadratic whose minimiser is the solution of its normal equations

.. math::

    (T^T G T + \\mathrm{fair}\\, I_3 \\otimes L^T L)\\, \\mathrm{vec}(x)
        = T^T g + \\mathrm{fair}\\, (I_3 \\otimes L^T L)\\, \\mathrm{vec}(x_\\mathrm{ref}),
    \\qquad T = I_3 \\otimes S,

where ``G [3K, 3K]`` and ``g [3K]`` gather the rows at the refined vertices: a scan point adds
``h = w_plane n n^T + w_point I`` between the corners of its triangle (barycentric ``b``), a
refined vertex ``u = u_plane m m^T + u_point I`` on itself. The six distinct ``N x N`` blocks
``T^T G T`` are assembled as two weighted Gram matrices:

* scan points: ``C^T diag(h_cd) C`` with ``C = B S [M, N]`` (``B`` the barycentric rows), two
  blocks at a time as the real and imaginary parts of one complex product, the points split
  between the calling thread and the pool's (:mod:`fitting.threads`; scipy's sparse products
  release the GIL);
* refined vertices: ``S^T diag(u_cd) S`` for all six at once as one product ``P u`` with a fixed
  matrix ``P`` built per level, whose rows are the upper-triangle entries of ``S^T S`` and whose
  columns the refined vertices (``P[(i, j), k] = S[k, i] S[k, j]``).

On spot's 500-vertex cage (Loop x3, 20,000 points) this assembly takes about half the time of
six ``S^T G S`` products over the refined mesh's pattern, a quarter at 1000 vertices
(``benchmarks/bench_direct.py``). The
``3N x 3N`` system is factorised by CHOLMOD's supernodal Cholesky where the optional ``cholmod``
extra (CVXOPT) is installed, else by SuperLU (:data:`SPD_FACTOR`): :func:`spd_solve`. A level's
systems share one pattern (that of ``S^T S``, while the scan's products stay inside it):
:class:`LevelSystem` fills its lower triangle by one gather and keeps CHOLMOD's symbolic analysis
(at scale 0.84-0.91 s of CPU an iteration against 1.17-1.20 s, the same solution bit for bit).
This is the exact minimiser of what the Gauss-Newton solve with conjugate gradients approaches in
several steps, on the host, with no program to trace or compile.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import SolverError
from .threads import pool

#: SuperLU told the matrix is symmetric positive definite: no pivoting, a symmetric order.
SPD_FACTOR = dict(diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))

#: Systems of at least this many unknowns are factorised in :class:`FillOrder`'s METIS order,
#: smaller ones in SuperLU's own minimum-degree order of ``A^T + A`` (``bench_direct.py``: 0.56-0.70x
#: the time at 15k unknowns, 1.0x at 1.5k, 0.85-1.2x at 3k).
METIS_FROM = 10_000


class FillOrder:
    """The fill-reducing order of a level's ``3N x 3N`` systems (unknown ``c * N + vertex``),
    found for the first matrix and kept (a level's patterns hardly change between iterations):
    for :data:`METIS_FROM` unknowns or more, METIS's nested dissection of the vertex graph with
    each vertex's three unknowns side by side; ``None`` below (SuperLU's own order)."""

    def __init__(self):
        self.perm = None  # [3N]: the unknown taken k-th
        self.size = None  # the systems' size it was found for

    def __call__(self, matrix: sp.spmatrix) -> np.ndarray | None:
        return self.of_graph(matrix.shape[0], lambda: _vertex_graph(matrix))

    def of_graph(self, size: int, graph) -> np.ndarray | None:
        """The order of a ``size x size`` system whose vertex graph (csr ``[N, N]``, sorted, no
        diagonal) ``graph()`` makes, called only when an order is to be found."""
        if size != self.size:  # the first matrix (a system of another size: found anew)
            self.size, self.perm = size, None
            if self.size >= METIS_FROM:
                import pymetis

                graph = graph()
                adjacency = pymetis.CSRAdjacency(graph.indptr.astype(np.int32), graph.indices.astype(np.int32))
                vertex = np.asarray(pymetis.nested_dissection(adjacency)[0], dtype=np.int64)
                self.perm = (np.arange(3)[None, :] * (size // 3) + vertex[:, None]).ravel()
        return self.perm


def _vertex_graph(matrix: sp.spmatrix) -> sp.csr_matrix:
    """``[N, N]``: vertices ``i != j`` joined where an entry ``(c N + i, d N + j)`` of the
    ``3N x 3N`` matrix is stored."""
    n = matrix.shape[0] // 3
    coo = sp.coo_matrix(matrix)
    graph = sp.csr_matrix((np.ones(coo.nnz), (coo.row % n, coo.col % n)), shape=(n, n))
    graph.setdiag(0)
    graph.eliminate_zeros()
    return graph


#: Entries of :class:`FixedGrams`'s matrix made at a time (bounds its temporaries).
_CHUNK = 1 << 21

#: The six distinct entries ``(c, d)``, ``c <= d``, of a symmetric 3 x 3 weight, in block order.
PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


#: :func:`_slot_lookup` uses a table of each row's column span up to this many entries per
#: entry of the pattern (the scale run's: 15), else a binary search.
_SPAN_TABLE_MAX = 64


def _slot_lookup(pattern: sp.csr_matrix, keys: np.ndarray, *, checked: bool = False):
    """``f(i, j) -> [R]`` the storage positions of the entries ``(i, j)`` of the sorted csr
    ``pattern`` whose ``row * N + column`` are ``keys``: a table over each row's span of
    columns (one gather; 0.2x a binary search's time at scale) where it is small, else
    ``searchsorted``. ``checked``: ``(i, j)`` may lie outside the pattern, where the position is
    that of another entry or out of range (``-1`` or ``len(keys)``): the caller compares keys."""
    n = pattern.shape[1]
    filled = np.diff(pattern.indptr) > 0
    lo = np.zeros(pattern.shape[0], dtype=np.int64)
    hi = np.full(pattern.shape[0], -1, dtype=np.int64)
    starts = pattern.indptr[:-1][filled]
    lo[filled] = np.minimum.reduceat(pattern.indices, starts)
    hi[filled] = np.maximum.reduceat(pattern.indices, starts)
    offset = np.concatenate([[0], np.cumsum(hi - lo + 1)])
    if offset[-1] > _SPAN_TABLE_MAX * max(len(keys), 1):
        return lambda i, j: np.searchsorted(keys, i.astype(np.int64) * n + j)
    rows_of = np.repeat(np.arange(pattern.shape[0], dtype=np.int64), np.diff(pattern.indptr))
    table = np.full(offset[-1], -1, dtype=np.int64 if len(keys) >= 2**31 else np.int32)
    table[offset[rows_of] - lo[rows_of] + pattern.indices] = np.arange(len(keys))
    start = offset[:-1] - lo
    if checked:
        return lambda i, j: table[np.clip(start[i] + j, 0, len(table) - 1)]
    return lambda i, j: table[start[i] + j]


class DirectSolver:
    """The normal equations of one level's outer iterations (module docstring).

    Built once per level from a :class:`fitting.solve.Problem`: ``S``, the fairness matrix and
    the refined vertices' :class:`FixedGrams`, so that an iteration pays for its scan points'
    products, one ``P u`` and the factorisation.
    """

    def __init__(self, problem):
        self.points = problem.points
        self.s = problem.s  # [K, N], the plan's storage order (the products below sum in row order)
        self.lap = problem.lap_t_lap
        self.refined = FixedGrams(self.s)
        self.order = FillOrder()
        self.system = LevelSystem(self.refined.pattern, self.lap)

    def minimiser(self, c: dict, weights) -> np.ndarray:
        """``x [N, 3]`` minimising the frozen energy of correspondences ``c`` (from
        :func:`fitting.solve.correspondences`) with :class:`fitting.solve.RowWeights` ``weights``.

        Raises:
            SolverError: the normal equations are singular (no scan rows, no fairness).
        """
        k, n = self.s.shape
        m = len(c["bary"])
        h = symmetric_weights(weights.w_plane, weights.w_point, c["normal"])  # [M, 6]
        rows = sp.csr_matrix((c["bary"].ravel(), c["tri"].ravel(), np.arange(0, 3 * m + 1, 3)), shape=(m, k))
        rows = (rows @ self.s).tocsr()  # C [M, N]
        scan_rhs = rows.T @ _apply(h, self.points)
        # The scan's products make the largest temporaries (half on the pool's thread, whose heap
        # keeps its size): the refined vertices' [K, 6] arrays are made after them, rows freed first.
        totals = _complex_totals(rows, h)
        del rows, h
        u = symmetric_weights(weights.u_plane, weights.u_point, c["near_normal"])  # [K, 6]
        rhs = (scan_rhs + self.s.T @ _apply(u, c["near"]) + weights.fair * (self.lap @ weights.x_ref)).T.ravel()
        values = self.system.values(totals, self.refined.values(u), weights.fair)
        if values is None:  # the scan's products left the level's pattern: the general assembly
            grams = [a + b for a, b in zip(_split(totals), self.refined(u))]
            h_mat = block_matrix(grams, weights.fair * self.lap)
            ridge = 1e-12 * max(float(h_mat.diagonal().mean()), 1e-300)
            x = spd_solve(h_mat + sp.diags(np.full(3 * n, ridge), format="csc"), rhs, self.order)
        else:
            del totals, u  # before the factorisation's own memory (its first one the largest)
            x = self.system.solve(values, rhs, self.order)
        return x.reshape(3, n).T


class LevelSystem:
    """The pattern of a level's ``3N x 3N`` normal equations, fixed while the scan's products stay
    inside it (they do at scale: the pattern of ``S^T S``, with the fairness and the diagonal): its
    lower triangle in CSC order (what CHOLMOD factorises) is filled each iteration by one gather
    from the six blocks' values on the ``N x N`` pattern, and CHOLMOD's symbolic analysis is kept.
    The values, sums and ridge are those of :func:`block_matrix` and :func:`spd_solve`'s matrix,
    in the same order: CHOLMOD's solution to the last bit (SuperLU's to about 1e-14: its own
    minimum-degree order follows the storage order)."""

    def __init__(self, pattern: sp.csr_matrix, lap: sp.csr_matrix):
        n = pattern.shape[0]
        union = (_ones(pattern) + _ones(lap) + sp.identity(n, format="csr")).tocsr()
        union.sort_indices()
        self.n = n
        self.keys = _keys(union)  # [U] sorted: row * N + column
        self.slot_of = _slot_lookup(union, self.keys, checked=True)
        self.of_refined = np.searchsorted(self.keys, _keys(pattern))  # FixedGrams' entries -> U
        self.lap = np.zeros(len(self.keys))
        self.lap[np.searchsorted(self.keys, _keys(lap))] = lap.data
        rows_of = self.keys // n
        cols_of = self.keys % n
        transposed = np.searchsorted(self.keys, cols_of * n + rows_of)  # the entry (j, i) of (i, j)
        # Lower triangle of [3N, 3N]: column c * N + j, row d * N + i (d >= c). A diagonal block
        # takes its (i >= j) entry at (i, j); block (d > c) is G_cd transposed: G_cd at (j, i).
        cols, rows, source, diag_block = [], [], [], []
        for c in range(3):
            for d in range(c, 3):
                pair = PAIRS.index((c, d))
                if d == c:
                    at = np.flatnonzero(cols_of >= rows_of)  # (j, i), i >= j: the entry (i, j) of G_cc
                    src = transposed[at]
                else:
                    at = np.arange(len(self.keys))
                    src = at
                cols.append(c * n + rows_of[at])
                rows.append(d * n + cols_of[at])
                source.append(src * 6 + pair)
                diag_block.append(np.full(len(at), d == c))
        cols, rows = np.concatenate(cols), np.concatenate(rows)
        order = np.lexsort((rows, cols))
        self.rows = rows[order]
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=3 * n))])
        self.source = np.concatenate(source)[order]  # into the [U, 6] values, flattened
        self.lap_at = np.flatnonzero(np.concatenate(diag_block)[order])
        self.lap_of = self.source[self.lap_at] // 6
        self.diagonal = self.indptr[:-1]  # each column's first entry: its diagonal
        self.factor = None

    def values(self, totals: list, refined: np.ndarray, fair: float) -> np.ndarray | None:
        """``[nnz]`` the lower triangle's values from the scan's products ``totals`` (three complex
        ``[N, N]`` csr: :func:`_complex_totals`), the refined vertices' ``[P, 6]`` values on
        :class:`FixedGrams`' pattern and the fairness weight, the ridge added; ``None`` where a
        product has an entry outside the pattern."""
        blocks = np.zeros((len(self.keys), 6))
        for j, total in enumerate(totals):
            rows = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(total.indptr))
            at = np.minimum(self.slot_of(rows, total.indices), len(self.keys) - 1)
            if not np.array_equal(self.keys[at], rows * self.n + total.indices):
                return None
            blocks[at, 2 * j] = total.data.real
            blocks[at, 2 * j + 1] = total.data.imag
        for j in range(6):  # a column at a time: 0.7x the time of blocks[of_refined] += refined
            blocks[:, j][self.of_refined] += refined[:, j]
        out = blocks.ravel()[self.source]
        out[self.lap_at] += fair * self.lap[self.lap_of]
        ridge = 1e-12 * max(float(out[self.diagonal].mean()), 1e-300)
        out[self.diagonal] += ridge
        return out

    def graph(self, values: np.ndarray) -> sp.csr_matrix:
        """The vertex graph of :meth:`matrix` ``(values)`` (as :class:`FillOrder` reads it: the
        pairs with a nonzero entry in some block, not their values), from the ``N x N`` pattern
        without making the ``3N x 3N`` matrix."""
        n = self.n
        alive = np.zeros(len(self.keys), dtype=bool)
        alive[self.source[values != 0] // 6] = True  # a block's (i, j) entry, or its (j, i) one
        keys = self.keys[alive]
        pairs = np.unique(np.concatenate([keys, (keys % n) * n + keys // n]))
        rows, cols = np.divmod(pairs, n)
        off = rows != cols
        indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[off], minlength=n))])
        return sp.csr_matrix((np.ones(int(off.sum())), cols[off], indptr), shape=(n, n))

    def matrix(self, values: np.ndarray) -> sp.csc_matrix:
        """The whole symmetric ``[3N, 3N]`` matrix of lower-triangle ``values``."""
        size = 3 * self.n
        lower = sp.csc_matrix((values, self.rows, self.indptr), shape=(size, size))
        return (lower + sp.tril(lower, -1, format="csc").T).tocsc()

    def solve(self, values: np.ndarray, rhs: np.ndarray, order: FillOrder) -> np.ndarray:
        """:func:`spd_solve` of the matrix of ``values``, CHOLMOD's symbolic analysis kept."""
        perm = order.of_graph(3 * self.n, lambda: self.graph(values))
        x = None
        if factorisation() == "cholmod":
            x = self._cholmod(values, rhs, perm)
        if x is None:
            x = _superlu_solve(self.matrix(values), rhs, perm)
        if not np.all(np.isfinite(x)):
            raise SolverError("the direct solve failed: its normal equations are singular")
        return x

    def _cholmod(self, values, rhs, perm) -> np.ndarray | None:
        from cvxopt import cholmod, spmatrix
        from cvxopt import matrix as dense

        if self.factor is None:
            size = 3 * self.n
            cols = np.repeat(np.arange(size), np.diff(self.indptr))
            self.a = spmatrix(values, self.rows.astype(np.int64), cols, (size, size))
        else:
            self.a.V = dense(values)
        try:
            if self.factor is None:
                if perm is None:
                    self.factor = cholmod.symbolic(self.a, uplo="L")
                else:
                    self.factor = cholmod.symbolic(self.a, p=dense(np.asarray(perm, dtype=np.int64)), uplo="L")
            cholmod.numeric(self.a, self.factor)
        except ArithmeticError:
            self.factor = None
            return None
        x = dense(np.asarray(rhs, dtype=np.float64))
        cholmod.solve(self.factor, x)
        return np.asarray(x).ravel()


def _ones(m: sp.spmatrix) -> sp.csr_matrix:
    m = sp.csr_matrix(m)
    return sp.csr_matrix((np.ones(m.nnz), m.indices, m.indptr), shape=m.shape)


def _keys(m: sp.csr_matrix) -> np.ndarray:
    """``[nnz]`` ``row * N + column`` of a csr matrix's entries, in storage order."""
    rows = np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))
    return rows * m.shape[1] + m.indices


def spd_solve(matrix: sp.spmatrix, rhs: np.ndarray, order: FillOrder) -> np.ndarray:
    """``matrix^-1 rhs`` of a symmetric positive definite ``3N x 3N`` sparse matrix, in the
    fill-reducing ``order``: a supernodal Cholesky factorisation (CHOLMOD) where the optional
    ``cholmod`` extra is installed (:func:`factorisation`), else SuperLU (:data:`SPD_FACTOR`).
    A matrix CHOLMOD finds not positive definite to working precision goes to SuperLU.

    Raises:
        SolverError: the factorisation failed or gave non-finite values (a singular matrix).
    """
    perm = order(matrix)
    x = None
    if factorisation() == "cholmod":
        x = _cholmod_solve(matrix, rhs, perm)
    if x is None:
        x = _superlu_solve(matrix, rhs, perm)
    if not np.all(np.isfinite(x)):
        raise SolverError("the direct solve failed: its normal equations are singular")
    return x


def factorisation() -> str:
    """``"cholmod"`` when CVXOPT's CHOLMOD can be imported (the ``cholmod`` extra: GPL-licensed
    SuiteSparse code, so not a required dependency), else ``"superlu"`` (scipy). Factorising the
    scale run's 15k-unknown system: 0.43 s against SuperLU's 1.19 s (``benchmarks/bench_direct.py``)."""
    try:
        import cvxopt.cholmod  # noqa: F401
    except ImportError:
        return "superlu"
    return "cholmod"


def _cholmod_solve(matrix, rhs, perm) -> np.ndarray | None:
    """CHOLMOD's ``L L^T`` of ``matrix``'s lower triangle (in ``perm``, else its own AMD order);
    ``None`` where it finds the matrix not positive definite."""
    from cvxopt import cholmod, spmatrix
    from cvxopt import matrix as dense

    lower = sp.tril(sp.csc_matrix(matrix), format="csc")
    n = lower.shape[0]
    cols = np.repeat(np.arange(n), np.diff(lower.indptr))
    a = spmatrix(lower.data, lower.indices.astype(np.int64), cols, (n, n))
    x = dense(np.asarray(rhs, dtype=np.float64))
    try:
        if perm is None:
            factor = cholmod.symbolic(a, uplo="L")
        else:
            factor = cholmod.symbolic(a, p=dense(np.asarray(perm, dtype=np.int64)), uplo="L")
        cholmod.numeric(a, factor)
    except ArithmeticError:
        return None
    cholmod.solve(factor, x)
    return np.asarray(x).ravel()


def _superlu_solve(matrix, rhs, perm) -> np.ndarray:
    try:
        if perm is None:
            return spla.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", **SPD_FACTOR).solve(rhs)
        x = np.empty_like(rhs)
        permuted = sp.csc_matrix(matrix)[perm][:, perm].tocsc()
        x[perm] = spla.splu(permuted, permc_spec="NATURAL", **SPD_FACTOR).solve(rhs[perm])
        return x
    except RuntimeError as err:  # SuperLU: "Factor is exactly singular"
        raise SolverError(f"the direct solve failed: {err}") from None


def block_matrix(grams: list, diagonal=None) -> sp.csc_matrix:
    """``[3N, 3N]`` (unknown ``c * N + vertex``) from the six :data:`PAIRS` blocks ``[N, N]``,
    ``diagonal`` (an ``[N, N]`` matrix, if given) added to the three diagonal ones."""
    blocks = [[None] * 3 for _ in range(3)]
    for block, (ci, di) in zip(grams, PAIRS):
        blocks[ci][di] = block + diagonal if ci == di and diagonal is not None else block
        if ci != di:
            blocks[di][ci] = block.T
    return sp.bmat(blocks, format="csc")


def symmetric_weights(plane: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``[R, 6]``: the :data:`PAIRS` entries of ``plane n n^T + point I`` for rows ``R``."""
    out = np.empty((len(plane), 6))
    for j, (ci, di) in enumerate(PAIRS):
        out[:, j] = plane * normal[:, ci] * normal[:, di] + (point if ci == di else 0.0)
    return out


def _apply(w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``[R, 3]``: the symmetric weights ``w [R, 6]`` (:data:`PAIRS`) times vectors ``v [R, 3]``,
    each entry ``(w_c0 v_0 + w_c2 v_2) + w_c1 v_1``: the sums of ``np.einsum("rcd,rd->rc")`` of
    the full ``[R, 3, 3]`` weights on x86-64 (its SIMD dot product of three: lanes 0 and 2 added
    first; checked to the last bit on 320k random rows) in 0.3x its time, no ``[R, 3, 3]`` made."""
    of = {}
    for j, (ci, di) in enumerate(PAIRS):
        of[ci, di] = of[di, ci] = j
    out = np.empty((len(w), 3))
    for c in range(3):
        out[:, c] = w[:, of[c, 0]] * v[:, 0] + w[:, of[c, 2]] * v[:, 2]
        out[:, c] += w[:, of[c, 1]] * v[:, 1]
    return out


def weighted_grams(rows: sp.csr_matrix, w: np.ndarray) -> list:
    """``[sum_r w[r, j] rows_r^T rows_r for j in range(6)]`` (each ``[N, N]`` csr) of the rows
    ``[R, N]``: columns paired as complex weights, the rows halved between this thread and the pool's."""
    return _split(_complex_totals(rows, w))


def _complex_totals(rows: sp.csr_matrix, w: np.ndarray) -> list:
    """The three complex ``[N, N]`` csr ``sum_r (w[r, 2j] + i w[r, 2j + 1]) rows_r^T rows_r``."""
    half = rows.shape[0] // 2
    second = pool().submit(_complex_grams, (rows[half:], w[half:]))
    first = _complex_grams((rows[:half], w[:half]))  # the other half on this thread (and its memory)
    return [a + b for a, b in zip(first, second.result())]


def _split(totals: list) -> list:
    """The six real csr blocks of :func:`_complex_totals`' three."""
    out = []
    for total in totals:
        out += [total.real.tocsr(), total.imag.tocsr()]
    return out


def _complex_grams(part) -> list:
    rows, w = part  # real: scipy casts a product's real operand itself (the same values, no copy kept)
    rows_t = rows.T.tocsr()
    counts = np.diff(rows.indptr)
    out = []
    for j in range(0, 6, 2):
        scaled = rows.data * np.repeat(w[:, j] + 1j * w[:, j + 1], counts)
        out.append(rows_t @ sp.csr_matrix((scaled, rows.indices, rows.indptr), shape=rows.shape))
        del scaled  # before the next one is made: one at a time in the thread's memory
    return out


class FixedGrams:
    """``S^T diag(u_j) S`` for a fixed ``S [K, N]`` and any six weight columns ``u [K, 6]``, as one
    product ``P u`` (module docstring): ``P [nnz, K]`` holds ``S[k, i] S[k, j]`` at the entry
    ``(i, j)``, ``i <= j``, of the pattern of ``S^T S``; ``upper_of`` maps every entry to its
    ``(min, max)`` one, so ``(P u)[upper_of]`` fills both triangles."""

    def __init__(self, s: sp.csr_matrix):
        s = sp.csr_matrix(s).sorted_indices()  # a copy: the caller's storage order is kept
        k, n = s.shape
        self.pattern = (s.T @ s).tocsr()
        self.pattern.sort_indices()
        rows_of = np.repeat(np.arange(n, dtype=np.int64), np.diff(self.pattern.indptr))
        keys = rows_of * n + self.pattern.indices
        lo, hi = np.minimum(rows_of, self.pattern.indices), np.maximum(rows_of, self.pattern.indices)
        self.upper_of = np.searchsorted(keys, lo * n + hi)
        slot_of = _slot_lookup(self.pattern, keys)
        counts = np.diff(s.indptr)
        indptr = np.concatenate([[0], np.cumsum(counts * (counts + 1) // 2)])
        slots = np.empty(indptr[-1], dtype=np.int32 if len(keys) < 2**31 else np.int64)
        data = np.empty(indptr[-1])
        # Row k's entries (a, b), a <= b, in row-major order: the entry at S position p pairs
        # with the rest of its row (``after`` of them), rows taken in runs of about _CHUNK pairs.
        after = (np.repeat(s.indptr[1:], counts) - np.arange(s.nnz)).astype(np.int64)
        bounds = np.searchsorted(indptr, np.arange(0, indptr[-1], _CHUNK))
        for r0, r1 in zip(bounds, np.append(bounds[1:], k)):
            p0, p1 = s.indptr[r0], s.indptr[r1]
            run = after[p0:p1]
            first = np.repeat(np.arange(p0, p1), run)
            second = first + (np.arange(len(first)) - np.repeat(np.cumsum(run) - run, run))
            slots[indptr[r0]:indptr[r1]] = slot_of(s.indices[first], s.indices[second])
            data[indptr[r0]:indptr[r1]] = s.data[first] * s.data[second]
        self.products = sp.csr_matrix((data, slots, indptr), shape=(k, len(keys))).T  # P [nnz, K] (csc)

    def values(self, u: np.ndarray) -> np.ndarray:
        """``[nnz, 6]`` the entries of the six ``S^T diag(u[:, j]) S`` on :attr:`pattern`."""
        return np.take(self.products @ u, self.upper_of, axis=0)  # 0.3x the time of [upper_of]

    def __call__(self, u: np.ndarray) -> list:
        """The six ``[N, N]`` csr matrices ``S^T diag(u[:, j]) S``."""
        n = self.pattern.shape[0]
        values = self.values(u)
        return [sp.csr_matrix((values[:, j], self.pattern.indices, self.pattern.indptr), shape=(n, n))
                for j in range(u.shape[1])]
