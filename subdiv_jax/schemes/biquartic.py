"""Biquartic dual subdivision (D. Zorin and P. Schroeder, "A unified framework for primal/dual
quadrilateral subdivision schemes", CAGD 18(5), 2001), for polygons of any size.

One step (the construction of the paper's abstract: a refinement followed by averaging steps):

1. bilinear quadrisection ``L``: the old vertices, edge midpoints, face centroids; a quad per face
   corner ``(v, m_e(h), c_f, m_e(prev h))``;
2. three dual averaging passes ``A``: a new vertex at each face's centroid (equal weights on its
   vertices), a new face per fan of faces around each vertex (centroids counter-clockwise, so the
   orientation is kept).

The step map is the product ``A A A L``. We build it on the host with scipy, and the level keeps
one sparse map and the final faces. Topologically it is a dual scheme with Doo-Sabin's
connectivity: one vertex per parent face corner, one face per parent face, edge and vertex.

Regular mask (VERIFIED-DERIV; docs/formulas.md section 8, the Lane-Riesenfeld convolution): in 1-D, the
linear rule ``(1, 2, 1)/2`` convolved with three ``(1, 1)/2`` averages is the degree-4 B-spline
mask ``(1, 5, 10, 10, 5, 1)/16``, with the two rules ``(5, 10, 1)/16`` and ``(1, 10, 5)/16``. On a
regular quad grid the point of the corner of face ``f`` at vertex ``v`` is the tensor product of
``(5, 10, 1)/16`` with itself over the 3x3 block around ``v``: ``100/256`` on ``v``, ``50/256`` on
the two edge neighbours of ``v`` in ``f``, ``25/256`` on the far corner of ``f``, and ``10, 5, 1``
on the rest.

**Not verified.** According to docs/formulas.md section 8 (a recollection, marked UNVERIFIED), the
paper replaces the plain centroid averaging near extraordinary vertices with a valence-dependent
rule chosen for its eigenstructure. We could not read that rule, or any boundary rule the paper may
give: the search found only the paper's abstract and no implementation. This module therefore uses
the **plain centroid averaging at every valence and every face size**, i.e. the unmodified
construction. It is exact in the regular region. Near extraordinary vertices and ``n``-gons it is a
well-defined affine scheme (a convex combination), but it may not be Zorin and Schroeder's biquartic
scheme there. Its face-centred analysis (:mod:`subdiv_jax.analysis.dual`,
docs/analysis_table.md) is numerical, not a proof: it passes Reif's condition, with a regular,
injective characteristic map, around ``n``-gons for ``n = 3 .. 12`` (``lambda_1`` from 0.397 to 0.705).

Boundary (our convention, the one used by ``doo_sabin`` in this package). Each averaging pass
treats the boundary as if the mesh went on with a degenerate ghost row that doubles the boundary:

* every boundary edge adds its midpoint as a vertex of the pass;
* a boundary vertex's face is ``(midpoint of its leaving boundary edge, centroids of its faces in
  fan order, midpoint of its entering boundary edge)``;
* at a corner (a boundary vertex with sharpness ``s > 0``, e.g. ``boundary="edge_and_corner"``)
  the face is also closed with a copy of the vertex, which gets the child sharpness ``s - 1``.

The boundary polygon then goes through the 1-D Lane-Riesenfeld step: linear refinement, then three
midpoint averages. Each step refines it as a uniform quartic B-spline curve: child boundary points
``(5, 10, 1)/16`` and ``(1, 10, 5)/16`` of consecutive boundary vertices, with corners kept fixed.
The mesh keeps its boundary instead of shrinking away from it. Interior creases and interior
corner tags have no rule and are refused (:class:`~subdiv_jax.errors.OptionError`).

Child vertex order: the ``H`` corner points in the parent's corner order (corner ``h`` of
``Faces.corners`` gives child vertex ``h``), then the points the passes add at the boundary (in an
order fixed by the construction: each pass lists its face centroids, then its boundary-edge
midpoints in edge order, then its corner copies), then the parent's unreferenced vertices (weight
1). Child faces: one per fan around the vertices of the second pass, in their order. For a closed
mesh that is ``V`` vertex faces (parent vertex order), then ``E`` quads (edge order), then ``F``
face faces (parent face order; face ``f`` holds the points of its corners). Closed mesh counts:
``V' = sum of face sizes``, ``F' = F + E + V``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import creases
from ..mesh import Faces
from ..topology import Topology, build_topology
from .base import LevelRules, Scheme
from .doo_sabin import (
    boundary_edge_sharpness,
    boundary_half_edges,
    corner_fans,
    fan_polygons,
    fans,
    reject_creases,
    unreferenced,
)

PASSES = 3


def linear_step(topo: Topology) -> tuple[sp.csr_matrix, Faces]:
    """Bilinear quadrisection: vertices ``V`` old, ``E`` edge midpoints, ``F`` centroids; one quad
    per face corner, in corner order."""
    n_v, n_e, n_f = topo.n_vertices, topo.n_edges, topo.n_faces
    sizes = topo.faces.sizes
    rows = np.concatenate(
        [np.arange(n_v), np.repeat(n_v + np.arange(n_e), 2), n_v + n_e + topo.faces.face_of_corner]
    )
    cols = np.concatenate([np.arange(n_v), topo.edges.reshape(-1), topo.faces.corners])
    weights = np.concatenate([np.ones(n_v), np.full(2 * n_e, 0.5), 1.0 / np.repeat(sizes, sizes)])
    m = sp.csr_matrix((weights, (rows, cols)), shape=(n_v + n_e + n_f, n_v))
    quads = np.stack(
        [topo.he_src, n_v + topo.he_edge, n_v + n_e + topo.he_face, n_v + topo.he_edge[topo.he_prev]], 1
    )
    faces = Faces(
        corners=quads.reshape(-1).astype(np.int64),
        offsets=np.arange(0, 4 * len(quads) + 1, 4, dtype=np.int64),
        n_vertices=n_v + n_e + n_f,
    )
    return m, faces


def dual_pass(faces: Faces, sharpness: np.ndarray) -> tuple[sp.csr_matrix, Faces, np.ndarray]:
    """One averaging pass with the boundary rule of the module docstring.

    ``sharpness`` is ``[V]`` vertex sharpness (``> 0``: a corner where the vertex has an open fan).
    Returns the map ``[V_new, V]``, the new faces and the new vertices' sharpness (the corner
    copies carry theirs on; every other vertex is 0).
    """
    topo = build_topology(faces)
    n_f = topo.n_faces
    fan = fans(topo)
    sizes = faces.sizes
    hb = boundary_half_edges(topo)
    nb = len(hb)
    mid = np.full(len(topo.he_src), -1, dtype=np.int64)
    mid[hb] = n_f + np.arange(nb)
    corner = corner_fans(fan, sharpness, n_f + nb)
    has = corner >= 0
    n_new = n_f + nb + int(has.sum())
    rows = np.concatenate([faces.face_of_corner, np.repeat(n_f + np.arange(nb), 2), corner[has]])
    ends = np.stack([topo.he_src[hb], topo.he_dst[hb]], 1).reshape(-1)
    cols = np.concatenate([faces.corners, ends, fan.vertex[has]])
    weights = np.concatenate([1.0 / np.repeat(sizes, sizes), np.full(2 * nb, 0.5), np.ones(int(has.sum()))])
    m = sp.csr_matrix((weights, (rows, cols)), shape=(n_new, topo.n_vertices))
    last_in = topo.he_prev[fan.last]
    corners, face_sizes = fan_polygons(
        fan, topo.he_face[fan.half_edges], mid[fan.first], mid[last_in], corner
    )
    new_faces = Faces(
        corners=corners.astype(np.int64),
        offsets=np.concatenate([[0], np.cumsum(face_sizes)]).astype(np.int64),
        n_vertices=int(n_new),
    )
    new_sharpness = np.zeros(n_new)
    new_sharpness[corner[has]] = sharpness[fan.vertex[has]]
    return m, new_faces, new_sharpness


class Biquartic(Scheme):
    """Biquartic dual subdivision as bilinear quadrisection plus three centroid-averaging passes,
    with plain averaging at extraordinary vertices (see the module docstring for what that leaves
    out) and a quartic B-spline boundary. No options."""

    NAME = "biquartic"
    ARITY = None
    DUAL = True



    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils and faces of one biquartic step (the product of the four simple maps)."""
        reject_creases(topo, sharp, self.NAME)
        m, faces = linear_step(topo)
        vertex_s = np.concatenate([sharp.vertex, np.zeros(faces.n_vertices - topo.n_vertices)])
        for _ in range(PASSES):
            a, faces, vertex_s = dual_pass(faces, vertex_s)
            m = (a @ m).tocsr()
        lone = unreferenced(topo)
        n_main = m.shape[0]
        m = m.tocoo()
        n_child = n_main + len(lone)
        child_s = np.concatenate([creases.decrement(vertex_s), np.zeros(len(lone))])
        return LevelRules(
            faces=Faces(corners=faces.corners, offsets=faces.offsets, n_vertices=int(n_child)),
            rows=np.concatenate([m.row.astype(np.int64), n_main + np.arange(len(lone))]),
            cols=np.concatenate([m.col.astype(np.int64), lone]),
            weights=np.concatenate([m.data, np.ones(len(lone))]),
            child_vertex_sharpness=child_s,
            child_edge_sharpness=boundary_edge_sharpness,
        )


SCHEMES = (Biquartic,)
