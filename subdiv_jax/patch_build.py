"""Host construction of a :class:`~subdiv_jax.patch_table.PatchTable` from an evaluator.

Everything the evaluator's host path does per query is done here once per face, with the same
functions (classification, control points, adaptive refinement, Stam's tables), so that the
table's answers equal the host path's:

1. every ptex face's cells of the isolation level (the faces its ``(u, v)`` descend to);
2. a node per face of the isolation level: its regular patch, its extraordinary ring, or, for
   the faces the host refines adaptively, the quadtree of every sub-face that refinement can
   reach, level by level to ``max_depth``, all the sub-faces of a level refined together (each
   in its own copy of its two-ring, as the host does); at ``max_depth`` the remaining faces get
   the host's (bi)linear fallback patch;
3. the patches' control points as rows over the cage, padded into ``[P, N, S]``;
4. Stam's tables of the valences that occur.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .errors import OptionError
from .evaluator.host import fallback, local_rows, refine_around
from .evaluator.queries import to_level
from .evaluator.stam import MAX_POWER, stam_tables
from .patch_bases import power_matrix
from .patch_table import SHALLOW_LEVELS, PatchTable, iso_cells
from .patches import coo_to_csr
from .ptex import quad_ptex
from .stencil import frozen, on_device

MAX_TREE_NODES = 250_000  # adaptive sub-faces kept in one table (semi-sharp creases grow 2^depth)
# A point inside each child (quads: the four quadrants; triangles: the corner ones, the middle).
_CENTRES = {"bicubic": np.array([[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.25, 0.75]]),
            "loop_box": np.array([[1, 1], [4, 1], [1, 4], [2, 2]]) / 6.0}


class _Patches:
    """Patches collected as row blocks over the cage; ``add`` returns their ids."""

    def __init__(self):
        self.blocks, self.rows, self.count = [], [], 0

    def add(self, rows: sp.csr_matrix, per_patch: int) -> np.ndarray:
        n = rows.shape[0] // per_patch
        self.blocks.append(rows.tocoo())
        self.rows.append(np.full(n, per_patch))
        ids = self.count + np.arange(n)
        self.count += n
        return ids

    def pack(self, n_cage: int, n_points: int):
        """``(index [P, S], weight [P, N, S])``, the support padded with vertex 0 at weight 0."""
        per = np.concatenate(self.rows) if self.rows else np.zeros(0, np.int64)
        first = np.concatenate([[0], np.cumsum(per)])
        row_start = np.concatenate([[0], np.cumsum([b.shape[0] for b in self.blocks])])
        r = np.concatenate([b.row + s for b, s in zip(self.blocks, row_start)])
        c = np.concatenate([b.col for b in self.blocks])
        v = np.concatenate([b.data for b in self.blocks])
        p = np.searchsorted(first, r, side="right") - 1
        j = r - first[p]
        key = p * np.int64(n_cage) + c
        uniq, inv = np.unique(key, return_inverse=True)
        up = uniq // n_cage
        slot = np.arange(len(uniq)) - np.searchsorted(up, np.arange(self.count))[up]
        width = int(slot.max()) + 1 if len(uniq) else 1
        index = np.zeros((self.count, width), dtype=np.int64)
        index[up, slot] = uniq % n_cage
        weight = np.zeros((self.count, n_points, width))
        np.add.at(weight, (p, j, slot[inv]), v)
        return index, weight


def _selection(idx: np.ndarray, n_src: int) -> sp.csr_matrix:
    """Rows picking the points ``idx [F, N]`` (``[F * N, n_src]``)."""
    return coo_to_csr(np.arange(idx.size), idx.reshape(-1), np.ones(idx.size), (idx.size, n_src))


def _power(rows: sp.csr_matrix, conv: np.ndarray) -> sp.csr_matrix:
    """Patches' ``K`` control-point rows each -> their power-basis coefficient rows."""
    n = rows.shape[0] // conv.shape[1]
    return (sp.kron(sp.identity(n), sp.csr_matrix(conv)) @ rows).tocsr()


def _leaves(ev, src, faces, kind, rot, val, sides, patches: _Patches, last: bool):
    """Patch ids of the faces of kinds 0 and 1 (and, if ``last``, kind 2 as the fallback): the
    power coefficients of regular and fallback patches, the ring points of Stam's."""
    pt = ev._patches
    conv = power_matrix(pt.basis)
    out = np.full(len(faces), -1, dtype=np.int64)
    n_src = src.topo.n_vertices
    sel = kind == 0
    if np.any(sel):
        idx, w = pt.regular_points(src, faces[sel], rot[sel], sides[sel])
        out[sel] = patches.add(_power(local_rows(n_src, idx, w) @ src.cage_map, conv), len(conv))
    for n in np.unique(val[kind == 1]):
        sel = (kind == 1) & (val == n)
        h0 = src.topo.faces.offsets[faces[sel]] + rot[sel]
        ring = pt.ev_points(src.topo, h0, int(n))
        out[sel] = patches.add(_selection(ring, n_src) @ src.cage_map, ring.shape[1])
    sel = (kind == 2) & last
    if np.any(sel):
        rows, pid, _ = fallback(ev, src, faces[sel], None, None, None, np.zeros((sel.sum(), 2, 3)), None)
        out[sel] = patches.add(_power(rows @ src.cage_map, conv), len(conv))[pid]
    return out


