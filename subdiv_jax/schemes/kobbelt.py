"""Kobbelt's interpolatory quad scheme (L. Kobbelt, "Interpolatory Subdivision on Open
Quadrilateral Nets with Arbitrary Topology", Computer Graphics Forum 15(3), Eurographics '96),
quads only.

Old vertices are kept (the scheme interpolates); every edge gets an edge point and every face a
face point, and each quad splits 1-to-4. On a regular grid the scheme is the tensor product of the
Dyn-Levin-Gregory 4-point curve scheme with tension ``w`` (default ``1/16``):

* edge point of the edge ``(p1, p2)`` on the grid line ``p0, p1, p2, p3``:
  ``(1/2 + w) (p1 + p2) - w (p0 + p3)``, that is ``(-1, 9, 9, -1) / 16``;
* face point: the same rule applied to the new edge points of two opposite edges of the face and
  the edge points beyond them in the neighbouring faces, which on a regular grid is the tensor
  product mask ``(-1, 9, 9, -1)^T (-1, 9, 9, -1) / 256`` (``81, -9, 1`` over 256).

Extraordinary vertices (interior, valence ``n != 4``): the point ``p0`` beyond ``p1`` is a
*virtual vertex*. With ``a_0 .. a_{n-1}`` the edge neighbours of ``p1`` counter-clockwise,
``a_k = p2``, and ``c_i`` the vertex diagonally opposite ``p1`` in the quad between ``a_i`` and
``a_{i+1}``::

    p0 = 4/n sum_i a_i - (a_{k-1} + a_k + a_{k+1})
         + lam (c_{k-2} + c_{k-1} + c_k + c_{k+1}) - 4 lam / n sum_i c_i,

    lam = 4 w / (1 + 4 w)        (1/5 for w = 1/16).

For ``n = 4`` this is exactly the opposite neighbour ``a_{k+2}``, and its weights sum to 1. The
formula is the one written in a third-party implementation of Kobbelt's scheme
(geometry-central based ``kobbelt_subdivision.cpp``, ``docs/formulas.md`` section 5,
XCHECK-3P) as ``omega / (4 + omega)`` with the 4-point rule written ``(8 + omega)/16 (p1 + p2) -
omega/16 (p0 + p3)``, so ``omega = 16 w`` (reading ``omega`` as ``w`` itself would give
``lam = 1/65``); Kobbelt's paper itself could not be consulted here, so both the formula and this
reading of its ``omega`` are unverified against the paper.

Face points near extraordinary vertices: the two directions of the face (the two pairs of
opposite edges) no longer give the same point; the face point is their average, which keeps the
rule symmetric (the third-party code takes one direction; on a regular grid both directions give
the tensor product mask, so the average changes nothing there).

Boundaries (Kobbelt's open nets): boundary edges use the 4-point rule along the boundary polygon,
so boundary curves depend on boundary points only. A boundary curve ends at *corners*: vertices
with one face (``boundary="edge_and_corner"`` corners are the same vertices), vertices tagged as
corners, non-manifold vertices, and vertices on three or more sharp edges. Where a point beyond
the curve or beyond the net is missing, it is extrapolated linearly (the "linear ghost"):

* boundary edge next to a corner ``p1``: ``p0 = 2 p1 - p2``, which gives the end rule
  ``(7, 10, -1) / 16`` for ``w = 1/16``;
* interior edge ``(p1, p2)`` with ``p1`` on the boundary: ``p0 = 2 p1 - p2`` (the same end rule
  along the edge; the third-party code uses ``2 p1`` minus the mean of all interior neighbours,
  which agrees at regular boundary vertices);
* face point next to a boundary edge: the missing edge point beyond it is ``2 E - E_opp`` (``E``
  the edge point of the boundary edge, ``E_opp`` that of the opposite edge of the face).

On a regular open grid the result is then exactly the tensor product of the open 4-point curve
scheme with linear ghosts at both ends.

Creases: an edge tagged infinitely sharp is treated like a boundary edge on both of its sides (the
net is cut along it), so a chain of sharp edges becomes a 4-point curve, ending at corners (and,
with a linear ghost, at a vertex with a single sharp edge, whose other edges keep the interior
rules). Semi-sharp (finite) sharpness is not supported (:class:`~subdiv_jax.errors.OptionError`).

Options: ``tension`` (``w``, default ``1/16``) and ``learnable_tension`` (``parameters()`` gives
``{"tension": [w]}``; ``plan(cage, tension=...)`` is differentiable in ``w``). The weights are not
affine in ``w`` (``lam`` is rational in it, and face points apply the 4-point rule to edge points):
each level is split exactly into ``M0 + w M1 + w^2 M2 + w^2 / (1 + 4 w) M3``
(:func:`tension_maps`), the last three parameter terms with those basis functions, so the map is
exact, with exact derivatives, for every ``w > -1/4`` (the pole of ``lam``), and needs
``evaluation="levels"``.

Vertices: the ``V`` old vertices in their order, then one per edge (``V + e``, the topology's edge
order), then one per face (``V + E + f``). Faces: quad ``f = (v_0, v_1, v_2, v_3)`` (half-edge
``i`` runs ``v_i -> v_{i+1}`` along edge ``e_i``) becomes ``(v_i, V + e_i, V + E + f, V +
e_{i-1})`` for ``i = 0 .. 3``: child faces ``4 f .. 4 f + 3``, numbered like the corners.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import creases
from ..errors import OptionError
from ..mesh import Faces
from ..topology import Topology
from .base import LevelRules, ParameterTerm, Scheme
from .sqrt3 import child_edge_ids, sharp_features, sharp_neighbours

ARITY = (4,)


def diagonal_weight(tension: float) -> float:
    """``lam = 4 w / (1 + 4 w)``: weight of the diagonal vertices in the virtual vertex."""
    return 4.0 * tension / (1.0 + 4.0 * tension)


def virtual_vertex_weights(n: int, k: int, tension: float = 1 / 16) -> tuple[np.ndarray, np.ndarray]:
    """Weights ``(on a_0..a_{n-1}, on c_0..c_{n-1})`` of the virtual vertex beyond a valence-``n``
    vertex, across from its neighbour ``a_k`` (see the module docstring)."""
    lam = diagonal_weight(tension)
    wa = np.full(n, 4.0 / n)
    wc = np.full(n, -4.0 * lam / n)
    np.add.at(wa, np.array([k - 1, k, k + 1]) % n, -1.0)
    np.add.at(wc, np.array([k - 2, k - 1, k, k + 1]) % n, lam)
    return wa, wc


def child_faces(topo: Topology) -> Faces:
    """Each quad into four, one per corner (see the module docstring for the order)."""
    v, e = topo.n_vertices, topo.n_edges
    quads = np.stack(
        [topo.he_src, v + topo.he_edge, v + e + topo.he_face, v + topo.he_edge[topo.he_prev]], axis=1
    ).reshape(-1)
    n = len(topo.he_src)
    return Faces(corners=quads, offsets=np.arange(0, 4 * n + 1, 4), n_vertices=v + e + topo.n_faces)


class Kobbelt(Scheme):
    """Kobbelt's interpolatory quad scheme. Options: ``tension`` ``w`` of the 4-point rule
    ``(1/2 + w)(p1 + p2) - w (p0 + p3)`` (default ``1/16``; ``0`` gives the bilinear split) and
    ``learnable_tension`` (make ``w`` a differentiable parameter ``tension``, a table of one entry;
    the map is exact in it for ``w > -1/4``, see :func:`tension_maps`)."""

    NAME = "kobbelt"
    ARITY = ARITY
    OPTIONS = ("tension", "learnable_tension")
    LEARNABLE = ("tension",)
    INTERPOLATING = (
        "Kobbelt's interpolatory quad scheme has no closed-form tangent masks here (they are left "
        "eigenvectors of its 2-ring subdivision matrix); refine and use face normals instead"
    )

    def __init__(self, *, tension: float = 1 / 16, learnable_tension: bool = False):
        try:
            w = float(tension)
        except (TypeError, ValueError):
            raise OptionError(f"tension must be a number, got {tension!r}") from None
        if not np.isfinite(w) or w < 0:
            raise OptionError(f"tension must be finite and >= 0, got {tension!r}")
        if not isinstance(learnable_tension, (bool, np.bool_)):
            raise OptionError(f"learnable_tension must be True or False, got {learnable_tension!r}")
        self.tension = w
        self.learnable_tension = bool(learnable_tension)

    def parameters(self, topo: Topology) -> dict[str, np.ndarray]:
        return {"tension": np.array([self.tension])} if self.learnable_tension else {}

    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils of one level: old vertices kept, edge points, face points (with a learnable
        tension: the parts of :func:`tension_maps`, the constant one in the level map)."""
        n_v, n_e, n_f = topo.n_vertices, topo.n_edges, topo.n_faces
        t = self.tension
        sharp_edge, corner, crease, n_sharp = sharp_features(topo, sharp, self.NAME)
        corner = corner | ((topo.vertex_n_faces == 1) & (n_sharp == 2))
        crease = crease & ~corner
        features = (sharp_edge, corner, crease, n_sharp)
        terms = ()
        if self.learnable_tension:
            parts = tension_maps(topo, *features)
            edge_rows, face_rows = (m.tocoo() for m in parts.pop("1"))
            index = np.zeros(n_v + n_e + n_f, dtype=np.int64)
            for basis, (edges, faces) in parts.items():
                m = sp.vstack([sp.csr_matrix((n_v, n_v)), edges, faces]).tocoo()  # [child, V]
                terms += (ParameterTerm("tension", m.row, m.col, m.data, index, basis=basis),)
        else:
            beyond = _coo(_points_beyond(topo, *features, diagonal_weight(t))[:3], (2 * n_e, n_v))
            # Edge points [E, V]: (1/2 + t)(p1 + p2) - t (p0 + p3), p0 and p3 the points beyond.
            edge_rows = (_ends(topo, 0.5 + t) - t * (_pair_sum(topo) @ beyond)).tocsr()
            face_rows = (_faces_from_edges(topo, sharp_edge, t) @ edge_rows).tocoo()
            edge_rows = edge_rows.tocoo()

        cut = np.nonzero(sharp_edge)[0]
        halves = np.concatenate(
            [np.stack([topo.edges[cut, 0], n_v + cut], 1), np.stack([n_v + cut, topo.edges[cut, 1]], 1)]
        )
        return LevelRules(
            faces=child_faces(topo),
            rows=np.concatenate([np.arange(n_v), n_v + edge_rows.row, n_v + n_e + face_rows.row]),
            cols=np.concatenate([np.arange(n_v), edge_rows.col, face_rows.col]),
            weights=np.concatenate([np.ones(n_v), edge_rows.data, face_rows.data]),
            child_vertex_sharpness=np.concatenate([sharp.vertex, np.zeros(n_e + n_f)]),
            child_edge_sharpness=lambda child: child_edge_ids(child, halves),
            terms=terms,
        )


