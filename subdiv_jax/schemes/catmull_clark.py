"""Catmull-Clark subdivision (E. Catmull, J. Clark, "Recursively generated B-spline surfaces on
arbitrary topological meshes", CAD 10(6), 1978), with OpenSubdiv 3.6's Catmark rules.

Any polygons come in; after one level every face is a quad.

Topology: face ``f`` with corners ``c_0 .. c_{k-1}`` (half-edge ``i`` runs ``c_i -> c_{i+1}``
along edge ``e_i``) becomes the quads ``(c_i, V + e_i, V + E + f, V + e_{i-1})``, one per corner,
numbered like the corners (child face ``offsets[f] + i``). Vertices: the ``V`` old vertices in
their order, then one per edge (``V + e``, the topology's edge order), then one per face
(``V + E + f``).

Masks (smooth parts; boundaries, creases, corners and semi-sharp blends come from
:mod:`subdiv_jax.creases`, shared with Loop, as in OpenSubdiv):

* face point: the centroid of the face;
* edge point: ``1/4`` on each end and ``1/4`` on each of the two face points; crease and boundary
  edges the midpoint;
* vertex point of valence ``n``: ``(n - 2)/n v + 1/n^2 sum(edge neighbours) + 1/n^2 sum(face
  points)``; crease and boundary vertices ``1/8, 3/4, 1/8``; corners fixed.

Triangles use the same rules (OpenSubdiv's ``TRI_SUB_CATMARK``).
"""

from __future__ import annotations

import numpy as np

from .. import creases
from .. import rings as ring_data
from ..mesh import Faces
from ..topology import Topology
from .base import LevelRules, Scheme


def child_faces(topo: Topology) -> Faces:
    """One quad per corner of every face (see the module docstring for the order)."""
    v, e = topo.n_vertices, topo.n_edges
    corner = topo.he_src
    mid_next = v + topo.he_edge
    mid_prev = v + topo.he_edge[topo.he_prev]
    centre = v + e + topo.he_face
    quads = np.stack([corner, mid_next, centre, mid_prev], axis=1).reshape(-1)
    n = len(corner)
    return Faces(corners=quads, offsets=np.arange(0, 4 * n + 1, 4), n_vertices=v + e + topo.n_faces)


def child_edges(topo: Topology) -> tuple[np.ndarray, np.ndarray]:
    """``(he_edge, edges)`` of the quad split, derived from the parent without a sort: first the
    halves ``(u, V + e)`` in the parent's vertex-edge order, then ``(V + e, V + E + f)`` for each
    face ``f`` of each edge ``e``, by edge and face."""
    n_v, n_e = topo.n_vertices, topo.n_edges
    offsets, pair_edge, _ = topo.vertex_edges
    halves = np.stack([np.repeat(np.arange(n_v), np.diff(offsets)), n_v + pair_edge], axis=1)
    he = topo.edge_he.copy()
    face = np.where(he >= 0, topo.he_face[np.maximum(he, 0)], -1)
    swap = (he[:, 1] >= 0) & (face[:, 1] < face[:, 0])
    he[swap] = he[swap][:, ::-1]
    flat = he.reshape(-1)
    flat = flat[flat >= 0]  # the half-edges of the parent, by edge then face
    spoke = np.empty(len(flat), dtype=np.int64)
    spoke[flat] = len(halves) + np.arange(len(flat))
    spokes = np.stack([n_v + topo.he_edge[flat], n_v + n_e + topo.he_face[flat]], axis=1)
    ps, pd = topo.he_end_pairs
    prev = topo.he_prev
    he_edge = np.stack([ps, spoke, spoke[prev], pd[prev]], axis=1).reshape(-1)
    return he_edge, np.concatenate([halves, spokes])


def child_rings(topo: Topology, sharp: creases.Sharpness, vertex_sharpness: np.ndarray) -> ring_data.Rings:
    """The rings of the quad split's vertices (:class:`subdiv_jax.rings.Rings`, ``vertex_sharpness``
    ``[V + E + F]`` the child's), read from the parent ``topo`` with its sharpness ``sharp``.

    Child half-edge ``4h`` runs along parent half-edge ``h``, so old vertex ``v`` has the edge points
    of its parent ring, in the same order and from the same start, with the face points of the
    faces between (``d_i``). Edge point ``V + e``, with ``e``'s half-edges ``h`` (``a -> b``, face
    ``f``) and ``g`` (the other way, face ``f'``): ``b, V + E + f, a, V + E + f'`` with the quad corners
    ``V + e(next h), V + e(prev h), V + e(next g), V + e(prev g)``, its child half-edges
    ``4 next(h) + 3, 4 h + 1, ...``, started at the smallest; on a boundary the first three, open
    after ``a``. Face point ``V + E + f`` of corners ``c_i`` (half-edges ``h_i``): ``V + e(prev h_i)``
    with the corners ``c_i``, from ``i = 0``. Sharp: the halves of sharp parent edges
    (:func:`subdiv_jax.rings.half_sharp`)."""
    n_v, n_e = topo.n_vertices, topo.n_edges
    half = ring_data.half_sharp(topo, sharp)
    offsets, _, ring_f = topo.rings
    has = ring_f >= 0
    even = (np.diff(offsets), n_v + topo.ring_edges, has, np.where(has, n_v + n_e + ring_f, -1),
            half[ring_data.ring_pairs(topo)])
    h, g = topo.edge_he[:, 0], topo.edge_he[:, 1]
    inner = g >= 0
    g = np.where(inner, g, h)  # boundary rows: the last entry is cut off below
    mid = n_v + topo.he_edge
    centre = n_v + n_e + topo.he_face
    nxt, prv = topo.he_next, topo.he_prev
    at_src, at_dst = topo.he_end_pairs
    nbr = np.stack([topo.he_dst[h], centre[h], topo.he_src[h], centre[g]], axis=1)
    diag = np.stack([mid[nxt[h]], mid[prv[h]], mid[nxt[g]], mid[prv[g]]], axis=1)
    sharp_e = np.zeros((n_e, 4), dtype=bool)
    sharp_e[:, 0] = half[at_dst[h]]
    sharp_e[:, 2] = half[at_src[h]]
    key = np.stack([4 * nxt[h] + 3, 4 * h + 1, 4 * nxt[g] + 3, 4 * g + 1], axis=1)
    key[~inner] = np.arange(4)  # an open fan starts at its boundary edge, to b
    nbr, diag, sharp_e = ring_data.rotated([nbr, diag, sharp_e], key)
    has_face = np.ones((n_e, 4), dtype=bool)
    has_face[~inner, 2] = False
    diag[~inner, 2] = -1
    if inner.all():
        odd = (np.full(n_e, 4), nbr.reshape(-1), has_face.reshape(-1), diag.reshape(-1), sharp_e.reshape(-1))
    else:
        keep = np.ones((n_e, 4), dtype=bool)
        keep[~inner, 3] = False
        odd = (np.where(inner, 4, 3), nbr[keep], has_face[keep], diag[keep], sharp_e[keep])
    n_h = len(topo.he_src)
    faces = (topo.faces.sizes, mid[prv], np.ones(n_h, dtype=bool), topo.he_src, np.zeros(n_h, dtype=bool))
    return ring_data.assemble([even, odd, faces], vertex_sharpness, quads=True)


