"""Patches of one mesh level, on the host: the frames of the parameter plane, the level with its
sharpness and its map from the cage (:class:`PatchSource`), and per scheme (:class:`QuadPatches`:
Catmull-Clark's bicubic patches; :class:`TrianglePatches`: Loop's box-spline patches) how a face is
classified (regular, with phantom points; one extraordinary vertex; other), its control points
and the size of the canonical neighbourhood (:func:`subdiv_jax.neighbourhood.ring_disk`) of an
extraordinary vertex. The evaluator's host path and the patch table (subdiv_jax.patch_build) both
read the surface through these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import creases as crease_rules
from .mesh import Faces
from .patch_bases import LOOP_LATTICE
from .topology import Topology

# ---------------------------------------------------------------------------------------------
# Affine maps of the parameter plane: [.., 2, 3] acting on (u, v, 1).


def affine_rows(rows) -> np.ndarray:
    return np.asarray(rows, dtype=np.float64).reshape(2, 3)


def compose_affine(d: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``d o t`` for stacks ``[M, 2, 3]`` (``d`` may be ``[2, 3]``)."""
    d = np.broadcast_to(d, t.shape)
    lin = np.einsum("mij,mjk->mik", d[:, :, :2], t[:, :, :2])
    off = np.einsum("mij,mj->mi", d[:, :, :2], t[:, :, 2]) + d[:, :, 2]
    return np.concatenate([lin, off[:, :, None]], axis=2)