def tension_maps(topo: Topology, sharp_edge, corner, crease, n_sharp) -> dict[str, tuple[sp.csr_matrix, sp.csr_matrix]]:
    """The edge-point ``[E, V]`` and face-point ``[F, V]`` maps as ``sum_k f_k(w) M_k``, exact for
    every tension ``w > -1/4``: ``{basis name: (edge part, face part)}``, the bases those of
    :data:`subdiv_jax.host_levels.BASES` (``"1"``: the constant part).

    The virtual vertices are affine in ``lam``, so the points beyond are ``B0 + lam B1`` and the
    edge points ``E0 + w E1 + w lam E2`` (``E0 = (p1 + p2) / 2``, ``E1 = p1 + p2 - S B0``,
    ``E2 = -S B1``, ``S`` the sum over an edge's two ends). The face points are ``F(w) E(w)`` with
    ``F`` affine in ``w``, ``F0 + w F1``; with ``w^2 lam = w^2 - w lam / 4`` and
    ``w lam = 4 w^2 / (1 + 4 w)`` they are::

        F0 E0 + w (F0 E1 + F1 E0) + w^2 F1 (E1 + E2) + w^2 / (1 + 4 w) (4 F0 E2 - F1 E2).
    """
    n_e, n_v = topo.n_edges, topo.n_vertices
    rows, cols, weights, diagonal = _points_beyond(topo, sharp_edge, corner, crease, n_sharp, 1.0)
    b0, b1 = (_coo((rows[m], cols[m], weights[m]), (2 * n_e, n_v)) for m in (~diagonal, diagonal))
    s, ends = _pair_sum(topo), _ends(topo, 1.0)
    e0, e1, e2 = 0.5 * ends, (ends - s @ b0).tocsr(), (-(s @ b1)).tocsr()
    f0, f1 = (_coo(entries, (topo.n_faces, n_e)) for entries in _face_entries(topo, sharp_edge))
    f1e2 = f1 @ e2
    return {
        "1": (e0, (f0 @ e0).tocsr()),
        "x": (e1, (f0 @ e1 + f1 @ e0).tocsr()),
        "x^2": (sp.csr_matrix((n_e, n_v)), (f1 @ e1 + f1e2).tocsr()),
        "x^2/(1+4x)": ((4.0 * e2).tocsr(), (4.0 * (f0 @ e2) - f1e2).tocsr()),
    }


