"""Sharp and semi-sharp features, shared by every scheme: tags, vertex rules and their blends.

The rules are OpenSubdiv's (Sdc, crease method "uniform"):

* Sharpness ``s >= 10`` is infinite (as in OpenSubdiv); ``s <= 0`` is smooth.
* Boundary edges are infinitely sharp. With ``boundary="edge_and_corner"``, topological corners
  (one face, two edges) get infinite vertex sharpness. Non-manifold vertices (several fans) are
  made infinitely sharp corners.
* Vertex rule from its own sharpness and the number ``k`` of incident edges with ``s > 0``:
  vertex sharpness > 0 or ``k >= 3``: corner; ``k == 2``: crease; ``k <= 1``: smooth (a dart,
  ``k == 1``, is smooth).
* Children: both child edges of an edge and the child of a vertex get ``s - 1`` (``0`` once
  ``s <= 1``; infinite stays infinite); edges and vertices created inside faces are smooth.
  With ``crease_method="chaikin"`` the half of edge ``e`` at vertex ``v`` first averages
  ``s' = 3/4 s_e + 1/4 mean(other semi-sharp edges at v)`` (``s' = s_e`` when ``e`` is the only
  one), then takes ``max(s' - 1, 0)``; vertex sharpness still decrements.
* Edge points: the crease (midpoint) rule while ``s >= 1`` (with Chaikin also when both child
  halves stay sharp), ``s * crease + (1 - s) * smooth`` otherwise for ``0 < s``.
* Vertex points: if the parent rule is smooth or a dart, the smooth mask. Otherwise the parent mask
  ``M_p`` (crease or corner); if the child rule differs, ``w * M_p + (1 - w) * M_c`` where ``w`` is
  the mean of the parent sharpnesses that fall to zero (the vertex's own and those of incident
  edges with ``0 < s <= 1``; with Chaikin, of edges whose child half at the vertex becomes
  smooth), clamped to 1.
* Crease mask ``3/4 v + 1/8 (a + b)`` over the far ends of the two sharp edges; corner mask ``v``.

A scheme supplies the smooth masks; this module says how much of them to use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SharpnessError
from .topology import Topology

INFINITE = np.inf
_OPENSUBDIV_INFINITE = 10.0

SMOOTH, CREASE, CORNER = 0, 1, 2


def normalise(s: np.ndarray) -> np.ndarray:
    """Sharpness as float64 with values ``>= 10`` made infinite (OpenSubdiv's convention)."""
    s = np.asarray(s, dtype=np.float64)
    return np.where(s >= _OPENSUBDIV_INFINITE, INFINITE, s)


def decrement(s: np.ndarray) -> np.ndarray:
    """Child sharpness of the uniform rule: ``s - 1``, 0 once ``s <= 1``, infinite stays infinite."""
    return np.where(s > 1.0, s - 1.0, 0.0)


CREASE_METHODS = ("uniform", "chaikin")


@dataclass(frozen=True)
class Sharpness:
    """Sharpness of one level: ``vertex [V]`` and ``edge [E]`` (edge order of the topology), and
    how it passes to the children: ``method`` ``"uniform"`` or ``"chaikin"``."""

    vertex: np.ndarray
    edge: np.ndarray
    method: str = "uniform"


@dataclass(frozen=True)
class VertexMasks:
    """How each vertex point mixes the scheme's smooth mask with crease and corner masks.

    ``row(v) = smooth[v] * Smooth(v) + center[v] * v + sum_p neighbor[p] * other_end[p]`` over the
    vertex-edge incidence pairs ``p`` of ``Topology.vertex_edges``.
    """

    smooth: np.ndarray
    center: np.ndarray
    neighbor: np.ndarray


def initial_sharpness(
    topo: Topology,
    *,
    boundary: str,
    creases=None,
    crease_sharpness=None,
    corners=None,
    corner_sharpness=None,
    crease_method: str = "uniform",
) -> tuple[Sharpness, dict]:
    """Level-0 sharpness from tags, boundary mode and non-manifold vertices.

    Returns the sharpness and a report ``{"nonmanifold_vertices": [...], "corners": [...]}``.

    Raises:
        SharpnessError: a crease pair that is not an edge, a bad vertex index, negative or NaN
            sharpness, or mismatched lengths.
    """
    n_v, n_e = topo.n_vertices, topo.n_edges
    edge_s = np.zeros(n_e)
    vert_s = np.zeros(n_v)
    if creases is not None and len(creases):
        pairs = crease_pairs(creases)
        s = _tag_values(crease_sharpness, len(pairs), "crease_sharpness", "creases")
        if np.any((pairs < 0) | (pairs >= n_v)):
            i = int(np.nonzero(np.any((pairs < 0) | (pairs >= n_v), axis=1))[0][0])
            raise SharpnessError(f"crease {i} {pairs[i].tolist()} refers to a vertex outside [0, {n_v})")
        e = find_edges(topo, pairs)
        if np.any(e < 0):
            i = int(np.nonzero(e < 0)[0][0])
            raise SharpnessError(f"crease {i} {pairs[i].tolist()} is not an edge of the mesh")
        np.maximum.at(edge_s, e, s)
    if corners is not None and len(np.atleast_1d(corners)):
        idx = _indices(np.atleast_1d(np.asarray(corners)), "corners").reshape(-1)
        s = _tag_values(corner_sharpness, len(idx), "corner_sharpness", "corners")
        if np.any((idx < 0) | (idx >= n_v)):
            i = int(np.nonzero((idx < 0) | (idx >= n_v))[0][0])
            raise SharpnessError(f"corner {i} is vertex {int(idx[i])}, outside [0, {n_v})")
        np.maximum.at(vert_s, idx, s)
    edge_s[topo.boundary_edge] = INFINITE
    nonmanifold = topo.nonmanifold_vertex
    vert_s[nonmanifold] = INFINITE
    topo_corner = np.zeros(n_v, dtype=bool)
    if boundary == "edge_and_corner":
        topo_corner = (topo.vertex_n_faces == 1) & (topo.valence == 2)
        vert_s[topo_corner] = INFINITE
    report = {
        "nonmanifold_vertices": np.nonzero(nonmanifold)[0].tolist(),
        "boundary_corners": np.nonzero(topo_corner)[0].tolist(),
    }
    return Sharpness(vertex=vert_s, edge=edge_s, method=crease_method), report


def _tag_values(values, n: int, name: str, what: str) -> np.ndarray:
    if values is None:
        return np.full(n, INFINITE)
    s = np.broadcast_to(np.asarray(values, dtype=np.float64), (n,)) if np.ndim(values) == 0 else np.asarray(values, dtype=np.float64)
    if s.shape != (n,):
        raise SharpnessError(f"{name} has {s.size} values for {n} {what}")
    if np.any(~(s >= 0)):
        i = int(np.nonzero(~(s >= 0))[0][0])
        raise SharpnessError(f"{name}[{i}] = {s[i]}: sharpness must be >= 0 (and not NaN)")
    return normalise(s)


def find_edges(topo: Topology, pairs: np.ndarray) -> np.ndarray:
    """Edge index of each vertex pair ``[N, 2]`` (either order), ``-1`` where not an edge."""
    n = np.int64(topo.n_vertices)
    keys = topo.edges[:, 0] * n + topo.edges[:, 1]
    q = np.minimum(pairs[:, 0], pairs[:, 1]) * n + np.maximum(pairs[:, 0], pairs[:, 1])
    pos = np.searchsorted(keys, q)
    pos_c = np.minimum(pos, len(keys) - 1)
    return np.where(keys[pos_c] == q, pos_c, -1)


def pair_child_sharpness(topo: Topology, sharp: Sharpness) -> np.ndarray:
    """``[2E]`` sharpness of the child half of each edge at each end, over the vertex-edge pairs of
    ``Topology.vertex_edges`` (the half of edge ``pair_edge[p]`` attached to its end ``vertex[p]``)."""
    offsets, pair_edge, _ = topo.vertex_edges
    s = sharp.edge[pair_edge]
    if sharp.method == "uniform" or not _semi_sharp(s):
        return decrement(s)
    n_v = topo.n_vertices
    vertex_of = np.repeat(np.arange(n_v), np.diff(offsets))
    semi = (s > 0) & np.isfinite(s)
    total = np.bincount(vertex_of, weights=np.where(semi, s, 0.0), minlength=n_v)[vertex_of]
    count = np.bincount(vertex_of, weights=semi, minlength=n_v)[vertex_of]
    others = np.where(count > 1, (total - s) / np.maximum(count - 1, 1), s)
    averaged = np.where(semi & (count > 1), 0.75 * s + 0.25 * others, s)
    out = np.where(s >= INFINITE, INFINITE, np.maximum(averaged - 1.0, 0.0))
    out = np.where(s <= 0, 0.0, out)
    return np.where(topo.valence[vertex_of] < 2, decrement(s), out)


def edge_crease_fraction(topo: Topology, sharp: Sharpness) -> np.ndarray:
    """``[E]`` weight of the crease (midpoint) mask in each edge point: ``min(s, 1)``, or 1 with
    Chaikin where both child halves stay sharp."""
    p = np.clip(sharp.edge, 0.0, 1.0)
    if sharp.method == "chaikin" and _semi_sharp(sharp.edge):
        child = pair_child_sharpness(topo, sharp)[topo.edge_end_pairs]
        p = np.where((sharp.edge > 0) & (child > 0).all(axis=1), 1.0, p)
    return p


def child_edge_sharpness(parent: Topology, sharp: Sharpness, child: Topology) -> np.ndarray:
    """Sharpness of the child edges of a primal split whose child vertices are the parent's
    ``V`` vertices followed by one per parent edge: a child edge ``(u, V + e)`` is the half of
    edge ``e`` at ``u``; every other child edge lies inside a face and is smooth."""
    if not sharp.edge.any():
        return np.zeros(child.n_edges)
    u, w = child.edges[:, 0], child.edges[:, 1]
    v, e = parent.n_vertices, parent.n_edges
    half = (u < v) & (w >= v) & (w < v + e)
    ends = parent.edge_end_pairs[w[half] - v]
    at_u = np.where(parent.edges[w[half] - v, 0] == u[half], ends[:, 0], ends[:, 1])
    out = np.zeros(child.n_edges)
    out[half] = pair_child_sharpness(parent, sharp)[at_u]
    return out


def _semi_sharp(s: np.ndarray) -> bool:
    return bool(np.any((s > 0) & np.isfinite(s)))


def vertex_rules(topo: Topology, sharp: Sharpness) -> np.ndarray:
    """``[V]`` the rule of every vertex at this level: ``SMOOTH`` (darts too), ``CREASE`` or
    ``CORNER`` (see the module docstring)."""
    offsets, pair_edge, _ = topo.vertex_edges
    vertex_of = np.repeat(np.arange(topo.n_vertices), np.diff(offsets))
    return _rules(topo, sharp.vertex, sharp.edge[pair_edge], vertex_of)


def _rules(topo: Topology, vertex_s: np.ndarray, edge_s_pairs: np.ndarray, vertex_of: np.ndarray) -> np.ndarray:
    k = np.bincount(vertex_of, weights=edge_s_pairs > 0, minlength=topo.n_vertices)
    rule = np.where(k >= 2, CREASE, SMOOTH)
    rule[(k >= 3) | (vertex_s > 0) | (topo.valence == 0)] = CORNER
    return rule


def vertex_masks(topo: Topology, sharp: Sharpness) -> VertexMasks:
    """Per-vertex mix of smooth, crease and corner masks for the vertex points of one level."""
    offsets, pair_edge, _ = topo.vertex_edges
    n_v = topo.n_vertices
    if not (sharp.edge.any() or sharp.vertex.any()):
        # No sharp features: smooth masks, and corners at unreferenced vertices (their own row).
        corner = (topo.valence == 0).astype(np.float64)
        return VertexMasks(smooth=1.0 - corner, center=corner, neighbor=np.zeros(len(pair_edge)))
    vertex_of = np.repeat(np.arange(n_v), np.diff(offsets))
    es_p = sharp.edge[pair_edge]
    vs_p = sharp.vertex
    rule_p = _rules(topo, vs_p, es_p, vertex_of)

    def sharp_mask(rule, es):
        center = np.where(rule == CREASE, 0.75, 0.0) + np.where(rule == CORNER, 1.0, 0.0)
        neighbor = np.where((rule[vertex_of] == CREASE) & (es > 0), 0.125, 0.0)
        return center, neighbor

    c_p, n_p = sharp_mask(rule_p, es_p)
    parent_smooth = rule_p == SMOOTH
    if not (_semi_sharp(vs_p) or _semi_sharp(sharp.edge)):
        # Only smooth and infinitely sharp features: no rule changes between levels.
        return VertexMasks(smooth=parent_smooth.astype(np.float64), center=c_p, neighbor=n_p)
    es_c = pair_child_sharpness(topo, sharp)
    vs_c = decrement(vs_p)
    rule_c = _rules(topo, vs_c, es_c, vertex_of)
    c_c, n_c = sharp_mask(rule_c, es_c)
    # Fractional weight of the parent mask where the rule changes between levels.
    total = np.where((vs_p > 0) & (vs_c <= 0), vs_p, 0.0)
    count = ((vs_p > 0) & (vs_c <= 0)).astype(np.float64)
    fading = (es_p > 0) & ((es_c <= 0) if sharp.method == "chaikin" else (es_p <= 1))
    total += np.bincount(vertex_of, weights=np.where(fading, es_p, 0.0), minlength=n_v)
    count += np.bincount(vertex_of, weights=fading, minlength=n_v)
    w = np.where(count > 0, np.minimum(total / np.maximum(count, 1), 1.0), 0.0)
    w = np.where(rule_c == rule_p, 1.0, w)
    w = np.where(parent_smooth, 0.0, w)
    smooth = np.where(parent_smooth, 1.0, (1.0 - w) * (rule_c == SMOOTH))
    center = np.where(parent_smooth, 0.0, w * c_p + (1.0 - w) * c_c)
    neighbor = np.where(parent_smooth[vertex_of], 0.0, w[vertex_of] * n_p + (1.0 - w[vertex_of]) * n_c)
    return VertexMasks(smooth=smooth, center=center, neighbor=neighbor)


def child_vertex_sharpness(parent: np.ndarray, n_new: int) -> np.ndarray:
    """Old vertices keep ``decrement(s)``; the ``n_new`` vertices created by refinement are smooth."""
    return np.concatenate([decrement(parent), np.zeros(n_new)])


def crease_pairs(creases) -> np.ndarray:
    """``creases`` as ``[E, 2]`` int64 vertex pairs (an ``[E, 2]`` array or a flat list of pairs).

    Raises:
        SharpnessError: not integers, or not pairs.
    """
    try:
        arr = np.asarray(creases)
    except (TypeError, ValueError):
        raise SharpnessError("creases must be vertex pairs [[u, w], ...]") from None
    if not ((arr.ndim == 2 and arr.shape[1] == 2) or (arr.ndim == 1 and arr.size % 2 == 0)):
        raise SharpnessError(f"creases must be vertex pairs [[u, w], ...], got shape {arr.shape}")
    return _indices(arr, "creases").reshape(-1, 2)


def _indices(arr: np.ndarray, what: str) -> np.ndarray:
    if arr.dtype.kind in "iu":
        return arr.astype(np.int64)
    if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
        return arr.astype(np.int64)
    raise SharpnessError(f"{what} must be integer vertex indices, got {arr.ravel()[:6].tolist()}")


def tag_of_edges(topo: Topology, creases, crease_sharpness) -> np.ndarray:
    """``[E]`` index of the crease tag that sets each edge's sharpness (the sharpest tag on it),
    ``-1`` for untagged edges."""
    out = np.full(topo.n_edges, -1, dtype=np.int64)
    if creases is None or not len(creases):
        return out
    pairs = crease_pairs(creases)
    s = _tag_values(crease_sharpness, len(pairs), "crease_sharpness", "creases")
    order = np.argsort(s, kind="stable")  # the sharpest tag is written last
    out[find_edges(topo, pairs[order])] = order
    return out


def child_edge_tags(parent: Topology, tags: np.ndarray, child: Topology) -> np.ndarray:
    """Tags of the child edges of a primal split (as :func:`child_edge_sharpness`): halves
    ``(u, V + e)`` keep the tag of parent edge ``e``; edges inside faces have none (``-1``)."""
    u, w = child.edges[:, 0], child.edges[:, 1]
    v, e = parent.n_vertices, parent.n_edges
    half = (u < v) & (w >= v) & (w < v + e)
    out = np.full(child.n_edges, -1, dtype=np.int64)
    out[half] = tags[w[half] - v]
    return out


def sharpness_terms(refine, topo: Topology, sharp: Sharpness, tags: np.ndarray, table: np.ndarray, base):
    """Derivative terms of one level's map with respect to the crease tags' sharpness ``table``.

    The map is piecewise linear in a tag's sharpness and depends on it only at the level where
    the crease fades (``0 < s < 1`` there, ``s`` the tag's value minus the level): in the edge
    points of its edges (the blend of crease and smooth masks) and in the vertex points around them
    (the fractional weight, the mean of the fading sharpnesses). Both are affine in ``s``, so the
    derivative ``D`` is one exact difference of the scheme's own map: ``refine`` run again with the
    fading edges a little sharper.

    Returns ``(terms, corrected_base)``. ``terms`` are ``(matrix, index)`` pairs whose
    ``table[index] * (matrix @ x)`` add to the first rows: edge point ``V + e`` depends on the tag of
    edge ``e``, a vertex point on the tag of each of its fading edges (one term per rank ``k`` of
    that edge among the vertex's fading edges, weight ``1/count``). ``corrected_base`` is ``base``
    minus the terms at ``table``, so that base plus terms is the level's map at ``table``.
    """
    import scipy.sparse as sp

    fading = (sharp.edge > 0) & (sharp.edge < 1) & (tags >= 0)
    if not fading.any():
        return [], base
    step = 0.5 * float((1.0 - sharp.edge[fading]).min())
    nudged = Sharpness(vertex=sharp.vertex, edge=np.where(fading, sharp.edge + step, sharp.edge), method=sharp.method)
    rows, cols, weights = refine(nudged).coo()
    d = ((sp.csr_matrix((weights, (rows, cols)), shape=base.shape) - base) / step).tocsr()
    d.data[np.abs(d.data) < 1e-12] = 0.0
    d.eliminate_zeros()
    n_v, n_e = topo.n_vertices, topo.n_edges
    # Edge points V + e, over the first V + E rows.
    edge_rows = np.zeros(n_v + n_e)
    edge_rows[n_v:][fading] = 1.0
    edge_index = np.zeros(n_v + n_e, dtype=np.int64)
    edge_index[n_v:][fading] = tags[fading]
    terms = [((sp.diags(edge_rows) @ d[: n_v + n_e]).tocsr(), edge_index)]
    # Vertex points: the k-th fading edge of each vertex.
    offsets, pair_edge, _ = topo.vertex_edges
    vertex_of = np.repeat(np.arange(n_v), np.diff(offsets))
    fading_pair = fading[pair_edge]
    count = np.bincount(vertex_of, weights=fading_pair, minlength=n_v)
    seen = np.cumsum(fading_pair) - fading_pair  # fading pairs before this one, overall
    rank = seen - seen[offsets[vertex_of]]
    for k in range(int(count.max())):
        at = fading_pair & (rank == k)
        scale = np.zeros(n_v)
        scale[vertex_of[at]] = 1.0 / count[vertex_of[at]]
        index = np.zeros(n_v, dtype=np.int64)
        index[vertex_of[at]] = tags[pair_edge[at]]
        terms.append(((sp.diags(scale) @ d[:n_v]).tocsr(), index))
    corrected = base.copy()
    for matrix, index in terms:
        pad = sp.csr_matrix((base.shape[0] - matrix.shape[0], base.shape[1]))
        corrected = corrected - sp.vstack([sp.diags(table[index]) @ matrix, pad])
    return terms, corrected.tocsr()
