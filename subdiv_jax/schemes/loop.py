"""Loop subdivision (C. Loop, "Smooth Subdivision Surfaces Based on Triangles", MSc thesis, 1987).

Topology: each triangle ``(a, b, c)`` splits 1-to-4 into ``(a, ab, ca)``, ``(b, bc, ab)``,
``(c, ca, bc)``, ``(ab, bc, ca)``: child faces ``4f .. 4f+3``. Vertices: the ``V`` old vertices in
their order, then one per edge in the topology's edge order (``V + e``).

Masks (smooth parts; creases, corners and boundaries come from :mod:`subdiv_jax.creases`, as in
OpenSubdiv's Loop scheme):

* edge point: ``3/8`` on the two ends, ``1/8`` on the two opposite vertices; crease and boundary
  edges the midpoint ``1/2, 1/2``;
* vertex point of valence ``n``: ``(1 - n beta) v + beta sum(neighbours)`` with Loop's
  ``beta = (5/8 - (3/8 + cos(2 pi / n) / 4)^2) / n`` or Warren's ``beta = 3 / (8 n)``
  (``3/16`` for ``n = 3``); crease and boundary vertices ``1/8, 3/4, 1/8``; corners fixed.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import creases
from .. import rings as ring_data
from ..errors import OptionError
from ..mesh import Faces
from ..topology import Topology, counting_sort
from .base import LevelRules, ParameterTerm, Scheme

ARITY = (3,)
#: The 1-to-4 split's child corners, as positions in a face's ``(a, b, c, ab, bc, ca)``.
_SPLIT = np.array([0, 3, 5, 1, 4, 3, 2, 5, 4, 3, 4, 5])
#: Row ``i``: for parent half-edge ``h = 3 f + i``, ``4 h`` minus column 0 is its child half-edge from
#: its source (``12 f + 3 i``), ``4 h`` plus column 1 the one to its end (``12 f + 3 ((i + 1) mod 3) + 2``).
_SPLIT_HALVES = np.array([[0, 5], [1, 4], [2, -6]])
#: The two child half-edges of inner edge ``j`` of a face, past ``12 f``.
_SPLIT_INNER = np.array([[1, 11], [4, 9], [7, 10]])


def beta_table(beta, max_valence: int) -> np.ndarray:
    """``[max_valence + 1]`` beta per valence for ``beta`` in ``"loop"``, ``"warren"``, a number,
    or an explicit table (entry ``n`` is the weight of each neighbour at valence ``n``)."""
    n = np.arange(max_valence + 1, dtype=np.float64)
    safe = np.maximum(n, 1)
    if isinstance(beta, str):
        if beta == "loop":
            table = (5 / 8 - (3 / 8 + np.cos(2 * np.pi / safe) / 4) ** 2) / safe
        elif beta == "warren":
            table = np.where(n > 3, 3 / (8 * safe), 3 / 16)
        else:
            raise OptionError(f"beta must be 'loop', 'warren', a number or a table, got {beta!r}")
    else:
        b = np.asarray(beta, dtype=np.float64)
        if b.ndim == 0:
            table = np.full(max_valence + 1, float(b))
        elif b.ndim == 1 and len(b) > max_valence and len(b) > 0:
            table = b[: max_valence + 1].copy()
        else:
            raise OptionError(
                f"a beta table needs an entry for every valence up to {max_valence}, got shape {b.shape}"
            )
        if not np.all(np.isfinite(table)):
            raise OptionError("beta must be finite")
        bad = np.nonzero((table[1:] < 0) | (n[1:] * table[1:] > 1))[0]
        if bad.size:
            v = int(bad[0]) + 1
            raise OptionError(
                f"beta at valence {v} is {table[v]:g}, outside [0, 1/{v}]: the vertex mask (1 - n beta, beta, ...) "
                "must be a convex combination"
            )
    table[0] = 0.0
    return table


def child_faces(topo: Topology) -> Faces:
    """The 1-to-4 split of a triangle mesh (see the module docstring for the order)."""
    v = topo.n_vertices
    # Per face (a, b, c, ab, bc, ca), the edges (a b), (b c), (c a) numbered V + e.
    six = np.empty((topo.n_faces, 6), dtype=np.result_type(topo.faces.corners, topo.he_edge))
    six[:, :3] = topo.faces.corners.reshape(-1, 3)
    np.add(topo.he_edge.reshape(-1, 3), v, out=six[:, 3:])
    kids = np.take(six, _SPLIT, axis=1).reshape(-1)
    n_f = 4 * topo.n_faces
    return Faces(corners=kids, offsets=np.arange(0, 3 * n_f + 1, 3), n_vertices=v + topo.n_edges)


def child_edges(topo: Topology) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(he_edge, edges, edge_he, edge_n_faces)`` of the 1-to-4 split (as
    :func:`~subdiv_jax.topology.build_topology` takes them), derived from the parent without a
    sort: first the halves ``(u, V + e)`` in the parent's vertex-edge order, then the three inner
    edges of each face, sorted.

    Child half-edges: parent half-edge ``h = 3 f + i`` (``s -> d``) gives ``12 f + 3 i`` (``s`` to
    its edge point) and ``12 f + 3 ((i + 1) mod 3) + 2`` (edge point to ``d``); inner edge ``j`` of
    face ``f`` has ``12 f + 3 j + 1`` and ``12 f + 9 + (j + 2) mod 3``."""
    n_v = topo.n_vertices
    offsets, pair_edge, _ = topo.vertex_edges
    vertex_of = np.repeat(np.arange(n_v), np.diff(offsets))
    halves = np.stack([vertex_of, n_v + pair_edge], axis=1)
    m = n_v + topo.he_edge.reshape(-1, 3)
    before = m[:, [2, 0, 1]]  # the inner edges (m_j, m_{j-1}) of each face
    lo, hi = np.minimum(m, before).reshape(-1), np.maximum(m, before).reshape(-1)
    # Sorted by (lo, hi) as two stable counting sorts (the pairs are distinct): by hi, then lo.
    by_hi = counting_sort(hi - n_v, topo.n_edges)[1]
    order = by_hi[counting_sort(lo[by_hi] - n_v, topo.n_edges)[1]]
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    b = (len(halves) + rank).reshape(-1, 3)
    ps, pd = (x.reshape(-1, 3) for x in topo.he_end_pairs)
    # Child face 4f + j (j < 3): the half at its corner, inner edge j, the half at the corner
    # before; 4f + 3: the inner edges 1, 2, 0. Written in place (no stacked intermediates).
    he_edge = np.empty((len(b), 4, 3), dtype=np.result_type(ps, b))
    he_edge[:, :3, 0], he_edge[:, :3, 1], he_edge[:, :3, 2] = ps, b, pd[:, [2, 0, 1]]
    he_edge[:, 3] = b[:, [1, 2, 0]]
    he_edge = he_edge.reshape(-1)
    edges = np.concatenate([halves, np.stack([lo[order], hi[order]], axis=1)])
    # The child half-edges of each half: the one leaving u along the parent half-edge leaving u, the
    # one arriving at u along the other (none on a boundary edge); in increasing order.
    h = topo.edge_he[pair_edge]
    leaves = topo.he_src[h[:, 0]] == vertex_of
    h_out, h_in = np.where(leaves, h[:, 0], h[:, 1]), np.where(leaves, h[:, 1], h[:, 0])
    out_c, in_c = 4 * h_out - _SPLIT_HALVES[h_out % 3, 0], 4 * h_in + _SPLIT_HALVES[h_in % 3, 1]
    half_he = np.stack([np.minimum(out_c, in_c), np.maximum(out_c, in_c)], axis=1)
    one = h[:, 1] < 0
    if one.any():
        half_he[one, 0] = np.where(leaves, out_c, in_c)[one]
        half_he[one, 1] = -1
    inner_he = (12 * np.arange(topo.n_faces)[:, None, None] + _SPLIT_INNER).reshape(-1, 2)[order]
    edge_he = np.concatenate([half_he, inner_he])
    n_faces = np.concatenate([topo.edge_n_faces[pair_edge], np.full(len(order), 2, dtype=topo.edge_n_faces.dtype)])
    return he_edge, edges, edge_he, n_faces


