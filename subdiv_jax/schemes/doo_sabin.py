"""Doo-Sabin subdivision (D. Doo and M. Sabin, "Behaviour of recursive division surfaces near
extraordinary points", Computer-Aided Design 10(6), 1978), for polygons of any size.

Rules (docs/formulas.md section 6, VERIFIED-SRC in CGAL's ``DooSabin_mask_3``):

* Corner point of corner ``i`` of an ``n``-gon ``p_0 .. p_{n-1}``:
  ``q_i = sum_k alpha_k p_{i+k}``, ``alpha_0 = 1/4 + 5/(4n)``,
  ``alpha_k = (3 + 2 cos(2 pi k / n)) / (4n)`` (``(9, 3, 1, 3)/16`` on quads, ``(2/3, 1/6, 1/6)``
  on triangles). Faces next to the boundary use the same rule.
* Faces: one F-face per old face (its corner points, in its corner order), one E-face (quad) per
  edge, one V-face per fan of faces around a vertex, its corner points in the counter-clockwise
  order of ``Topology`` (so every child face keeps the parent orientation). After one step every
  interior vertex has valence 4.

Boundary (the convention is ours, derived, not taken from a paper: docs/formulas.md marks every Doo-Sabin
boundary rule other than CGAL's shrinking one as unverified). CGAL builds no faces on boundary edges
and vertices, so an open mesh shrinks away from its boundary at every step. Here the boundary is
kept, the way Nasri (ACM TOG 6(1), 1987) wanted it: the boundary of the limit surface is the
uniform quadratic B-spline of the boundary polygon. We could not read Nasri's actual rules, so the
construction below is derived and not copied from his paper:

* a boundary edge ``u -> w`` (in its face's orientation) gets two *boundary points* on itself, its
  Chaikin points ``3/4 u + 1/4 w`` and ``1/4 u + 3/4 w``, and a boundary E-face
  ``(q_f(u), b_u, b_w, q_f(w))``;
* a boundary vertex's V-face is ``(b, q_f0(v), ..., q_fk(v), b')``: its corner points between the
  boundary points of its two boundary edges;
* a vertex with sharpness ``s > 0`` on the boundary (``boundary="edge_and_corner"`` makes every
  topological corner one) is a *corner*: its V-face also gets a copy of the vertex (weight 1, child
  sharpness ``s - 1``), so the limit boundary interpolates it.

The new boundary polygon is then the Chaikin refinement of the old one (closed around smooth
corners, clamped at sharp corners), so the limit boundary is the quadratic B-spline of the boundary
polygon. On a regular quad grid with ``boundary="edge_and_corner"`` the scheme equals the
tensor-product biquadratic B-spline whose boundary rows and columns are doubled at every level.
We checked that by hand (VERIFIED-DERIV) and ``tests/test_doo_sabin.py`` checks it again.
Interior creases and interior corner tags have no Doo-Sabin rule and are refused
(:class:`~subdiv_jax.errors.OptionError`). A vertex whose faces form several
fans (non-manifold) gets one V-face per fan; at the boundary, with the infinite sharpness the plan
gives such vertices, each fan also gets its own copy of the vertex, so the fans come apart.

Child vertex order: the ``H`` corner points in the parent's corner order (corner ``h`` of
``Faces.corners`` gives child vertex ``h``), then two boundary points per boundary edge in edge
order (the one next to the edge's first vertex along its face first), then one copy per corner fan
(fans in vertex order), then the parent's unreferenced vertices (weight 1), in their order.
Child face order: the ``F`` F-faces, then the ``E`` E-faces in edge order, then the V-faces in
vertex order (fans of a non-manifold vertex in fan order). A V-face that would have only two
corners (a vertex of a two-face closed fan) is left out: its two corners already share an edge.
Closed mesh counts: ``V' = sum of face sizes``, ``F' = F + E + V``.

The helpers here (fans, polygon assembly, sharpness checks) are shared by the other dual schemes
(``midedge`` and ``biquartic``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import creases
from ..errors import OptionError
from ..mesh import Faces
from ..topology import Topology
from .base import LevelRules, Scheme


@dataclass(frozen=True)
class Fans:
    """The fans of faces around every vertex, as runs of outgoing half-edges.

    Attributes:
        half_edges: ``[H]`` every half-edge once, grouped by fan (fans sorted by source vertex)
            and counter-clockwise within a fan.
        offsets: ``[n_fans + 1]`` start of each fan in ``half_edges``.
        vertex: ``[n_fans]`` the fan's vertex.
        open: ``[n_fans] bool``: the fan is bounded by two boundary edges. Its first half-edge is
            then the boundary edge leaving the vertex; the boundary edge entering the vertex is
            ``prev`` of its last half-edge.
        fan_of: ``[H]`` the fan of each entry of ``half_edges``.
    """

    half_edges: np.ndarray
    offsets: np.ndarray
    vertex: np.ndarray
    open: np.ndarray
    fan_of: np.ndarray

    @property
    def n_fans(self) -> int:
        return len(self.vertex)

    @property
    def first(self) -> np.ndarray:
        return self.half_edges[self.offsets[:-1]]

    @property
    def last(self) -> np.ndarray:
        return self.half_edges[self.offsets[1:] - 1]

    @property
    def sizes(self) -> np.ndarray:
        return np.diff(self.offsets)


def fans(topo: Topology) -> Fans:
    """Fans of every vertex. A fan's first half-edge has a twin unless the fan is open."""
    fan, rank = topo.fans
    order = np.lexsort((rank, fan, topo.he_src))
    f_sorted = fan[order]
    new = np.concatenate([[True], f_sorted[1:] != f_sorted[:-1]])
    starts = np.nonzero(new)[0]
    offsets = np.concatenate([starts, [len(order)]]).astype(np.int64)
    first = order[starts]
    return Fans(
        half_edges=order,
        offsets=offsets,
        vertex=topo.he_src[first],
        open=topo.he_twin[first] < 0,
        fan_of=np.cumsum(new) - 1,
    )