def build_patch_table(ev) -> PatchTable:
    """The patch table of evaluator ``ev`` (host work, once)."""
    pt = ev._patches
    nc = len(pt.CHILD)
    src = ev._source
    patches = _Patches()
    n_iso = src.topo.n_faces
    kind, rot, val = ev._kind.copy(), ev._rot.copy(), ev._valence.copy()
    last = ev.max_depth == 0
    node_patch = [_leaves(ev, src, np.arange(n_iso), kind, rot, val, ev._sides, patches, last)]
    if last:
        rot = np.where(kind == 2, 0, rot)
        kind = np.where(kind == 2, 0, kind)
    kinds, rots, vals = [kind], [rot], [val]
    links = []  # (parent nodes, their children [.., nc]) per depth
    frontier, faces = np.nonzero(kind == 2)[0], np.nonzero(kind == 2)[0]
    n_nodes, depth = n_iso, 0
    for d in range(1, ev.max_depth + 1):
        if frontier.size == 0:
            break
        if n_nodes + nc * frontier.size > MAX_TREE_NODES:
            raise OptionError(
                f"adaptive refinement reaches {frontier.size} sub-faces at depth {d}: more than the "
                f"patch table holds (semi-sharp creases grow 2^depth); use a smaller max_depth"
            )
        rep = np.repeat(faces, nc)
        uv = np.tile(_CENTRES[pt.basis], (len(faces), 1))
        src, child, _ = refine_around(ev, src, rep, np.broadcast_to(pt.ROT[0], (len(rep), 2, 3)).copy(), uv)
        kind, rot, val, sides = pt.classify(src, child)
        last = d == ev.max_depth
        node_patch.append(_leaves(ev, src, child, kind, rot, val, sides, patches, last))
        ids = n_nodes + np.arange(len(child))
        links.append((frontier, ids.reshape(-1, nc)))
        if last:
            rot = np.where(kind == 2, 0, rot)
            kind = np.where(kind == 2, 0, kind)
        kinds.append(kind), rots.append(rot), vals.append(val)
        frontier, faces = ids[kind == 2], child[kind == 2]
        n_nodes += len(child)
        depth = d
    kind, rot, val = np.concatenate(kinds), np.concatenate(rots), np.concatenate(vals)
    node_patch = np.concatenate(node_patch)
    node_child = np.zeros((len(kind), nc), dtype=np.int64)
    for parents, kids in links:
        node_child[parents] = kids
    # Stam's tables in the power basis: entry 0 the identity; per valence the limit point, then
    # the sub-patches Pick_j A^k.
    conv = power_matrix(pt.basis)
    n_mono = len(conv)
    valences = np.unique(val[kind == 1]).astype(int)
    rings = [stam_tables(ev, n) for n in valences]
    n_points = max([n_mono] + [len(r.limit) for r in rings])
    per_valence = 1 + 3 * (MAX_POWER + 1)
    tables = np.zeros((1 + per_valence * len(rings), n_mono, n_points))
    tables[0, :, :n_mono] = np.eye(n_mono)
    base = {}
    for i, (n, r) in enumerate(zip(valences, rings)):
        b = 1 + per_valence * i
        base[n] = b
        width = len(r.limit)
        tables[b, 0, :width] = r.limit  # the limit point: the constant monomial only
        tables[b + 1 : b + per_valence, :, :width] = conv @ r.tables.reshape(-1, pt.n_ctrl, width)
    entry = np.array([base.get(int(n), 0) if k == 1 else 0 for k, n in zip(kind, val)], dtype=np.int64)
    # Stam's nodes grouped by valence, for the sub-patches of levels 0 .. SHALLOW_LEVELS.
    stam = np.nonzero(kind == 1)[0]
    stam = stam[np.argsort(val[stam], kind="stable")]
    node_sub = np.zeros(len(kind), dtype=np.int64)
    node_sub[stam] = np.arange(len(stam)) * 3 * (SHALLOW_LEVELS + 1)
    groups = tuple((base[int(n)], int(np.sum(val[stam] == n))) for n in valences)
    index, weight = patches.pack(ev.n_vertices, n_points)
    iso_node, iso_steps = _iso_cells(ev)
    i32 = lambda x: on_device(x, dtype=np.int32)  # noqa: E731
    return PatchTable(
        iso_node=i32(iso_node), iso_steps=i32(iso_steps), node_kind=i32(kind), node_rot=i32(rot),
        node_patch=i32(node_patch), node_entry=i32(entry), node_sub=i32(node_sub), node_child=i32(node_child),
        stam_patches=i32(node_patch[stam]), stam_groups=groups,
        patch_index=i32(index), patch_weight_bits=frozen(weight, ev.dtype),
        tables_bits=frozen(tables, ev.dtype), scheme=ev.scheme, n_vertices=ev.n_vertices,
        iso_levels=ev.isolation_levels, depth=depth,
    )


def _iso_cells(ev):
    """``(iso_node [n_ptex, 4^L], iso_steps [n_ptex])``: the face of the isolation level of each
    cell, found by descending the centre of every cell with the host's own descent."""
    levels = ev.isolation_levels
    face = np.searchsorted(ev.ptex_offsets, np.arange(ev.n_ptex), side="right") - 1
    quad_like = ev.faces.sizes[face] == len(ev._patches.ROT)
    steps = np.where(quad_like | (not quad_ptex(ev.scheme)), levels, levels - 1)
    cells = 4 ** levels
    iso_node = np.zeros((ev.n_ptex, cells), dtype=np.int64)
    for s in np.unique(steps):
        fid = np.nonzero(steps == s)[0]
        if quad_ptex(ev.scheme):
            g = (np.arange(2**s) + 0.5) / 2**s
            centres = np.stack(np.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
        else:
            centres = _CENTRES["loop_box"]
        q_fid = np.repeat(fid, len(centres))
        q_uv = np.tile(centres, (len(fid), 1))
        cur, _ = to_level(ev, q_fid, q_uv)
        cell, _ = iso_cells(ev.scheme, levels, np.full(len(q_fid), s), q_uv)
        iso_node[q_fid, cell] = cur
    return iso_node, steps
