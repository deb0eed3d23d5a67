"""sqrt(3) subdivision (L. Kobbelt, "sqrt(3)-Subdivision", SIGGRAPH 2000), triangles only.

One step inserts a point in every face, relaxes the old vertices and flips the old edges; the
number of faces triples, and two steps trisect every edge of the original mesh (a 1-to-9 split).

Masks (Kobbelt 2000, section 2; the same numbers as OpenMesh ``Sqrt3T`` and CGAL
``Sqrt3_mask_3``, see ``docs/formulas.md`` section 4):

* face point: the centroid ``(a + b + c) / 3`` of the face (old positions);
* old vertex of valence ``n`` (before the split):
  ``(1 - alpha_n) v + alpha_n / n * sum(neighbours)`` with ``alpha_n = (4 - 2 cos(2 pi / n)) / 9``
  (``1/3`` at the regular valence 6).

Boundaries (Kobbelt 2000, section 4, as OpenMesh and CGAL implement it; both agree exactly on
the weights, the paper's text was not available to check): the boundary is refined every
*second* step, so that two steps trisect each boundary edge like the interior ones. The step's
parity is its 0-based ``level``:

* even ``level``: boundary vertices stay where they are; boundary triangles get an ordinary face
  point and a 1-to-3 split; boundary edges are not flipped;
* odd ``level``: every boundary edge ``P2 P3`` (boundary neighbours ``P1`` before ``P2`` and
  ``P4`` after ``P3``) gets two points ``(P1 + 16 P2 + 10 P3) / 27`` (near ``P2``) and
  ``(10 P2 + 16 P3 + P4) / 27`` (near ``P3``); a boundary vertex moves to
  ``(4 P_prev + 19 P + 4 P_next) / 27``; a triangle with a boundary edge gets no face point and
  splits into three triangles around its apex. (These are the ternary rules of the uniform cubic
  B-spline: the boundary converges to the cubic B-spline of the boundary polygon.)

Creases: an edge tagged infinitely sharp is treated exactly like a boundary edge on both of its
sides (never flipped; trisected on odd steps; its vertices follow the curve rules), so a chain of
sharp edges becomes a cubic B-spline curve. A vertex is a *corner*, fixed at every step, when it
has vertex sharpness (tagged corners, ``boundary="edge_and_corner"`` corners, non-manifold
vertices) or three or more sharp edges; next to a corner (and at the loose end of a crease) the
curve rules use the ghost point ``2 P - Q``, which keeps the end point fixed and makes the point
near it ``(2 P + Q) / 3``. A vertex with one sharp edge (a dart) is relaxed with the smooth rule.
Semi-sharp (finite) sharpness is not supported (:class:`~subdiv_jax.errors.OptionError`).

Vertices: the ``V`` old vertices in their order, then the face points: on even levels (and on
closed meshes at every level) one per face, ``V + f``; on odd levels only the faces without a
sharp edge have one, numbered in face order, followed by two points per sharp edge ``e`` (in the
topology's edge order, ``e`` counted among the sharp edges only): first the point near
``edges[e, 0]``, then the one near ``edges[e, 1]``.

Faces: child face ``h`` belongs to half-edge (corner) ``h`` of the parent, so the children of
face ``f`` are ``3 f, 3 f + 1, 3 f + 2`` and the count triples. With ``opp(h)`` the new point of
the child triangle on ``h``'s side before the flip (the face point of ``h``'s face, or on odd
levels, in a face with a sharp edge, the trisection point nearest to ``h``'s end on the sharp
edge):

* an interior half-edge ``h = (u -> w)`` gives the flipped triangle ``(u, opp(twin h), opp(h))``;
* a sharp half-edge ``h = (u -> w)`` gives ``(u, w, face point)`` on even levels and
  ``(t_u, t_w, apex)`` on odd levels (``t_u``, ``t_w`` the trisection points near ``u``, ``w``).

A mesh in which two triangles share two edges (a vertex of valence 2) cannot be flipped; the next
level's topology then reports the repeated edge.
"""