def child_rings(topo: Topology, sharp: creases.Sharpness, vertex_sharpness: np.ndarray) -> ring_data.Rings:
    """The rings of the 1-to-4 split's vertices (:class:`subdiv_jax.rings.Rings`, ``vertex_sharpness``
    ``[V + E]`` the child's), read from the parent ``topo`` with its sharpness ``sharp``.

    Child half-edge ``4h`` runs along parent half-edge ``h``, so old vertex ``v`` has the edge points
    of its parent ring, in the same order and from the same start. Edge point ``V + e``, with
    ``e``'s half-edges ``h`` (``a -> b``) and ``g`` (the other way): ``b, V + e(next h), V + e(prev h),
    a, V + e(next g), V + e(prev g)``, its child half-edges ``4 next(h) + 2, 4 h + 9 - 3 (h mod 3),
    4 h + 1, ...``, started at the smallest; on a boundary the first four, open after ``a``.
    Sharp: the halves of sharp parent edges (:func:`subdiv_jax.rings.half_sharp`)."""
    n_v, n_e = topo.n_vertices, topo.n_edges
    half = ring_data.half_sharp(topo, sharp)
    offsets, _, ring_f = topo.rings
    even = (np.diff(offsets), n_v + topo.ring_edges, ring_f >= 0, None, half[ring_data.ring_pairs(topo)])
    h, g = topo.edge_he[:, 0], topo.edge_he[:, 1]
    inner = g >= 0
    g = np.where(inner, g, h)  # boundary rows: the last two entries are cut off below
    mid = n_v + topo.he_edge
    nxt, prv = topo.he_next, topo.he_prev
    at_src, at_dst = topo.he_end_pairs
    nbr = np.stack([topo.he_dst[h], mid[nxt[h]], mid[prv[h]], topo.he_src[h], mid[nxt[g]], mid[prv[g]]], axis=1)
    sharp_e = np.zeros((n_e, 6), dtype=bool)
    sharp_e[:, 0] = half[at_dst[h]]
    sharp_e[:, 3] = half[at_src[h]]
    # The smallest of the six keys, without forming them all: 4 h + 1 < 4 h + 9 - 3 (h mod 3), and
    # the same for g, so it is entry 0, 2, 3 or 5 (the four keys are distinct: 4 next(.) + 2 is
    # even, 4 . + 1 odd, and h != g).
    keys = (4 * nxt[h] + 2, 4 * h + 1, 4 * nxt[g] + 2, 4 * g + 1)
    first = np.zeros(n_e, dtype=np.int64)
    least = keys[0]
    for col, k in zip((2, 3, 5), keys[1:]):
        less = k < least
        first[less] = col
        least = np.where(less, k, least)
    first[~inner] = 0  # an open fan starts at its boundary edge, to b
    nbr, sharp_e = ring_data.turned([nbr, sharp_e], first)
    has_face = np.ones((n_e, 6), dtype=bool)
    has_face[~inner, 3] = False
    if inner.all():
        odd = (np.full(n_e, 6), nbr.reshape(-1), has_face.reshape(-1), None, sharp_e.reshape(-1))
    else:
        keep = np.ones((n_e, 6), dtype=bool)
        keep[~inner, 4:] = False
        odd = (np.where(inner, 6, 4), nbr[keep], has_face[keep], None, sharp_e[keep])
    return ring_data.assemble([even, odd], vertex_sharpness, quads=False)


