"""Midedge subdivision (J. Peters and U. Reif, "The simplest subdivision scheme for smoothing
polyhedra", ACM TOG 16(4), 1997), for polygons of any size.

Rules:

* New vertices are the edge midpoints ``(u + w) / 2`` (docs/formulas.md section 7, the topology
  VERIFIED-SRC in OpenMesh's ``MidpointT``). Peters and Reif's abstract says the paper both
  "analyze[s] and improve[s] the construction". The improvement is an affine combination of an
  ``n``-gon's vertices with cosine weights, meant to replace the midpoints next to the
  ``n``-gons. **We could not recover those weights** (neither the paper text nor any
  implementation was found), so this module implements the plain midpoint rule everywhere: the
  construction that the paper analyses and shows to be C1 for generic data. Its subdominant
  eigenvalue at an ``n``-gon is ``cos^2(pi / n)`` per two steps (1/2 at ``n = 4``), which
  flattens large ``n``-gons more slowly than the improved rule would. The face-centred analysis
  (:mod:`subdiv_jax.analysis.dual`, docs/analysis_table.md) confirms that value, and finds that
  at ``n = 3`` the value, 1/4, is not a simple pair (Reif's condition fails there); it passes at
  ``n = 4 .. 12``.
* Faces: one per old face (its edge points in its corner order) and one per fan of faces around an
  old vertex (the edge points of its edges, counter-clockwise, so the orientation is kept). After
  one step every interior vertex has valence 4. Two steps of the rule on a regular quad grid give
  the four-direction box spline mask ``1/2, 1/4, 1/4`` (a C1 piecewise quadratic).

Boundary (our convention; docs/formulas.md: not recovered. OpenMesh builds no faces at boundary vertices,
and the boundary then "fragments"). Boundary edges keep their midpoints. A boundary vertex's face is
closed by a new *boundary vertex point*: ``(m_e0, ..., m_ek, v')``, where ``m_e0 .. m_ek`` are the
midpoints of its edges in fan order, from the boundary edge leaving ``v`` to the boundary edge
entering it. ``v'`` follows the library's crease masks (:mod:`subdiv_jax.creases`, as for
Loop and Catmull-Clark): ``3/4 v + 1/8 (a + b)`` over the two boundary neighbours, and ``v`` at a
corner (``boundary="edge_and_corner"`` corners, non-manifold vertices, boundary vertices tagged
sharp). Each step therefore refines the boundary polygon as a cubic B-spline curve: boundary vertex
points ``(1, 6, 1)/8``, boundary edge points ``(1, 1)/2``. The limit boundary is the cubic B-spline of
the boundary polygon, interpolating the corners. Without the vertex point the boundary polygon
would keep its number of points, and repeated midpoints would shrink it to a point.
Interior creases and interior corner tags have no midedge rule and are refused
(:class:`~subdiv_jax.errors.OptionError`).

Child vertex order: the ``E`` edge points in the parent's edge order, then one boundary vertex point
per open fan (fans in vertex order), then the parent's unreferenced vertices (weight 1). Child face
order: the ``F`` face faces, then the vertex faces in vertex order. A vertex face of only two
corners (a vertex of a two-face closed fan) is left out. Closed mesh counts: ``V' = E``,
``F' = F + V``.
"""

from __future__ import annotations

import numpy as np

from .. import creases
from ..mesh import Faces
from ..topology import Topology
from .base import LevelRules, Scheme
from .doo_sabin import (
    boundary_edge_sharpness,
    child_sharpness,
    fan_polygons,
    fans,
    reject_creases,
    unreferenced,
)


class Midedge(Scheme):
    """Peters-Reif midedge subdivision with plain midpoints (see the module docstring for what
    that leaves out) and a cubic B-spline boundary. No options."""

    NAME = "midedge"
    ARITY = None
    DUAL = True



    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils and faces of one midedge step."""
        reject_creases(topo, sharp, self.NAME)
        n_e = topo.n_edges
        fan = fans(topo)

        # Edge points.
        rows = [np.repeat(np.arange(n_e), 2)]
        cols = [topo.edges.reshape(-1)]
        weights = [np.full(2 * n_e, 0.5)]

        # Boundary vertex points, one per open fan: the crease (or corner) mask of its vertex.
        point = np.full(fan.n_fans, -1, dtype=np.int64)
        point[fan.open] = n_e + np.arange(int(fan.open.sum()))
        op = np.nonzero(fan.open)[0]
        masks = creases.vertex_masks(topo, sharp)
        offsets, _, other = topo.vertex_edges
        v = fan.vertex[op]
        deg = offsets[v + 1] - offsets[v]
        pair = np.repeat(offsets[v], deg) + np.arange(int(deg.sum())) - np.repeat(np.cumsum(deg) - deg, deg)
        rows += [point[op], np.repeat(point[op], deg)]
        cols += [v, other[pair]]
        weights += [masks.center[v], masks.neighbor[pair]]
        # At a non-manifold vertex every edge is sharp and the rule is a corner (neighbour weights 0).

        lone = unreferenced(topo)
        first_lone = n_e + len(op)
        rows.append(first_lone + np.arange(len(lone)))
        cols.append(lone)
        weights.append(np.ones(len(lone)))
        n_child = first_lone + len(lone)

        # Faces: one per face (edge points in corner order), one per fan.
        edge = topo.he_edge
        last_in = topo.he_prev[fan.last]
        v_corners, v_sizes = fan_polygons(fan, edge[fan.half_edges], None, edge[last_in], point)
        faces = Faces(
            corners=np.concatenate([edge, v_corners]).astype(np.int64),
            offsets=np.concatenate([[0], np.cumsum(np.concatenate([topo.faces.sizes, v_sizes]))]).astype(
                np.int64
            ),
            n_vertices=int(n_child),
        )
        return LevelRules(
            faces=faces,
            rows=np.concatenate(rows),
            cols=np.concatenate(cols),
            weights=np.concatenate(weights),
            child_vertex_sharpness=child_sharpness(n_child, point, fan, sharp.vertex),
            child_edge_sharpness=boundary_edge_sharpness,
        )


SCHEMES = (Midedge,)