from __future__ import annotations

import numpy as np

from .. import creases
from ..errors import NonManifoldEdgeError, OptionError, SubdivError
from ..mesh import Faces
from ..topology import Topology
from .base import LevelRules, Scheme

ARITY = (3,)


def alpha(n) -> np.ndarray:
    """Kobbelt's relaxation weight ``alpha_n = (4 - 2 cos(2 pi / n)) / 9`` for valence ``n``."""
    n = np.asarray(n, dtype=np.float64)
    return (4.0 - 2.0 * np.cos(2.0 * np.pi / np.maximum(n, 1.0))) / 9.0


def sharp_features(topo: Topology, sharp: creases.Sharpness, scheme: str):
    """``(sharp_edge [E] bool, corner [V] bool, crease [V] bool, n_sharp [V])`` of one level.

    Sharp edges are the boundary edges and the edges tagged infinitely sharp. Raises
    :class:`OptionError` for semi-sharp (finite, positive) sharpness, which ``scheme`` does not take.
    """
    _refuse_semi_sharp(topo, sharp, scheme)
    sharp_edge = topo.boundary_edge | (sharp.edge > 0)
    n_sharp = np.bincount(topo.edges[sharp_edge].reshape(-1), minlength=topo.n_vertices)
    corner = (sharp.vertex > 0) | (n_sharp >= 3)
    crease = (n_sharp == 2) & ~corner
    return sharp_edge, corner, crease, n_sharp


def _refuse_double_neighbours(topo: Topology) -> None:
    """Refuse two triangles that share two or more edges (a pillow, a folded pair): flipping
    those edges would join the same two face points twice, which no manifold mesh can hold.

    Raises:
        NonManifoldEdgeError: naming the two faces.
    """
    inner = topo.edge_he[:, 1] >= 0
    pair = np.sort(topo.he_face[topo.edge_he[inner]], axis=1)
    if len(pair) < 2:
        return
    key = pair[:, 0] * np.int64(topo.n_faces) + pair[:, 1]
    order = np.sort(key)
    twice = np.nonzero(order[1:] == order[:-1])[0]
    if twice.size:
        f, g = divmod(int(order[twice[0]]), topo.n_faces)
        raise NonManifoldEdgeError(
            f"faces {f} and {g} share more than one edge: sqrt(3)'s edge flips would join their face "
            "points twice (a non-manifold result); refine the mesh once with another scheme first"
        )


def _refuse_semi_sharp(topo: Topology, sharp: creases.Sharpness, scheme: str) -> None:
    semi = np.nonzero((sharp.edge > 0) & np.isfinite(sharp.edge))[0]
    if semi.size:
        e = int(semi[0])
        u, w = topo.edges[e]
        raise OptionError(
            f"scheme {scheme!r} takes only infinitely sharp creases (sharpness >= 10), but edge "
            f"({int(u)}, {int(w)}) has sharpness {float(sharp.edge[e])} ({semi.size} such edges)"
        )
    semi_v = np.nonzero((sharp.vertex > 0) & np.isfinite(sharp.vertex))[0]
    if semi_v.size:
        v = int(semi_v[0])
        raise OptionError(
            f"scheme {scheme!r} takes only infinitely sharp corners (sharpness >= 10), but vertex "
            f"{v} has sharpness {float(sharp.vertex[v])} ({semi_v.size} such vertices)"
        )


def sharp_neighbours(topo: Topology, sharp_edge: np.ndarray, crease: np.ndarray) -> np.ndarray:
    """``[V, 2]`` the two sharp neighbours of every crease vertex (``-1`` elsewhere)."""
    offsets, pair_edge, other = topo.vertex_edges
    owner = np.repeat(np.arange(topo.n_vertices), np.diff(offsets))
    keep = sharp_edge[pair_edge] & crease[owner]
    out = np.full((topo.n_vertices, 2), -1, dtype=np.int64)
    # The incidence list is grouped by vertex, so each crease vertex's two entries are adjacent.
    out[crease] = other[keep].reshape(-1, 2)
    return out