def polygons(groups, positions, vertices) -> tuple[np.ndarray, np.ndarray]:
    """Assemble polygons from pieces: entry ``i`` is vertex ``vertices[i]`` at position
    ``positions[i]`` of polygon ``groups[i]``. Returns ``(corners, sizes)`` in group order, with
    polygons of fewer than three corners left out."""
    groups = np.concatenate(groups)
    positions = np.concatenate(positions)
    vertices = np.concatenate(vertices)
    order = np.lexsort((positions, groups))
    g = groups[order]
    corners = vertices[order]
    _, sizes = np.unique(g, return_counts=True)
    keep = np.repeat(sizes >= 3, sizes)
    return corners[keep], sizes[sizes >= 3]


def fan_polygons(fan: Fans, inner: np.ndarray, lead, trail: np.ndarray, corner: np.ndarray):
    """One polygon per fan: ``inner[j]`` for the fan's half-edges in order; open fans add
    ``lead[fan]`` before them (unless ``lead`` is ``None``) and ``trail[fan]`` after them, and
    ``corner[fan]`` after that where it is ``>= 0``. Returns ``(corners, sizes)``."""
    pos = np.arange(len(fan.half_edges)) - fan.offsets[fan.fan_of]
    op = np.nonzero(fan.open)[0]
    cf = np.nonzero(fan.open & (corner >= 0))[0]
    size = fan.sizes
    groups = [fan.fan_of, op, cf]
    positions = [pos, size[op], size[cf] + 1]
    vertices = [inner, trail[op], corner[cf]]
    if lead is not None:
        groups.append(op)
        positions.append(np.full(len(op), -1))
        vertices.append(lead[op])
    return polygons(groups, positions, vertices)


def boundary_half_edges(topo: Topology) -> np.ndarray:
    """``[B]`` the half-edge of every boundary edge, in edge order."""
    return topo.edge_he[topo.boundary_edge, 0]


def reject_creases(topo: Topology, sharp: creases.Sharpness, scheme: str) -> None:
    """Dual schemes have no crease rules: refuse sharp interior edges and interior corner tags."""
    inner = ~topo.boundary_edge & (sharp.edge > 0)
    if np.any(inner):
        e = int(np.nonzero(inner)[0][0])
        raise OptionError(
            f"scheme {scheme!r} has no crease rule, but interior edge ({int(topo.edges[e, 0])}, "
            f"{int(topo.edges[e, 1])}) is tagged sharp ({int(inner.sum())} such edges); only "
            "boundaries and boundary corners are supported"
        )
    inner_v = (sharp.vertex > 0) & ~topo.boundary_vertex & ~topo.nonmanifold_vertex & (topo.valence > 0)
    if np.any(inner_v):
        v = int(np.nonzero(inner_v)[0][0])
        raise OptionError(
            f"scheme {scheme!r} has no rule for an interior corner, but interior vertex {v} is "
            f"tagged sharp ({int(inner_v.sum())} such vertices); only boundary corners are supported"
        )


def corner_fans(fan: Fans, vertex_sharpness: np.ndarray, first_index: int) -> np.ndarray:
    """``[n_fans]`` child index of the vertex copy of each open fan at a sharp vertex, else ``-1``."""
    is_corner = fan.open & (vertex_sharpness[fan.vertex] > 0)
    out = np.full(fan.n_fans, -1, dtype=np.int64)
    out[is_corner] = first_index + np.arange(int(is_corner.sum()))
    return out


def unreferenced(topo: Topology) -> np.ndarray:
    """Parent vertices in no face (kept, with weight 1, after the refined vertices)."""
    return np.nonzero(topo.vertex_n_faces == 0)[0]