#: Values of the ``learnable_beta`` option.
LEARNABLE_BETA = (False, True, "per_vertex")


class Loop(Scheme):
    """Loop subdivision. Options: ``beta`` (``"loop"``, ``"warren"``, a number or a per-valence
    table) and ``learnable_beta``: ``True`` keeps beta as a differentiable per-valence table
    (``[max valence + 1]``, every level); ``"per_vertex"`` as one beta per cage vertex
    (``[V]``, its vertex rule at the first level; later levels use ``beta``), which a stack of
    plans (:func:`subdiv_jax.stack_plans`) turns into one per vertex and sample, ``[B, V]``
    (kaolin's per-vertex ``alpha`` is ``1 - n beta``)."""

    NAME = "loop"
    ARITY = ARITY
    OPTIONS = ("beta", "learnable_beta")
    REGULAR_VALENCE = 6
    LEARNABLE = ("beta",)
    LEARNABLE_SHARPNESS = True
    PATCH = "loop_box"

    def __init__(self, *, beta="loop", learnable_beta=False):
        beta_table(beta, 0)  # validates the option
        if not (isinstance(learnable_beta, (bool, np.bool_)) or (isinstance(learnable_beta, str) and learnable_beta == "per_vertex")):
            raise OptionError(f"learnable_beta must be one of {LEARNABLE_BETA}, got {learnable_beta!r}")
        self.beta = beta
        self.per_vertex = isinstance(learnable_beta, str)
        self.learnable_beta = bool(learnable_beta)

    def parameters(self, topo: Topology) -> dict[str, np.ndarray]:
        # New interior vertices have valence 6 and boundary ones 4; old ones keep theirs.
        if not self.learnable_beta:
            return {}
        table = beta_table(self.beta, max(int(topo.valence.max()), 6))
        return {"beta": table[topo.valence] if self.per_vertex else table}

    def limit_masks(self, topo: Topology, sharp: creases.Sharpness, level: int):
        """Loop's limit masks with this scheme's beta (:mod:`subdiv_jax.limit`)."""
        from ..limit import loop_masks

        return loop_masks(ring_data.level_rings(topo, sharp, quads=False), self._beta_table)

    def child_limit_masks(self, topo: Topology, sharp: creases.Sharpness, step: LevelRules, level: int):
        """The limit masks of the split of ``topo`` from its rings (:func:`child_rings`)."""
        from ..limit import loop_masks

        return loop_masks(child_rings(topo, sharp, step.child_vertex_sharpness), self._beta_table)

    def _beta_table(self, max_valence: int) -> np.ndarray:
        return beta_table(self.beta, max_valence)

    def patch_error(self) -> str | None:
        b6 = beta_table(self.beta, 6)[6]
        if abs(b6 - 1 / 16) > 1e-12:
            return (
                f"beta at valence 6 is {b6}, not 1/16: the regular patches are Loop's box spline "
                "only for beta(6) = 1/16 (Loop's and Warren's beta)"
            )
        return None

    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils of one Loop level for a triangle mesh with the given sharpness."""
        n_v, n_e = topo.n_vertices, topo.n_edges
        # Edge points: rows V + e over (u, w, opposite_0, opposite_1); the vertex opposite
        # half-edge h (corner i of its face) is the face's corner i - 1.
        p = creases.edge_crease_fraction(topo, sharp)
        he = topo.edge_he
        opposite = topo.faces.corners.reshape(-1, 3)[:, [2, 0, 1]].reshape(-1)
        opp = opposite[he] if topo.edge_n_faces.min(initial=2) == 2 else np.where(he >= 0, opposite[he], -1)
        end_w = 0.5 * p + 0.375 * (1 - p)
        opp_w = 0.125 * (1 - p)

        # Vertex points.
        masks = creases.vertex_masks(topo, sharp)
        offsets, _, other = topo.vertex_edges
        valence = topo.valence
        pair_v = np.repeat(np.arange(n_v), valence)
        terms = ()
        if self.learnable_beta and (level == 0 or not self.per_vertex):
            # (1 - n beta) v + beta sum(nbrs) = v + beta (sum(nbrs) - n v): the beta part is a term.
            center = masks.smooth + masks.center
            nbr = masks.neighbor
            terms = (
                ParameterTerm(
                    name="beta",
                    rows=np.concatenate([np.arange(n_v), pair_v]),
                    cols=np.concatenate([np.arange(n_v), other]),
                    weights=np.concatenate([-masks.smooth * valence, masks.smooth[pair_v]]),
                    index=np.arange(n_v) if self.per_vertex else valence,
                ),
            )
        else:
            b = beta_table(self.beta, int(valence.max()))[valence]
            center = masks.smooth * (1 - valence * b) + masks.center
            nbr = (masks.smooth * b)[pair_v] + masks.neighbor
        return LevelRules(
            faces=child_faces(topo),
            rows=None,
            cols=None,
            weights=None,
            matrix=_level_matrix(offsets, pair_v, other, center, nbr, topo.edges, opp, end_w, opp_w),
            child_vertex_sharpness=creases.child_vertex_sharpness(sharp.vertex, n_e),
            child_edge_sharpness=lambda child: creases.child_edge_sharpness(topo, sharp, child),
            terms=terms,
            child_edges=lambda: child_edges(topo),
        )


def _level_matrix(offsets, pair_v, other, center, nbr, edges, opp, end_w, opp_w) -> sp.csr_matrix:
    """The level map as canonical CSR, written row by row (no COO sort). Vertex row ``v``: ``v``
    itself (weight ``center [V]``) among its neighbours ``other [2E]`` (``nbr``, over the
    vertex-edge pairs ``offsets [V + 1]``, ``pair_v [2E]``, whose neighbours come in increasing
    order). Edge row ``V + e``: ``edges [E, 2]`` (weight ``end_w [E]``) and ``opp [E, 2]``
    (``opp_w``; ``-1``: no face)."""
    n_v, n_p, n_e = len(center), len(other), len(edges)
    n_vertex_rows = n_v + n_p
    kind = np.int32 if n_vertex_rows + 4 * n_e < 2**31 else np.int64
    after = other > pair_v  # neighbours after the vertex itself in its row
    at_center = offsets[:-1] + np.arange(n_v) + np.bincount(pair_v[~after], minlength=n_v)
    at_pair = np.arange(n_p) + pair_v + after
    closed = opp.min(initial=0) >= 0
    nnz = n_vertex_rows + (4 * n_e if closed else int((opp >= 0).sum()) + 2 * n_e)
    cols = np.empty(nnz, dtype=kind)
    w = np.empty(nnz)
    cols[at_center], w[at_center] = np.arange(n_v), center
    cols[at_pair], w[at_pair] = other, nbr
    if closed:
        # Edge rows written sorted: the merge of the sorted pairs (u, w) and (min, max) of the
        # opposite vertices (an opposite vertex is never an end; equal opposites have equal weights).
        e_cols, e_w = cols[n_vertex_rows:].reshape(n_e, 4), w[n_vertex_rows:].reshape(n_e, 4)
        u, v = edges[:, 0], edges[:, 1]
        o_lo, o_hi = np.minimum(opp[:, 0], opp[:, 1]), np.maximum(opp[:, 0], opp[:, 1])
        u_first, v_last = u < o_lo, v > o_hi
        x, y = np.where(u_first, o_lo, u), np.where(v_last, o_hi, v)  # the middle two, unordered
        swap = x > y
        e_cols[:, 0], e_cols[:, 3] = np.where(u_first, u, o_lo), np.where(v_last, v, o_hi)
        e_cols[:, 1], e_cols[:, 2] = np.where(swap, y, x), np.where(swap, x, y)
        e_w[:, 0], e_w[:, 3] = np.where(u_first, end_w, opp_w), np.where(v_last, end_w, opp_w)
        x_w, y_w = np.where(u_first, opp_w, end_w), np.where(v_last, opp_w, end_w)
        e_w[:, 1], e_w[:, 2] = np.where(swap, y_w, x_w), np.where(swap, x_w, y_w)
        e_ptr = np.arange(4, 4 * n_e + 1, 4)
    else:
        keep = np.concatenate([np.ones((n_e, 2), dtype=bool), opp >= 0], axis=1)
        cols[n_vertex_rows:] = np.concatenate([edges, opp], axis=1)[keep]
        w[n_vertex_rows:] = np.stack([end_w, end_w, opp_w, opp_w], axis=1)[keep]
        e_ptr = np.cumsum(keep.sum(axis=1))
        # The vertex rows are sorted; the edge rows are sorted in place (a view of their entries).
        sp.csr_matrix((w[n_vertex_rows:], cols[n_vertex_rows:], np.concatenate([[0], e_ptr]).astype(kind)),
                      shape=(n_e, n_v)).sort_indices()
    indptr = np.concatenate([offsets + np.arange(n_v + 1), n_vertex_rows + e_ptr]).astype(kind)
    m = sp.csr_matrix((w, cols, indptr), shape=(n_v + n_e, n_v))
    m.sum_duplicates()
    m.eliminate_zeros()
    return m


SCHEMES = (Loop,)