def ghost_or_neighbour(p: np.ndarray, q: np.ndarray, crease: np.ndarray, nbrs: np.ndarray):
    """The curve point beyond ``p`` away from ``q`` along a sharp edge ``(p, q)``, as two weighted
    columns ``(cols [N, 2], weights [N, 2])``: the other sharp neighbour of a crease vertex, else
    the ghost ``2 p - q``."""
    is_c = crease[p]
    other = nbrs[p, 0] + nbrs[p, 1] - q  # the sharp neighbour that is not q
    cols = np.where(is_c[:, None], np.stack([other, other], 1), np.stack([p, q], 1))
    weights = np.where(is_c[:, None], np.array([1.0, 0.0]), np.array([2.0, -1.0]))
    return cols, weights


class Sqrt3(Scheme):
    """Kobbelt's sqrt(3) subdivision of a triangle mesh (no options)."""

    NAME = "sqrt3"
    ARITY = ARITY
    REGULAR_VALENCE = 6


    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils of one sqrt(3) step; odd ``level``\\ s apply the boundary and crease rules."""
        odd = level % 2 == 1
        n_v, n_e, n_f = topo.n_vertices, topo.n_edges, topo.n_faces
        _refuse_double_neighbours(topo)
        sharp_edge, corner, crease, _ = sharp_features(topo, sharp, self.NAME)
        he_sharp = sharp_edge[topo.he_edge]
        face_sharp = he_sharp.reshape(-1, 3).sum(axis=1)
        if odd and np.any(face_sharp > 1):
            f = int(np.nonzero(face_sharp > 1)[0][0])
            raise SubdivError(
                f"an odd sqrt(3) level needs at most one sharp edge per triangle, but face {f} has "
                f"{int(face_sharp[f])}; odd levels follow an even one, which guarantees this"
            )

        # New vertex numbering.
        has_point = np.ones(n_f, dtype=bool) if not odd else face_sharp == 0
        face_point = np.full(n_f, -1, dtype=np.int64)
        face_point[has_point] = n_v + np.arange(int(has_point.sum()))
        n_fp = int(has_point.sum())
        sharp_ids = np.nonzero(sharp_edge)[0] if odd else np.zeros(0, dtype=np.int64)
        trisect = np.full(n_e, -1, dtype=np.int64)  # point near edges[e, 0]; +1 is near edges[e, 1]
        trisect[sharp_ids] = n_v + n_fp + 2 * np.arange(len(sharp_ids))
        n_child = n_v + n_fp + 2 * len(sharp_ids)

        rows, cols, weights = [], [], []

        # Old vertices.
        valence = topo.valence
        _, _, other = topo.vertex_edges
        owner = np.repeat(np.arange(n_v), valence)
        smooth = ~corner & ~crease & (valence > 0)
        a = np.where(smooth, alpha(valence), 0.0)
        centre = 1.0 - a
        nbr_w = (a / np.maximum(valence, 1))[owner]
        nbrs = sharp_neighbours(topo, sharp_edge, crease)
        if odd:
            centre = np.where(crease, 19.0 / 27.0, centre)
            c_idx = np.nonzero(crease)[0]
            rows += [np.repeat(c_idx, 2)]
            cols += [nbrs[c_idx].reshape(-1)]
            weights += [np.full(2 * len(c_idx), 4.0 / 27.0)]
        rows += [np.arange(n_v), owner]
        cols += [np.arange(n_v), other]
        weights += [centre, nbr_w]

        # Face points: centroids.
        corners = topo.faces.corners.reshape(-1, 3)
        fp_faces = np.nonzero(has_point)[0]
        rows += [np.repeat(face_point[fp_faces], 3)]
        cols += [corners[fp_faces].reshape(-1)]
        weights += [np.full(3 * len(fp_faces), 1.0 / 3.0)]

        # Trisection points of the sharp edges (odd levels).
        if len(sharp_ids):
            u, w = topo.edges[sharp_ids, 0], topo.edges[sharp_ids, 1]
            before_u = ghost_or_neighbour(u, w, crease, nbrs)
            after_w = ghost_or_neighbour(w, u, crease, nbrs)
            near_u, near_w = trisect[sharp_ids], trisect[sharp_ids] + 1
            rows += [np.repeat(near_u, 2), near_u, near_u, np.repeat(near_w, 2), near_w, near_w]
            cols += [before_u[0].reshape(-1), u, w, after_w[0].reshape(-1), u, w]
            weights += [
                before_u[1].reshape(-1) / 27.0,
                np.full(len(u), 16.0 / 27.0),
                np.full(len(u), 10.0 / 27.0),
                after_w[1].reshape(-1) / 27.0,
                np.full(len(u), 10.0 / 27.0),
                np.full(len(u), 16.0 / 27.0),
            ]

        faces = self._child_faces(topo, he_sharp, face_point, trisect, odd, n_child)
        if odd:  # the three pieces of every sharp edge
            u, w = topo.edges[sharp_ids, 0], topo.edges[sharp_ids, 1]
            t = trisect[sharp_ids]
            sharp_pairs = np.concatenate([np.stack([u, t], 1), np.stack([t, t + 1], 1), np.stack([t + 1, w], 1)])
        else:
            sharp_pairs = topo.edges[sharp_edge]

        rows, cols, weights = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        keep = weights != 0
        return LevelRules(
            faces=faces,
            rows=rows[keep],
            cols=cols[keep],
            weights=weights[keep],
            child_vertex_sharpness=np.concatenate([sharp.vertex, np.zeros(n_child - n_v)]),
            child_edge_sharpness=lambda child: child_edge_ids(child, sharp_pairs),
        )

    @staticmethod
    def _child_faces(topo, he_sharp, face_point, trisect, odd, n_child) -> Faces:
        """One child triangle per parent half-edge (see the module docstring)."""
        src, dst, face = topo.he_src, topo.he_dst, topo.he_face
        n_h = len(src)
        s = np.nonzero(he_sharp)[0]
        if odd:
            e = topo.he_edge[s]
            near_src = trisect[e] + (src[s] != topo.edges[e, 0])  # trisection point near src(s)
            near_dst = trisect[e] + (dst[s] != topo.edges[e, 0])
        # opp(h): the new point on h's side of its edge before the flip. In a face with a sharp
        # half-edge s (odd levels) that is the trisection point of s nearest to the vertex h
        # shares with s: next(s) -> near dst(s), prev(s) -> near src(s).
        opp = face_point[face].copy()
        if odd:
            opp[topo.he_next[s]] = near_dst
            opp[topo.he_prev[s]] = near_src
        tri = np.empty((n_h, 3), dtype=np.int64)
        inner = ~he_sharp
        tri[inner] = np.stack([src[inner], opp[topo.he_twin[inner]], opp[inner]], 1)
        if odd:
            tri[s] = np.stack([near_src, near_dst, src[topo.he_prev[s]]], 1)
        else:
            tri[s] = np.stack([src[s], dst[s], face_point[face[s]]], 1)
        return Faces(corners=tri.reshape(-1), offsets=np.arange(0, 3 * n_h + 1, 3), n_vertices=n_child)


def child_edge_ids(child: Topology, pairs: np.ndarray) -> np.ndarray:
    """Child edge sharpness: infinite on the given vertex pairs, 0 elsewhere."""
    out = np.zeros(child.n_edges)
    if len(pairs):
        e = creases.find_edges(child, pairs)
        out[e[e >= 0]] = creases.INFINITE
    return out


SCHEMES = (Sqrt3,)
