"""Modified Butterfly subdivision (D. Zorin, P. Schröder, W. Sweldens, "Interpolating Subdivision
for Meshes with Arbitrary Topology", SIGGRAPH 1996), an interpolating triangle scheme.

Topology: Loop's 1-to-4 split (:func:`subdiv_jax.schemes.loop.child_faces`): triangle
``(a, b, c)`` gives ``(a, ab, ca)``, ``(b, bc, ab)``, ``(c, ca, bc)``, ``(ab, bc, ca)`` as child
faces ``4f .. 4f+3``. Vertices: the ``V`` old vertices in their order, **unchanged** (the scheme
interpolates), then one per edge in the topology's edge order (``V + e``).

Edge points of an interior edge ``(a0, a1)``; its two triangles have the apexes ``b0, b1``:

* **Regular rule** (both ends of valence 6): the 10-point stencil with tension ``w``:
  ``1/2 - w`` on ``a0, a1``; ``1/8 + 2w`` on ``b0, b1``; ``-1/16 - w`` on the four outer wing
  vertices ``c`` (the vertex across each edge ``(a_i, b_j)``, beyond the triangle ``a0 a1 b_j``);
  ``w`` on the two far points ``d``. ``w = 0`` is the classic 8-point butterfly
  (``1/2, 1/8, -1/16``; Dyn, Levin, Gregory 1990).

  Where the ``d`` points sit: ``d_i`` is the neighbour of ``a_i`` opposite the other end, i.e.
  position 3 of ``a_i``'s valence-6 ring counted from ``a_{1-i}`` (on the edge's line, beyond
  ``a_i``, in a regular lattice). No paper text was at hand; two checks fix it. (1) Derivation:
  averaging the extraordinary rule below at ``K = 6`` over both ends gives ``25/48`` on the ends,
  ``1/12`` on the apexes, ``-1/24`` on the wings and ``-1/48`` on these two points (ring
  position 3 is the only one the ``K = 6`` formula weights ``-1/24``): the 10-point stencil at
  ``w = -1/48``, and with no other placement of ``d``. (2) A third-party
  implementation walks each end's ring with ``(b, c, d, c)`` from the apex: the same points.
  The stencil then reproduces cubics for every ``w`` (odd moments vanish by symmetry and the
  quadratic moments of the ``w``-part are zero).

* **Extraordinary end** (interior vertex of valence ``K != 6``), with its neighbours ``q_j``
  counted around it from the other edge end (``q_0``): ``3/4`` on the vertex and ``s_j`` on
  ``q_j``: ``K = 3``: ``5/12, -1/12, -1/12``; ``K = 4``: ``3/8, 0, -1/8, 0``; ``K >= 5``:
  ``s_j = (1/4 + cos(2 pi j / K) + 1/2 cos(4 pi j / K)) / K`` (ZSS 1996; the same in OpenMesh).
  One extraordinary end: its rule alone; two: the mean of both rules. The rule does not depend
  on ``w``.

Boundaries (boundary edges are infinitely sharp) and creases:

* **Boundary and crease edges**: the 4-point rule ``-1/16, 9/16, 9/16, -1/16`` along the
  boundary or crease polyline (the edges with sharpness ``> 0``): the outer points are the far
  ends of the other sharp edge at each end. Where the polyline does not go on (an end with
  vertex sharpness ``> 0``, with fewer or more than two sharp edges, such as a corner where
  three creases meet, a dart end or a non-manifold vertex) the missing point is the linear ghost
  ``2 a_i - a_{1-i}``, which gives ``7/16`` on that end, ``10/16`` on the other and ``-1/16``
  beyond it, and the midpoint with two such ends. Short closed loops are fine as they are (on a loop of three edges both outer points
  are the third vertex). With ``boundary="edge_and_corner"``, topological corners (one face) are
  tagged sharp and so end the boundary polyline. A semi-sharp edge (``0 < s < 1``) blends
  ``s * crease + (1 - s) * smooth``, as OpenSubdiv's edge rule; ``s >= 1`` uses the crease rule,
  and the child halves get the shared crease machinery's sharpness (``s - 1``, or Chaikin's).
  Vertex (corner) sharpness only ends polylines: old vertices never move. Tension does not enter the crease rule.
* **Interior edges that touch the boundary**: Zorin's near-boundary masks (SIGGRAPH 2000 course
  notes, ch. 4) could not be recovered, so this follows OpenMesh (``ModifiedButterFlyT``):
  an edge from a boundary vertex to an interior vertex of valence ``K != 6`` uses the interior
  vertex's ``K`` rule; every other edge with a boundary end uses the regular stencil, where each
  missing wing vertex ``c`` (the edge ``(x, b)`` it sits across is a boundary edge, ``x`` an end)
  is replaced by the parallelogram point ``x + b - y`` (``y`` the other end), and, for
  ``w != 0``, each far point ``d`` of a boundary end ``x`` by the linear ghost ``2 x - y``
  (an extension: OpenMesh has no ``d`` points). Non-manifold vertices (made sharp corners) and
  interior vertices of valence ``< 3`` are treated as boundary ends.
* Smooth edges next to an interior crease keep their full stencil (a crease is not a cut).

Edge rows are assembled per edge end (the regular stencil as two halves, one per end), fully
vectorised. Options: ``tension`` (``w``, default 0) and ``learnable_tension`` (``parameters()`` gives
``{"tension": [w]}``; the ``w``-parts of the regular stencils become a parameter term, so
``plan(cage, tension=...)`` is differentiable in ``w``).
"""