def _coo(entries, shape) -> sp.csr_matrix:
    """COO ``(rows, cols, weights)`` as CSR (duplicates summed)."""
    rows, cols, weights = entries
    return sp.csr_matrix((weights, (rows, cols)), shape=shape)


def _ends(topo: Topology, weight: float) -> sp.csr_matrix:
    """``[E, V]``: ``weight`` on both ends of every edge."""
    edge_of_pair = np.repeat(np.arange(topo.n_edges), 2)
    return _coo((edge_of_pair, topo.edges.reshape(-1), np.full(2 * topo.n_edges, weight)), (topo.n_edges, topo.n_vertices))


def _pair_sum(topo: Topology) -> sp.csr_matrix:
    """``[E, 2 E]``: the sum of an edge's two rows of the points beyond."""
    n_e = topo.n_edges
    return _coo((np.repeat(np.arange(n_e), 2), np.arange(2 * n_e), np.ones(2 * n_e)), (n_e, 2 * n_e))


def _points_beyond(topo, sharp_edge, corner, crease, n_sharp, lam):
    """COO ``(rows, cols, weights, diagonal)`` of ``[2 E, V]``: row ``2 e + j`` is the point
    beyond ``edges[e, j]``, away from the other end; ``diagonal`` marks the entries of a virtual
    vertex's diagonals, the ones proportional to ``lam`` (the others do not depend on it).

    Along a sharp curve: the curve's next vertex, or the linear ghost ``2 p - q`` where the curve
    ends. Across an interior vertex: its opposite neighbour (valence 4) or the virtual vertex.
    Leaving a boundary, crease or corner vertex along a smooth edge: the linear ghost.
    """
    n_e = topo.n_edges
    p = topo.edges.reshape(-1)
    q = topo.edges[:, ::-1].reshape(-1)
    pair = np.arange(2 * n_e)
    on_curve = np.repeat(sharp_edge, 2)
    interior = (n_sharp[p] <= 1) & ~corner[p]  # boundary vertices have two sharp edges or more
    along = on_curve & crease[p]
    ghost = on_curve & ~crease[p] | ~on_curve & ~interior
    opposite = ~on_curve & interior & (topo.valence[p] == 4)
    virtual = ~on_curve & interior & (topo.valence[p] != 4)
    nbrs = sharp_neighbours(topo, sharp_edge, crease)
    # The half-edge p -> q of every pair (both half-edges exist on smooth edges).
    he, other_he = topo.edge_he.reshape(-1), topo.edge_he[:, ::-1].reshape(-1)
    out_he = np.where(topo.he_src[np.maximum(he, 0)] == p, he, other_he)
    k = int(ghost.sum())
    rows = [pair[ghost], pair[ghost], pair[along], pair[opposite]]
    cols = [
        p[ghost],
        q[ghost],
        (nbrs[p, 0] + nbrs[p, 1] - q)[along],  # the sharp neighbour that is not q
        topo.he_dst[_rotate(topo, _rotate(topo, out_he[opposite]))],  # two steps round p
    ]
    weights = [np.full(k, 2.0), np.full(k, -1.0), np.ones(int(along.sum())), np.ones(int(opposite.sum()))]
    diagonal = [np.zeros(len(r), bool) for r in rows]
    if virtual.any():
        local, col, weight, on_diagonal = _virtual_vertices(topo, out_he[virtual], lam)
        rows.append(pair[virtual][local])
        cols.append(col)
        weights.append(weight)
        diagonal.append(on_diagonal)
    return tuple(np.concatenate(x) for x in (rows, cols, weights, diagonal))


