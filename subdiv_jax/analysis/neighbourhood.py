"""The neighbourhoods of the analysis on the canonical meshes (:mod:`subdiv_jax.neighbourhood`),
and the local matrix found on them.

The canonical breadth-first numbering of the face rings ``N_k`` around a vertex
(:func:`walk_from`), the match of a child neighbourhood to its parent, and the block of a
refinement matrix between the two when ``N_k`` is invariant (:func:`invariant_block`), kept with
its neighbourhood in a :class:`LocalMatrix`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import shortest_path

from ..mesh import Faces
from ..neighbourhood import closed_block

MAX_RING = 4


@dataclass(frozen=True)
class LocalMatrix:
    """A local subdivision matrix and where it came from.

    Attributes:
        matrix: ``[N, N]`` map from the parent neighbourhood to the child neighbourhood.
        ring: ``k`` of the invariant neighbourhood ``N_k`` (curves: the half-width).
        steps: refinement steps in one application (2 for sqrt(3)).
        layer: ``[N]`` face-ring (curves: index distance) of each neighbourhood vertex.
        faces: ``[F, k]`` faces of the canonical mesh inside the neighbourhood, in neighbourhood
            numbering, mixed polygons padded with their first corner (``None`` for curves).
        mesh_faces: the canonical mesh (``Faces``), ``parent``: its vertex of each row,
            ``child``: the child vertex of each row (surfaces; ``None`` for curves).
        face_centred: the neighbourhood is centred on an ``n``-gon (dual schemes; ``layer`` 0 is
            its corners) rather than on a vertex.
    """

    matrix: np.ndarray
    ring: int
    steps: int
    layer: np.ndarray
    faces: np.ndarray | None = None
    mesh_faces: Faces | None = None
    parent: np.ndarray | None = None
    child: np.ndarray | None = None
    face_centred: bool = False


def ring_walk(topo, centre: int, start: int, depth: int) -> tuple[np.ndarray, np.ndarray]:
    """Canonical numbering of the face rings ``N_0 .. N_depth`` around ``centre``: breadth first
    over faces, each vertex's faces counter-clockwise from the face it was found through, each
    face's corners in order after that vertex; the centre starts at its ring position ``start``.
    Returns ``(vertices, layer)`` in that order (a small mesh: plain Python over its vertices)."""
    offsets, _, ring_f = topo.rings
    return walk_from(topo, [centre], int(ring_f[offsets[centre] + start]), depth)


def walk_from(topo, seeds, face: int, depth: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ring_walk` from the layer-0 vertices ``seeds`` (in that order), all found through
    ``face``: the centre, or the corners of a central face (:mod:`subdiv_jax.analysis.dual`)."""
    offsets, _, ring_f = topo.rings
    corners, foff = topo.faces.corners, topo.faces.offsets
    layer = {int(v): 0 for v in seeds}
    order = [int(v) for v in seeds]
    found_via = {v: face for v in order}
    i = 0
    while i < len(order):
        u = order[i]
        i += 1
        if layer[u] >= depth:
            continue
        fs = [int(x) for x in ring_f[offsets[u] : offsets[u + 1]] if x >= 0]
        k = fs.index(found_via[u])
        for f in fs[k:] + fs[:k]:
            cs = corners[foff[f] : foff[f + 1]].tolist()
            j = cs.index(u)
            for w in cs[j + 1 :] + cs[:j]:
                if w not in layer:
                    layer[w] = layer[u] + 1
                    found_via[w] = f
                    order.append(w)
    return np.array(order), np.array([layer[v] for v in order])


def child_start_vertex(child_topo, parent_topo, centre: int) -> int | None:
    """Ring position (in the child) of the child neighbour of the centre that lies on the unique
    shortest child path to the parent's first neighbour; ``None`` when that path is not unique."""
    p_off, p_ring, _ = parent_topo.rings
    s = int(p_ring[p_off[centre]])
    e = child_topo.edges
    n = child_topo.n_vertices
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    dist = shortest_path(g, directed=False, unweighted=True, indices=s)
    c_off, c_ring, _ = child_topo.rings
    nbrs = c_ring[c_off[centre] : c_off[centre + 1]]
    hits = np.nonzero(dist[nbrs] == dist[centre] - 1)[0]
    return int(hits[0]) if len(hits) == 1 else None


def _edge_set(topo, vertices: np.ndarray) -> set:
    label = -np.ones(topo.n_vertices, dtype=np.int64)
    label[vertices] = np.arange(len(vertices))
    e = label[topo.edges]
    e = e[(e >= 0).all(axis=1)]
    return {(min(a, b), max(a, b)) for a, b in e.tolist()}


def invariant_block(s, k: int, parent: tuple, child: tuple):
    """The block of the refinement matrix ``s`` from the parent neighbourhood ``N_k`` to the
    child's: ``(block [n, n], None)``, or ``(None, why not)`` when the two differ in size, layers
    or structure, or the child's rows reach outside ``N_k``. ``parent``, ``child``: ``(topology,
    vertices, layer of each vertex)``."""
    parent_topo, pv, p_layer = parent
    child_topo, cv, c_layer = child
    if len(pv) != len(cv) or not np.array_equal(p_layer, c_layer):
        return None, f"the child neighbourhood N_{k} has {len(cv)} vertices, the parent's {len(pv)}"
    sub = closed_block(s, cv, pv)
    if sub is None:
        return None, f"the refined N_{k} depends on vertices outside N_{k}"
    if not _same_structure(parent_topo, pv, child_topo, cv):
        return None, f"the child and parent neighbourhoods N_{k} are not alike"
    return sub, None


def _same_structure(pt, pv, ct, cv) -> bool:
    return _edge_set(pt, pv) == _edge_set(ct, cv)


def faces_among(topo, vertices: np.ndarray) -> np.ndarray:
    label = -np.ones(topo.n_vertices, dtype=np.int64)
    label[vertices] = np.arange(len(vertices))
    f = pad_first(topo.faces.as_array())  # mixed polygons: padded with their first corner
    f = label[f]
    return f[(f >= 0).all(axis=1)]


def pad_first(faces: np.ndarray) -> np.ndarray:
    """``[F, k]`` faces with ``-1`` padding replaced by each face's first corner (a repeated
    corner adds nothing to a signed area or an outline)."""
    return np.where(faces < 0, faces[:, :1], faces)