def boundary_edge_sharpness(child: Topology) -> np.ndarray:
    """Child edge sharpness of the dual schemes: boundary edges infinite, all others smooth."""
    return np.where(child.boundary_edge, np.inf, 0.0)


def child_sharpness(
    n_child: int, corner_index: np.ndarray, fan: Fans, vertex_sharpness: np.ndarray
) -> np.ndarray:
    """Vertex copies at corners get ``decrement(s)``; every other child vertex is smooth."""
    out = np.zeros(n_child)
    has = corner_index >= 0
    out[corner_index[has]] = creases.decrement(vertex_sharpness[fan.vertex[has]])
    return out


def alpha(n: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Doo-Sabin weight of vertex ``i + k`` in corner point ``i`` of an ``n``-gon."""
    n = np.asarray(n, dtype=np.float64)
    k = np.asarray(k)
    return np.where(k == 0, 0.25 + 1.25 / n, (3.0 + 2.0 * np.cos(2.0 * np.pi * k / n)) / (4.0 * n))


def face_corner_pairs(faces: Faces) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every (corner ``h``, offset ``k``) pair of the same face: ``(h, k, n, corner h+k)``."""
    sizes = faces.sizes
    n_of = np.repeat(sizes, sizes)
    start = np.repeat(faces.offsets[:-1], sizes)
    local = np.arange(len(faces.corners)) - start
    h = np.repeat(np.arange(len(faces.corners)), n_of)
    k = np.arange(len(h)) - np.repeat(np.cumsum(n_of) - n_of, n_of)
    other = start[h] + (local[h] + k) % n_of[h]
    return h, k, n_of[h], other


class DooSabin(Scheme):
    """Doo-Sabin subdivision for polygons of any size, with a boundary that is kept (see the module
    docstring). No options."""

    NAME = "doo_sabin"
    ARITY = None
    DUAL = True



    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils and faces of one Doo-Sabin step."""
        reject_creases(topo, sharp, self.NAME)
        n_h = len(topo.he_src)
        fan = fans(topo)

        # Corner points: row h over the vertices of its face.
        h, k, n, other = face_corner_pairs(topo.faces)
        rows = [h]
        cols = [topo.faces.corners[other]]
        weights = [alpha(n, k)]

        # Boundary points: Chaikin points of each boundary edge u -> w.
        hb = boundary_half_edges(topo)
        nb = len(hb)
        u, w = topo.he_src[hb], topo.he_dst[hb]
        b_src = np.full(n_h, -1, dtype=np.int64)
        b_dst = np.full(n_h, -1, dtype=np.int64)
        b_src[hb] = n_h + 2 * np.arange(nb)
        b_dst[hb] = n_h + 2 * np.arange(nb) + 1
        rows += [np.repeat(b_src[hb], 2), np.repeat(b_dst[hb], 2)]
        cols += [np.stack([u, w], 1).reshape(-1), np.stack([u, w], 1).reshape(-1)]
        weights += [np.tile([0.75, 0.25], nb), np.tile([0.25, 0.75], nb)]

        # Copies of corner vertices, then unreferenced vertices.
        corner = corner_fans(fan, sharp.vertex, n_h + 2 * nb)
        has = corner >= 0
        n_corner = int(has.sum())
        lone = unreferenced(topo)
        first_lone = n_h + 2 * nb + n_corner
        rows += [corner[has], first_lone + np.arange(len(lone))]
        cols += [fan.vertex[has], lone]
        weights += [np.ones(n_corner), np.ones(len(lone))]
        n_child = first_lone + len(lone)

        # Faces: F-faces, E-faces, V-faces.
        nxt = topo.he_next
        h0, h1 = topo.edge_he[:, 0], topo.edge_he[:, 1]
        inner = h1 >= 0
        h1s = np.where(inner, h1, 0)
        e_faces = np.stack(
            [h0, np.where(inner, nxt[h1s], b_src[h0]), np.where(inner, h1s, b_dst[h0]), nxt[h0]], 1
        )
        last_in = topo.he_prev[fan.last]  # the boundary edge entering an open fan's vertex
        v_corners, v_sizes = fan_polygons(fan, fan.half_edges, b_src[fan.first], b_dst[last_in], corner)
        faces = Faces(
            corners=np.concatenate([np.arange(n_h), e_faces.reshape(-1), v_corners]).astype(np.int64),
            offsets=np.concatenate(
                [[0], np.cumsum(np.concatenate([topo.faces.sizes, np.full(topo.n_edges, 4), v_sizes]))]
            ).astype(np.int64),
            n_vertices=int(n_child),
        )
        return LevelRules(
            faces=faces,
            rows=np.concatenate(rows),
            cols=np.concatenate(cols),
            weights=np.concatenate(weights),
            child_vertex_sharpness=child_sharpness(n_child, corner, fan, sharp.vertex),
            child_edge_sharpness=boundary_edge_sharpness,
        )


SCHEMES = (DooSabin,)