def apply_affine(t: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return np.einsum("mij,mj->mi", t[:, :, :2], uv) + t[:, :, 2]


def scale_affine(t: np.ndarray, s: np.ndarray) -> np.ndarray:
    return t * s[:, None, None]




# ---------------------------------------------------------------------------------------------
# Host side: a level of the mesh with its sharpness and its map from the cage.


@dataclass
class PatchSource:
    """A mesh level (or a union of refined neighbourhoods) with sharpness and its cage map."""

    topo: Topology
    sharp: crease_rules.Sharpness
    cage_map: sp.csr_matrix  # [n_vertices, n_cage]

    def __post_init__(self):
        t = self.topo
        offsets, pair_edge, _ = t.vertex_edges
        vof = np.repeat(np.arange(t.n_vertices), np.diff(offsets))
        s = self.sharp.edge[pair_edge]
        n = t.n_vertices
        self.valence = t.valence
        self.k_pos = np.bincount(vof, weights=s > 0, minlength=n).astype(np.int64)
        self.k_inf = np.bincount(vof, weights=np.isinf(s), minlength=n).astype(np.int64)
        self.interior = (t.vertex_n_faces == t.valence) & ~t.nonmanifold_vertex
        vs = self.sharp.vertex
        self.smooth = (vs == 0) & (self.k_pos == 0) & self.interior & (t.valence >= 3)
        self.edge_inf = np.isinf(self.sharp.edge)
        self.edge_zero = self.sharp.edge == 0


def coo_to_csr(rows, cols, vals, shape) -> sp.csr_matrix:
    m = sp.csr_matrix((np.asarray(vals, np.float64), (rows, cols)), shape=shape)
    m.sum_duplicates()
    m.eliminate_zeros()
    return m


# ---------------------------------------------------------------------------------------------
# Catmull-Clark patches.


class QuadPatches:
    """Bicubic patches of a quad level (Catmull-Clark after one or two levels)."""

    basis = "bicubic"
    n_ctrl = 16
    quads = True
    ev_rings = 3  # rings of the canonical neighbourhood that holds the 2n + 8 points and their children's
    # The frame of corner r of a quad: (u, v) -> coordinates with corner r at (0, 0).
    ROT = np.stack([
        affine_rows([[1, 0, 0], [0, 1, 0]]),
        affine_rows([[0, 1, 0], [-1, 0, 1]]),
        affine_rows([[-1, 0, 1], [0, -1, 1]]),
        affine_rows([[0, -1, 1], [1, 0, 0]]),
    ])
    CHILD = 2.0 * ROT  # the child of corner i holds the quadrant at corner i, in its own frame
    # Grid coordinates (i - 1, j - 1) of control point 4 j + i (for the bilinear fallback).
    LATTICE = np.stack(np.meshgrid(np.arange(-1, 3.0), np.arange(-1, 3.0), indexing="xy"), -1).reshape(16, 2)

    @staticmethod
    def child_index(st: np.ndarray) -> np.ndarray:
        right, top = st[:, 0] >= 0.5, st[:, 1] >= 0.5
        return np.where(right, np.where(top, 2, 1), np.where(top, 3, 0))

    @staticmethod
    def child_face(faces: Faces, f: np.ndarray, i: np.ndarray) -> np.ndarray:
        return faces.offsets[f] + i  # Catmull-Clark: one child quad per corner, in corner order

    @staticmethod
    def in_domain(uv: np.ndarray, tol: float) -> np.ndarray:
        return np.all((uv >= -tol) & (uv <= 1 + tol), axis=1)

    @staticmethod
    def clip(uv: np.ndarray) -> np.ndarray:
        return np.clip(uv, 0.0, 1.0)

    @staticmethod
    def ev_level(st: np.ndarray) -> np.ndarray:
        return np.max(st, axis=1)

    @staticmethod
    def corner_weights(lattice: np.ndarray) -> np.ndarray:
        """``[K, 4]`` bilinear weights of the corners at the control points' grid positions."""
        a, b = lattice[:, 0], lattice[:, 1]
        return np.stack([(1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b], axis=1)

    # -- classification ------------------------------------------------------------------------
    @staticmethod
    def classify(src: PatchSource, f: np.ndarray):
        """``(kind, rot, valence, sharp_sides)`` of faces ``f``: kind 0 regular (with phantom
        sides ``sharp_sides [F, 4]`` along edges ``h_0..h_3``), 1 extraordinary vertex at corner
        ``rot`` of ``valence``, 2 other."""
        t = src.topo
        h0 = t.faces.offsets[f]
        hs = np.stack([h0, h0 + 1, h0 + 2, h0 + 3], axis=1)  # quads: corners in order
        v = t.he_src[hs]
        ea = t.he_edge[hs]
        eb = t.he_edge[t.he_prev[hs]]
        sa, sb = src.edge_inf[ea], src.edge_inf[eb]
        za, zb = src.edge_zero[ea], src.edge_zero[eb]
        vs = src.sharp.vertex[v]
        kp, ki = src.k_pos[v], src.k_inf[v]
        smooth = src.smooth[v]
        smooth4 = smooth & (src.valence[v] == 4)
        # Crease along h_i (the face's side of it has two faces): the other sharp edge at c_i is
        # the far edge of the face across h_{i-1}.
        tw_prev = t.he_twin[t.he_prev[hs]]
        far_b = t.he_edge[t.he_prev[np.maximum(tw_prev, 0)]]
        tw = t.he_twin[hs]
        far_a = t.he_edge[t.he_next[np.maximum(tw, 0)]]
        crease_rule = (vs == 0) & (kp == 2) & (ki == 2)
        crease_a = sa & zb & crease_rule & (tw_prev >= 0) & src.edge_inf[far_b]
        crease_b = sb & za & crease_rule & (tw >= 0) & src.edge_inf[far_a]
        corner = sa & sb & (np.isinf(vs) | ((ki >= 3) & (kp == ki)))
        ok = smooth4 | crease_a | crease_b | corner
        regular = ok.all(axis=1)
        ev_corner = smooth & ~smooth4
        n_ev = ev_corner.sum(axis=1)
        others4 = (smooth4 | ev_corner).all(axis=1)
        ev = ~regular & (n_ev == 1) & others4
        kind = np.where(regular, 0, np.where(ev, 1, 2))
        rot = np.argmax(ev_corner, axis=1)
        val = src.valence[v[np.arange(len(f)), rot]]
        return kind, rot, np.where(ev, val, 0), sa & regular[:, None]

    # -- control points ------------------------------------------------------------------------
    @staticmethod
    def _corner_points(t: Topology, hs: np.ndarray):
        """For corner half-edges ``h_i`` ``[.., 4]``: the outer points ``A_i`` (across ``h_i``,
        next to ``c_i``), ``B_i`` (across ``h_{i-1}``) and the diagonal ``D_i``, ``-1`` where a
        face is missing."""
        nx, tw, dst = t.he_next, t.he_twin, t.he_dst

        def step(h, f):
            ok = h >= 0
            out = np.where(ok, f(np.maximum(h, 0)), -1)
            return out

        hp = np.roll(hs, 1, axis=-1)  # h_{i-1}
        ta = tw[hs]
        ga = step(ta, lambda h: nx[h])  # c_i -> A_i
        a = step(ga, lambda h: dst[h])
        tb = tw[hp]
        b = step(tb, lambda h: dst[nx[nx[h]]])
        tga = step(ga, lambda h: tw[h])
        d = step(tga, lambda h: dst[nx[nx[h]]])
        return a, b, d

    @classmethod
    def regular_points(cls, src: PatchSource, f: np.ndarray, rot: np.ndarray, sides: np.ndarray):
        """``(index [F, 16], weights [F, 16, 16])``: the bicubic control points of faces ``f`` in
        the frame of corner ``rot``, with phantom points on the infinitely sharp ``sides``."""
        t = src.topo
        h0 = t.faces.offsets[f]
        order = (rot[:, None] + np.arange(4)) % 4
        hs = h0[:, None] + order
        sides = np.take_along_axis(sides, order, axis=1)
        c = t.he_src[hs]
        a, b, d = cls._corner_points(t, hs)
        n = len(f)
        idx = np.full((n, 16), -1, dtype=np.int64)
        slot = lambda x, y: 4 * y + x  # noqa: E731
        for (x, y), val in {
            (1, 1): c[:, 0], (2, 1): c[:, 1], (2, 2): c[:, 2], (1, 2): c[:, 3],
            (1, 0): a[:, 0], (0, 0): d[:, 0], (0, 1): b[:, 0],
            (3, 1): a[:, 1], (3, 0): d[:, 1], (2, 0): b[:, 1],
            (2, 3): a[:, 2], (3, 3): d[:, 2], (3, 2): b[:, 2],
            (0, 2): a[:, 3], (0, 3): d[:, 3], (1, 3): b[:, 3],
        }.items():
            idx[:, slot(x, y)] = val
        g = np.zeros((n, 16, 16))
        g[:, np.arange(16), np.arange(16)] = 1.0
        s0, s1, s2, s3 = sides.T  # rows y = 0 / columns x = 3 / rows y = 3 / columns x = 0

        def ghost(mask, target, p, q):
            g[mask, target] = 2 * g[mask, p] - g[mask, q]

        for y in (1, 2):
            ghost(s3, slot(0, y), slot(1, y), slot(2, y))
            ghost(s1, slot(3, y), slot(2, y), slot(1, y))
        for x in range(4):
            ghost(s0, slot(x, 0), slot(x, 1), slot(x, 2))
            ghost(s2, slot(x, 3), slot(x, 2), slot(x, 1))
        for y, row_sharp in ((0, s0), (3, s2)):
            ghost(s3 & ~row_sharp, slot(0, y), slot(1, y), slot(2, y))
            ghost(s1 & ~row_sharp, slot(3, y), slot(2, y), slot(1, y))
        used = np.abs(g).sum(axis=1) > 0
        if np.any(used & (idx < 0)):
            raise AssertionError("a regular patch refers to a missing control point")
        return np.where(idx >= 0, idx, 0), g

    @classmethod
    def ev_points(cls, t: Topology, h0: np.ndarray, n: int) -> np.ndarray:
        """``[F, 2n + 8]``: the extraordinary vertex at the source of ``h0``, its ring ``e_0, d_0,
        e_1, d_1, ...`` counter-clockwise from the other end of ``h0``, then the 7 points that
        complete the 4 x 4 grid on the far side (``D_1, A_1, B_2, D_2, A_2, B_3, D_3``)."""
        cols = [t.he_src[h0]]
        g = h0
        for _ in range(n):
            cols += [t.he_dst[g], t.he_dst[t.he_next[g]]]
            g = t.he_twin[t.he_prev[g]]
        hs = np.stack([h0, t.he_next[h0], t.he_next[t.he_next[h0]], t.he_prev[h0]], axis=1)
        a, b, d = cls._corner_points(t, hs)
        cols += [d[:, 1], a[:, 1], b[:, 2], d[:, 2], a[:, 2], b[:, 3], d[:, 3]]
        return np.stack(cols, axis=1)

    @classmethod
    def grid_points(cls, t: Topology, h0: np.ndarray) -> np.ndarray:
        """The 16 control points of regular faces (no phantoms) with corner 0 at ``src(h0)``."""
        faces = t.he_face[h0]
        rot = h0 - t.faces.offsets[faces]
        idx, _ = cls.regular_points(_FakeSource(t), faces, rot, np.zeros((len(h0), 4), bool))
        return idx


class _FakeSource:
    """A smooth source view of a topology (for extracting points without sharpness)."""

    def __init__(self, t: Topology):
        self.topo = t


# ---------------------------------------------------------------------------------------------
# Loop patches.


class TrianglePatches:
    """Box-spline patches of a triangle level (Loop after one level)."""

    basis = "loop_box"
    n_ctrl = 12
    quads = False
    ev_rings = 4  # rings of the canonical neighbourhood that holds the n + 6 points and their children's
    ROT = np.stack([
        affine_rows([[1, 0, 0], [0, 1, 0]]),
        affine_rows([[0, 1, 0], [-1, -1, 1]]),
        affine_rows([[-1, -1, 1], [1, 0, 0]]),
    ])
    # Children (a, ab, ca), (b, bc, ab), (c, ca, bc) hold the corner triangles, (ab, bc, ca) the
    # middle one; each in its own frame.
    CHILD = np.concatenate([2.0 * ROT, affine_rows([[2, 2, -1], [-2, 0, 1]])[None]])
    LATTICE = LOOP_LATTICE

    @staticmethod
    def child_index(st: np.ndarray) -> np.ndarray:
        u, v = st[:, 0], st[:, 1]
        return np.where(u >= 0.5, 1, np.where(v >= 0.5, 2, np.where(u + v < 0.5, 0, 3)))

    @staticmethod
    def child_face(faces: Faces, f: np.ndarray, i: np.ndarray) -> np.ndarray:
        return 4 * f + i  # Loop: children 4f .. 4f + 3

    @staticmethod
    def in_domain(uv: np.ndarray, tol: float) -> np.ndarray:
        return np.all(uv >= -tol, axis=1) & (uv.sum(axis=1) <= 1 + tol)

    @staticmethod
    def clip(uv: np.ndarray) -> np.ndarray:
        uv = np.maximum(uv, 0.0)
        s = uv.sum(axis=1, keepdims=True)
        return np.where(s > 1, uv / np.maximum(s, 1e-300), uv)

    @staticmethod
    def ev_level(st: np.ndarray) -> np.ndarray:
        return st.sum(axis=1)

    @staticmethod
    def corner_weights(lattice: np.ndarray) -> np.ndarray:
        u, v = lattice[:, 0], lattice[:, 1]
        return np.stack([1 - u - v, u, v], axis=1)

    @staticmethod
    def classify(src: PatchSource, f: np.ndarray):
        t = src.topo
        h0 = t.faces.offsets[f]
        hs = np.stack([h0, h0 + 1, h0 + 2], axis=1)
        v = t.he_src[hs]
        smooth = src.smooth[v]
        smooth6 = smooth & (src.valence[v] == 6)
        regular = smooth6.all(axis=1)
        ea = src.edge_inf[t.he_edge[hs]]  # infinitely sharp sides h_0, h_1, h_2
        za = src.edge_zero[t.he_edge[hs]]
        # A regular boundary side h_i: an infinitely sharp side (a boundary or an interior
        # crease) whose ends have no other sharp edges than the crease, three faces on this side
        # of it, the other two sides smooth and the third corner regular.
        crease_end = (
            (src.sharp.vertex[v] == 0) & (src.k_pos[v] == 2) & (src.k_inf[v] == 2) & ~t.nonmanifold_vertex[v]
        )
        nxt, opp = [1, 2, 0], [2, 0, 1]
        side = ea & crease_end & crease_end[:, nxt] & smooth6[:, opp] & za[:, nxt] & za[:, opp]
        side &= TrianglePatches._three_faces_each_end(src, hs)
        boundary = side.any(axis=1) & ~regular
        ev_corner = smooth & ~smooth6
        n_ev = ev_corner.sum(axis=1)
        ev = ~regular & ~boundary & (n_ev == 1) & (smooth6 | ev_corner).all(axis=1)
        kind = np.where(regular | boundary, 0, np.where(ev, 1, 2))
        rot = np.where(boundary, np.argmax(side, axis=1), np.argmax(ev_corner, axis=1))
        val = src.valence[v[np.arange(len(f)), rot]]
        sides = np.zeros((len(f), 4), dtype=bool)
        sides[:, 0] = boundary  # in the frame of corner ``rot``, the sharp side is h_0
        return kind, np.where(kind == 2, 0, rot), np.where(ev, val, 0), sides

    @staticmethod
    def _three_faces_each_end(src: PatchSource, hs: np.ndarray) -> np.ndarray:
        """``[F, 3]``: side ``h_i`` (``c_i -> c_{i+1}``) has three faces on the triangle's side at
        both ends before the next infinitely sharp edge (a boundary, or an interior crease,
        whose two sides then subdivide apart): the lattice of a regular boundary patch."""
        t = src.topo
        nx, pv, tw = t.he_next, t.he_prev, t.he_twin

        def walk(h, f):
            return np.where(h >= 0, f(np.maximum(h, 0)), -1)

        # At c_i: across h_{i-1} (c_i -> c_{i-1} in the next face), then once more; the edge
        # entering c_i there must be sharp.
        g = walk(tw[pv[hs]], lambda h: tw[pv[h]])  # c_i -> (-1, 1)
        far0 = walk(g, lambda h: pv[h])  # (-1, 0) -> c_i
        # At c_{i+1}: across h_{i+1}, then once more; the edge leaving c_{i+1} there.
        g1 = walk(tw[nx[hs]], lambda h: nx[h])  # c_{i+1} -> (1, 1)
        far1 = walk(walk(g1, lambda h: tw[h]), lambda h: nx[h])  # c_{i+1} -> (2, 0)
        ok = lambda h: (h >= 0) & src.edge_inf[t.he_edge[np.maximum(h, 0)]]  # noqa: E731
        return ok(far0) & ok(far1)

    @staticmethod
    def ev_points(t: Topology, h0: np.ndarray, n: int) -> np.ndarray:
        """``[F, n + 6]``: the vertex at the source of ``h0``, its ring ``e_0 .. e_{n-1}``
        counter-clockwise from the other end of ``h0``, then ``(2,-1), (2,0), (1,1), (0,2),
        (-1,2)`` of the triangle's lattice (``c0 = (0,0), c1 = (1,0), c2 = (0,1)``)."""
        nx, pv, tw, dst = t.he_next, t.he_prev, t.he_twin, t.he_dst
        cols = [t.he_src[h0]]
        g = h0
        for _ in range(n):
            cols.append(dst[g])
            g = tw[pv[g]]
        h1 = nx[h0]
        g1 = nx[tw[h1]]
        g2 = nx[tw[g1]]
        g3 = nx[tw[g2]]
        k1 = tw[pv[tw[h1]]]
        k2 = tw[pv[k1]]
        k3 = tw[pv[k2]]
        cols += [dst[g3], dst[g2], dst[g1], dst[k2], dst[k3]]
        return np.stack(cols, axis=1)

    @classmethod
    def regular_points(cls, src: PatchSource, f: np.ndarray, rot: np.ndarray, sides: np.ndarray):
        """``(index [F, 12], weights [F, 12, 12])`` of regular triangles in the frame of corner
        ``rot``; with ``sides[:, 0]`` the side ``h_0`` is a boundary: the three points across it
        are phantoms ``p_a + p_b - p_mirror`` (mirror image across the line of ``h_0``)."""
        t = src.topo
        h0 = t.faces.offsets[f] + rot
        n = len(f)
        g = np.zeros((n, 12, 12))
        g[:, np.arange(12), np.arange(12)] = 1.0
        bnd = sides[:, 0]
        idx = np.zeros((n, 12), dtype=np.int64)
        if np.any(~bnd):
            idx[~bnd] = cls.ev_points(t, h0[~bnd], 6)
        if np.any(bnd):
            idx[bnd] = cls._boundary_points(t, h0[bnd])
            # Across h_0 (the line v = 0): (0,-1) <- mirror (-1,1); (1,-1) <- (0,1); (2,-1) <- (1,1).
            for target, a, b, mirror in ((5, 4, 0, 3), (6, 0, 1, 2), (7, 1, 8, 9)):
                g[bnd, target] = g[bnd, a] + g[bnd, b] - g[bnd, mirror]
        return idx, g

    @staticmethod
    def _boundary_points(t: Topology, h0: np.ndarray) -> np.ndarray:
        """The 12 slots of a triangle whose side ``h0`` is a boundary (slots 5, 6, 7 across it
        are left at the triangle's corner and filled by phantoms)."""
        nx, pv, tw, dst = t.he_next, t.he_prev, t.he_twin, t.he_dst
        h1, h2 = nx[h0], pv[h0]
        c0, c1, c2 = t.he_src[h0], t.he_src[h1], t.he_src[h2]
        # c0's ring counter-clockwise from c1 on the boundary: c1, c2, (-1, 1), (-1, 0).
        g = tw[h2]  # c0 -> c2
        g = tw[pv[g]]  # c0 -> (-1, 1)
        m11 = dst[g]
        m10 = t.he_src[pv[g]]  # (-1, 0), the far end of the boundary edge
        g1 = nx[tw[h1]]  # c1 -> (1, 1)
        g2 = nx[tw[g1]]  # c1 -> (2, 0)
        k1 = tw[pv[tw[h1]]]
        k2 = tw[pv[k1]]
        k3 = tw[pv[k2]]
        out = [c0, c1, c2, m11, m10, c0, c0, c0, dst[g2], dst[g1], dst[k2], dst[k3]]
        return np.stack(out, axis=1)

    @classmethod
    def grid_points(cls, t: Topology, h0: np.ndarray) -> np.ndarray:
        return cls.ev_points(t, h0, 6)