class CatmullClark(Scheme):
    """Catmull-Clark subdivision of any polygon mesh (no options)."""

    NAME = "catmull_clark"
    ARITY = None
    LEARNABLE_SHARPNESS = True
    PATCH = "bicubic"

    def limit_masks(self, topo: Topology, sharp: creases.Sharpness, level: int):
        """Catmull-Clark's limit masks (:mod:`subdiv_jax.limit`)."""
        from ..limit import catmark_masks

        return catmark_masks(self, topo, sharp, level)

    def child_limit_masks(self, topo: Topology, sharp: creases.Sharpness, step: LevelRules, level: int):
        """The limit masks of the split of ``topo`` from its rings (:func:`child_rings`)."""
        from ..limit import catmark_child_masks

        return catmark_child_masks(child_rings(topo, sharp, step.child_vertex_sharpness))

    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils of one Catmull-Clark level with the given sharpness."""
        n_v, n_e, n_f = topo.n_vertices, topo.n_edges, topo.n_faces
        sizes = topo.faces.sizes
        # Face points, as weights on the corners; reused (expanded) by the edge and vertex masks.
        face_of = topo.he_face
        corner_w = 1.0 / sizes[face_of]

        # Edge points: ends (1/4 each when smooth, 1/2 when sharp) plus 1/4 of each face point.
        p = creases.edge_crease_fraction(topo, sharp)
        end_w = 0.5 * p + 0.25 * (1 - p)
        e_rows = [np.repeat(n_v + np.arange(n_e), 2)]
        e_cols = [topo.edges.reshape(-1)]
        e_w = [np.repeat(end_w, 2)]
        for side in (0, 1):
            he = topo.edge_he[:, side]
            has = he >= 0
            faces = topo.he_face[he[has]]
            rows, cols, w = _expand_faces(topo, faces, 0.25 * (1 - p[has]), corner_w)
            e_rows.append(n_v + np.nonzero(has)[0][rows])
            e_cols.append(cols)
            e_w.append(w)

        # Vertex points.
        masks = creases.vertex_masks(topo, sharp)
        _, _, other = topo.vertex_edges
        n = topo.valence.astype(np.float64)
        safe = np.maximum(n, 1)
        pair_v = np.repeat(np.arange(n_v), topo.valence)
        centre = masks.smooth * (n - 2) / safe + masks.center
        nbr = masks.smooth[pair_v] / safe[pair_v] ** 2 + masks.neighbor
        # Face points around each vertex: one per outgoing half-edge.
        src = topo.he_src
        f_rows, f_cols, f_w = _expand_faces(topo, face_of, masks.smooth[src] / safe[src] ** 2, corner_w)
        f_rows = src[f_rows]

        # The face points themselves: rows V + E + f.
        h = np.arange(len(src))
        rows = np.concatenate([np.arange(n_v), pair_v, f_rows, *e_rows, n_v + n_e + face_of])
        cols = np.concatenate([np.arange(n_v), other, f_cols, *e_cols, src])
        weights = np.concatenate([centre, nbr, f_w, *e_w, corner_w[h]])
        return LevelRules(
            faces=child_faces(topo),
            rows=rows,
            cols=cols,
            weights=weights,
            child_vertex_sharpness=creases.child_vertex_sharpness(sharp.vertex, n_e + n_f),
            child_edge_sharpness=lambda child: creases.child_edge_sharpness(topo, sharp, child),
            child_edges=lambda: child_edges(topo),
        )


def _expand_faces(topo: Topology, faces: np.ndarray, scale: np.ndarray, corner_w: np.ndarray):
    """COO ``(item, corner vertex, weight)`` of ``scale[i] * centroid(faces[i])`` for every item."""
    offsets = topo.faces.offsets
    sizes = topo.faces.sizes[faces]
    item = np.repeat(np.arange(len(faces)), sizes)
    start = np.repeat(offsets[faces], sizes)
    corner = start + np.arange(len(item)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    return item, topo.faces.corners[corner], scale[item] * corner_w[corner]


SCHEMES = (CatmullClark,)
