"""Midpoint (linear) subdivision of triangle meshes: the 1-to-4 split with edge midpoints.

The reference for the triangle schemes: it moves nothing, so its refined mesh is the input surface
itself, split. The same rule as ``igl.upsample``, ``trimesh.remesh.subdivide`` and pymeshlab's
``meshing_surface_subdivision_midpoint``.

Topology: Loop's 1-to-4 split (:func:`subdiv_jax.schemes.loop.child_faces`): triangle
``(a, b, c)`` gives ``(a, ab, ca)``, ``(b, bc, ab)``, ``(c, ca, bc)``, ``(ab, bc, ca)`` as child
faces ``4f .. 4f+3``. Vertices: the ``V`` old vertices in their order (unchanged), then one per
edge in the topology's edge order (``V + e``, the midpoint ``1/2, 1/2`` of edge ``e``).

Boundaries need no rule of their own, and crease and corner tags have no effect (every new
point is already on its edge); the tags are still handed down (halves of an edge get
``s - 1``), so the plan's sharpness stays consistent from level to level.
"""

from __future__ import annotations

import numpy as np

from .. import creases
from ..topology import Topology
from .base import LevelRules, Scheme
from .loop import child_edges, child_faces


class Midpoint(Scheme):
    """Linear 1-to-4 subdivision: old vertices kept, edge points at the edge midpoints.
    No options."""

    NAME = "midpoint"
    ARITY = (3,)
    REGULAR_VALENCE = 6
    INTERPOLATING = (
        "the midpoint scheme's limit surface is the cage itself, flat on each face: it has no "
        "tangent plane at a vertex (use face normals)"
    )

    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        n_v, n_e = topo.n_vertices, topo.n_edges
        e_rows = np.repeat(n_v + np.arange(n_e), 2)
        return LevelRules(
            faces=child_faces(topo),
            rows=np.concatenate([np.arange(n_v), e_rows]),
            cols=np.concatenate([np.arange(n_v), topo.edges.reshape(-1)]),
            weights=np.concatenate([np.ones(n_v), np.full(2 * n_e, 0.5)]),
            child_vertex_sharpness=creases.child_vertex_sharpness(sharp.vertex, n_e),
            child_edge_sharpness=lambda child: creases.child_edge_sharpness(topo, sharp, child),
            child_edges=lambda: child_edges(topo),
        )


SCHEMES = (Midpoint,)