def _face_entries(topo, sharp_edge):
    """``[F, E]`` as two COO triplets ``(rows, cols, weights)``, the constant part and the
    coefficient of ``w``: each face point as the 4-point rule over edge points, averaged over the
    quad's two directions. The edge point beyond a half-edge ``h`` is that of the opposite edge
    in the face across ``h``, or the linear ghost ``2 E(h) - E(opposite of h)`` across a sharp
    edge."""
    n_f = topo.n_faces
    he = np.arange(len(topo.he_src)).reshape(-1, 4)
    face = np.arange(n_f)
    rows, cols, const, coef = [], [], [], []
    for i in range(4):
        h, g = he[:, i], he[:, (i + 2) % 4]  # a half-edge and the opposite one in its face
        e_h, e_g = topo.he_edge[h], topo.he_edge[g]
        cut = sharp_edge[e_h]
        far = topo.he_edge[topo.he_next[topo.he_next[topo.he_twin[h[~cut]]]]]
        n_cut = int(cut.sum())
        # Half of (1/2 + w) E(h) - w beyond(h), the other half coming from the other direction.
        rows += [face, face[~cut], face[cut], face[cut]]
        cols += [e_h, far, e_h[cut], e_g[cut]]
        const += [np.full(n_f, 0.25), np.zeros(n_f - n_cut), np.zeros(n_cut), np.zeros(n_cut)]
        coef += [np.full(n_f, 0.5), np.full(n_f - n_cut, -0.5), np.full(n_cut, -1.0), np.full(n_cut, 0.5)]
        # -w/2 (2 E(h) - E(g)) across a cut
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    return (rows, cols, np.concatenate(const)), (rows, cols, np.concatenate(coef))