from __future__ import annotations

import numpy as np

from .. import creases
from ..errors import OptionError
from ..topology import Topology
from .base import LevelRules, ParameterTerm, Scheme
from .loop import child_edges, child_faces

ARITY = (3,)

# Regular stencil weights as (constant, coefficient of w): a = 1/2 - w, b = 1/8 + 2w (split
# half per end), c = -1/16 - w, d = w.
_A = (0.5, -1.0)
_B_HALF = (1 / 16, 1.0)
_C = (-1 / 16, -1.0)
_D = (0.0, 1.0)


def extraordinary_weights(k: int) -> np.ndarray:
    """``[k]`` weights ``s_j`` of the neighbours ``q_0 .. q_{k-1}`` of an interior vertex of
    valence ``k >= 3`` (the vertex itself gets ``3/4``)."""
    if k < 3:
        raise ValueError(f"the extraordinary rule needs valence >= 3, got {k}")
    if k == 3:
        return np.array([5 / 12, -1 / 12, -1 / 12])
    if k == 4:
        return np.array([3 / 8, 0.0, -1 / 8, 0.0])
    j = np.arange(k)
    return (0.25 + np.cos(2 * np.pi * j / k) + 0.5 * np.cos(4 * np.pi * j / k)) / k


def _extraordinary_table(valence: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Vectorised ``extraordinary_weights(valence)[j]``."""
    k = np.maximum(valence, 1).astype(np.float64)
    out = (0.25 + np.cos(2 * np.pi * j / k) + 0.5 * np.cos(4 * np.pi * j / k)) / k
    out = np.where(valence == 3, np.array([5 / 12, -1 / 12, -1 / 12, 0.0])[np.minimum(j, 3)], out)
    out = np.where(valence == 4, np.array([3 / 8, 0.0, -1 / 8, 0.0])[np.minimum(j, 3)], out)
    return out


def _apex(topo: Topology, h: np.ndarray) -> np.ndarray:
    """The vertex opposite half-edge ``h`` in its triangle (``-1`` where ``h < 0``)."""
    hh = np.maximum(h, 0)
    return np.where(h >= 0, topo.he_dst[topo.he_next[hh]], -1)


def _twin(topo: Topology, h: np.ndarray) -> np.ndarray:
    return np.where(h >= 0, topo.he_twin[np.maximum(h, 0)], -1)


def _next(topo: Topology, h: np.ndarray) -> np.ndarray:
    return np.where(h >= 0, topo.he_next[np.maximum(h, 0)], -1)


def _prev(topo: Topology, h: np.ndarray) -> np.ndarray:
    return np.where(h >= 0, topo.he_prev[np.maximum(h, 0)], -1)


class _Entries:
    """COO entries whose weights are ``w0 + tension * w1``."""

    def __init__(self):
        self.rows, self.cols, self.w0, self.w1 = [], [], [], []

    def add(self, rows, cols, scale, coef):
        """Add ``scale * (coef[0] + tension * coef[1])`` at ``(rows, cols)``."""
        rows, cols, scale = np.broadcast_arrays(rows, cols, scale)
        keep = scale != 0
        self.rows.append(rows[keep])
        self.cols.append(cols[keep])
        self.w0.append(scale[keep] * coef[0])
        self.w1.append(scale[keep] * coef[1])

    def arrays(self):
        cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
        return cat(self.rows, np.int64), cat(self.cols, np.int64), cat(self.w0, float), cat(self.w1, float)


def _crease_neighbours(topo: Topology, sharp: creases.Sharpness) -> np.ndarray:
    """``[E, 2]``: for each sharp edge end ``edges[e, k]``, the far end of the other sharp edge
    at that vertex where the polyline goes on (exactly two sharp edges, no vertex sharpness),
    else ``-1``."""
    n_v = topo.n_vertices
    sharp_e = np.nonzero(sharp.edge > 0)[0]
    out = np.full((topo.n_edges, 2), -1, dtype=np.int64)
    if sharp_e.size == 0:
        return out
    ends = topo.edges[sharp_e]  # [S, 2]
    count = np.bincount(ends.reshape(-1), minlength=n_v)
    through = (count == 2) & ~(sharp.vertex > 0)
    # (vertex, edge, end slot) pairs of sharp edges, grouped by vertex: pairs at a "through"
    # vertex come two by two, each one's partner is the other.
    vert = ends.reshape(-1)
    edge = np.repeat(sharp_e, 2)
    slot = np.tile([0, 1], len(sharp_e))
    order = np.argsort(vert, kind="stable")
    vert, edge, slot = vert[order], edge[order], slot[order]
    first = np.concatenate([[True], vert[1:] != vert[:-1]])
    start = np.maximum.accumulate(np.where(first, np.arange(len(vert)), 0))
    sel = through[vert]
    partner = np.where(np.arange(len(vert)) == start, start + 1, start)
    p_edge = edge[np.minimum(partner, len(edge) - 1)]
    far = np.where(topo.edges[p_edge, 0] == vert, topo.edges[p_edge, 1], topo.edges[p_edge, 0])
    out[edge[sel], slot[sel]] = far[sel]
    return out


def _extraordinary(topo: Topology, acc: _Entries, v: np.ndarray, q: np.ndarray, scale: np.ndarray):
    """Add ``scale * (3/4 v + sum_j s_j q_j)`` to the row of edge ``(v, q)``, ``q_0 = q``, the
    ``q_j`` around ``v``'s CCW ring (``v, q, scale`` over edge ends: ``[2E]``, edge ``i % E``)."""
    sel = np.nonzero(scale != 0)[0]
    if sel.size == 0:
        return
    offsets, ring_v, _ = topo.rings
    n_v = np.int64(topo.n_vertices)
    ring_src = np.repeat(np.arange(topo.n_vertices), np.diff(offsets))
    keys = ring_src * n_v + ring_v
    order = np.argsort(keys, kind="stable")
    vs, qs = v[sel], q[sel]
    rows = topo.n_vertices + sel % topo.n_edges
    slot = order[np.searchsorted(keys[order], vs * n_v + qs)]
    kk = topo.valence[vs]
    start = offsets[vs]
    pos = slot - start
    rep = np.repeat(np.arange(sel.size), kk)
    j = np.arange(rep.size) - np.repeat(np.cumsum(kk) - kk, kk)
    cols = ring_v[start[rep] + (pos[rep] + j) % kk[rep]]
    w = _extraordinary_table(kk[rep], j)
    acc.add(rows, vs, scale[sel], (0.75, 0.0))
    acc.add(rows[rep], cols, scale[sel][rep] * w, (1.0, 0.0))


class Butterfly(Scheme):
    """Modified Butterfly subdivision. Options: ``tension`` (``w`` of the regular 10-point
    stencil, default 0: the 8-point butterfly) and ``learnable_tension`` (make ``w`` a
    differentiable parameter ``tension``, a table of one entry)."""

    NAME = "butterfly"
    ARITY = ARITY
    OPTIONS = ("tension", "learnable_tension")
    REGULAR_VALENCE = 6
    LEARNABLE = ("tension",)
    INTERPOLATING = (
        "the modified butterfly's limit tangents are left eigenvectors of its 2-ring subdivision "
        "matrix, which depend on the valences of the neighbours as well (Zorin, Schroeder, Sweldens "
        "1996); no closed-form tangent masks are implemented (refine and use face normals, or "
        "subdiv_jax.analysis.analyse('butterfly', n) for the local eigenvectors)"
    )

    def __init__(self, *, tension=0.0, learnable_tension: bool = False):
        try:
            w = np.asarray(tension, dtype=np.float64)
        except (TypeError, ValueError):
            raise OptionError(f"tension must be a real number, got {tension!r}") from None
        if w.size != 1 or w.ndim > 1 or not np.isfinite(w).all():
            raise OptionError(f"tension must be one finite real number, got {tension!r}")
        if not isinstance(learnable_tension, (bool, np.bool_)):
            raise OptionError(f"learnable_tension must be True or False, got {learnable_tension!r}")
        self.tension = float(w.reshape(()))
        self.learnable_tension = bool(learnable_tension)

    def parameters(self, topo: Topology) -> dict[str, np.ndarray]:
        return {"tension": np.array([self.tension])} if self.learnable_tension else {}

    def refine(self, topo: Topology, sharp: creases.Sharpness, level: int) -> LevelRules:
        """Stencils of one Modified Butterfly level (see the module docstring)."""
        n_v, n_e = topo.n_vertices, topo.n_edges
        edges = topo.edges
        rows_e = n_v + np.arange(n_e)
        p = creases.edge_crease_fraction(topo, sharp)
        interior = topo.edge_n_faces == 2
        smooth = np.where(interior, 1.0 - p, 0.0)
        acc = _Entries()

        # ---- crease / boundary part: 4-point rule along the polyline, linear ghosts at its ends.
        crease = np.where(interior, p, 1.0)
        nb = _crease_neighbours(topo, sharp)
        for k in (0, 1):
            v, q, outer = edges[:, k], edges[:, 1 - k], nb[:, k]
            acc.add(rows_e, v, crease, (9 / 16, 0.0))
            has = outer >= 0
            acc.add(rows_e, np.maximum(outer, 0), crease * has, (-1 / 16, 0.0))
            # ghost 2 v - q
            acc.add(rows_e, v, crease * ~has, (-2 / 16, 0.0))
            acc.add(rows_e, q, crease * ~has, (1 / 16, 0.0))

        # ---- smooth part of interior edges.
        open_v = topo.boundary_vertex | topo.nonmanifold_vertex | (topo.valence < 3)
        regular_v = ~open_v & (topo.valence == 6)
        extra_v = ~open_v & ~regular_v
        extra = extra_v[edges]  # [E, 2]
        n_extra = extra.sum(axis=1)
        he0, he1 = topo.edge_he[:, 0], topo.edge_he[:, 1]
        ext_ends = []
        for k in (0, 1):
            v, q = edges[:, k], edges[:, 1 - k]
            src0 = topo.he_src[np.maximum(he0, 0)]
            h_out = np.where(src0 == v, he0, he1)  # v -> q (-1 on a boundary edge's missing side)
            h_in = np.where(src0 == v, he1, he0)  # q -> v
            h_out = np.where(interior, h_out, -1)
            h_in = np.where(interior, h_in, -1)

            # Regular half-stencil of end v (used when neither end is extraordinary).
            s_reg = smooth * (n_extra == 0)
            b_out, b_in = _apex(topo, h_out), _apex(topo, h_in)
            acc.add(rows_e, v, s_reg, _A)
            acc.add(rows_e, np.maximum(b_out, 0), s_reg, _B_HALF)
            acc.add(rows_e, np.maximum(b_in, 0), s_reg, _B_HALF)
            # Wings across (b_out, v) and (v, b_in); missing ones become v + b - q.
            for across, b in ((_prev(topo, h_out), b_out), (_next(topo, h_in), b_in)):
                t = _twin(topo, across)
                wing = _apex(topo, t)
                has = wing >= 0
                acc.add(rows_e, np.maximum(wing, 0), s_reg * has, _C)
                for col, sign in ((v, 1.0), (np.maximum(b, 0), 1.0), (q, -1.0)):
                    acc.add(rows_e, col, sign * s_reg * ~has, _C)
            # Far point d: position 3 of a valence-6 ring from q; 2 v - q at a boundary end.
            t = _twin(topo, _prev(topo, h_out))
            t2 = _twin(topo, _prev(topo, t))
            d = _apex(topo, t2)
            reg_end = regular_v[v] & (d >= 0)
            acc.add(rows_e, np.maximum(d, 0), s_reg * reg_end, _D)
            acc.add(rows_e, v, 2.0 * s_reg * ~reg_end, _D)
            acc.add(rows_e, q, -1.0 * s_reg * ~reg_end, _D)

            # Extraordinary rule of end v (its rule alone, or the mean of both ends' rules).
            ext_ends.append((v, q, smooth * extra[:, k] / np.maximum(n_extra, 1)))
        _extraordinary(topo, acc, *(np.concatenate(x) for x in zip(*ext_ends)))

        rows, cols, w0, w1 = acc.arrays()
        terms = ()
        if self.learnable_tension:
            weights = w0
            t_keep = w1 != 0
            terms = (
                ParameterTerm(
                    name="tension",
                    rows=rows[t_keep],
                    cols=cols[t_keep],
                    weights=w1[t_keep],
                    index=np.zeros(n_v + n_e, dtype=np.int64),
                ),
            )
        else:
            weights = w0 + self.tension * w1
        return LevelRules(
            faces=child_faces(topo),
            rows=np.concatenate([np.arange(n_v), rows]),
            cols=np.concatenate([np.arange(n_v), cols]),
            weights=np.concatenate([np.ones(n_v), weights]),
            child_vertex_sharpness=creases.child_vertex_sharpness(sharp.vertex, n_e),
            child_edge_sharpness=lambda child: creases.child_edge_sharpness(topo, sharp, child),
            child_edges=lambda: child_edges(topo),
            terms=terms,
        )


SCHEMES = (Butterfly,)