def _faces_from_edges(topo, sharp_edge, tension) -> sp.csr_matrix:
    """``[F, E]``: the face points from the edge points at tension ``w`` (:func:`_face_entries`)."""
    (rows, cols, const), (_, _, coef) = _face_entries(topo, sharp_edge)
    return _coo((rows, cols, const + tension * coef), (topo.n_faces, topo.n_edges))


def _rotate(topo: Topology, h: np.ndarray) -> np.ndarray:
    """The next outgoing half-edge counter-clockwise about the source of ``h`` (interior vertices)."""
    return topo.he_twin[topo.he_prev[h]]


def _virtual_vertices(topo: Topology, h: np.ndarray, lam: float):
    """COO ``(local pair, column, weight, diagonal)`` of the virtual vertices beyond ``src(h)``
    across from ``dst(h)`` (interior vertices; ring position 0 is ``h`` itself), with diagonal
    weight ``lam``; ``diagonal`` marks the entries on the ``c_i`` (those proportional to ``lam``)."""
    p = topo.he_src[h]
    n = topo.valence[p]
    # Walk round each vertex: ring[:, i] = the i-th outgoing half-edge, a_i its end, c_i the
    # vertex across the quad between a_i and a_{i+1}. One step per ring position, all vertices
    # at once.
    ring = np.empty((len(h), int(n.max())), dtype=np.int64)
    cur = h
    for i in range(ring.shape[1]):
        ring[:, i] = cur
        cur = _rotate(topo, cur)
    a = topo.he_dst[ring]
    c = topo.he_dst[topo.he_next[ring]]
    local = np.arange(len(h))
    pos = np.arange(ring.shape[1])[None, :]
    inside = pos < n[:, None]
    nn = np.broadcast_to(n[:, None].astype(np.float64), ring.shape)
    pairs = [np.broadcast_to(local[:, None], ring.shape)[inside]] * 2
    cols = [a[inside], c[inside]]
    weights = [(4.0 / nn)[inside], (-4.0 * lam / nn)[inside]]
    diagonal = [np.zeros(int(inside.sum()), bool), np.ones(int(inside.sum()), bool)]
    # The edge's own neighbours: -1 on a_{n-1}, a_0, a_1; lam on c_{n-2}, c_{n-1}, c_0, c_1.
    for d, x, wt in [(-1, a, -1.0), (0, a, -1.0), (1, a, -1.0), (-2, c, lam), (-1, c, lam), (0, c, lam), (1, c, lam)]:
        pairs.append(local)
        cols.append(x[local, d % n])
        weights.append(np.full(len(h), wt))
        diagonal.append(np.full(len(h), x is c))
    return tuple(np.concatenate(v) for v in (pairs, cols, weights, diagonal))


SCHEMES = (Kobbelt,)
