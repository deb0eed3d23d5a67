"""The evaluator's host path: per query, the patch that holds it (regular, Stam's or the
(bi)linear fallback), found through adaptive refinement of the faces that are neither, and its
control points as rows over the cage.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import creases as crease_rules
from .. import limit as limit_rules
from ..mesh import Faces
from ..patches import PatchSource, affine_rows, apply_affine, compose_affine, coo_to_csr, scale_affine
from ..topology import build_topology
from .queries import to_level
from .stam import MAX_POWER, stam_tables


def query_patches(ev, fid: np.ndarray, uv: np.ndarray):
    """``(index [P, S], weight [P, K, S], patch [M], affine [M, 2, 3])`` of checked queries: the
    arrays of :class:`~subdiv_jax.evaluator.EvalStencil`, before padding."""
    pt = ev._patches
    m = len(fid)
    face, t = to_level(ev, fid, uv)
    patch = np.zeros(m, dtype=np.int64)
    affine = np.zeros((m, 2, 3))
    blocks: list[sp.csr_matrix] = []  # [P_b * K, n_cage] control points of each block
    n_patches = 0
    src = ev._source
    kind, rot, val, sides = ev._kind[face], ev._rot[face], ev._valence[face], ev._sides[face]
    queries = np.arange(m)
    for depth in range(ev.max_depth + 1):
        last = depth == ev.max_depth
        for sel, builder in (
            (kind == 0, _regular),
            (kind == 1, _extraordinary),
            ((kind == 2) if last else np.zeros(len(kind), bool), fallback),
        ):
            if not np.any(sel):
                continue
            ctrl, pid, aff = builder(ev, src, face[sel], rot[sel], val[sel], sides[sel], t[sel], uv[queries[sel]])
            blocks.append((ctrl @ src.cage_map).tocsr())
            patch[queries[sel]] = n_patches + pid
            affine[queries[sel]] = aff
            n_patches += ctrl.shape[0] // pt.n_ctrl
        rest = kind == 2
        if last or not np.any(rest):
            break
        queries, face, t = queries[rest], face[rest], t[rest]
        src, face, t = refine_around(ev, src, face, t, uv[queries])
        kind, rot, val, sides = pt.classify(src, face)
    return _pack(ev, blocks, n_patches) + (patch, affine)


def _pack(ev, blocks, n_patches):
    k = ev._patches.n_ctrl
    if not blocks:
        return np.zeros((0, 1), np.int64), np.zeros((0, k, 1))
    c = sp.vstack(blocks).tocoo()
    p, j = c.row // k, c.row % k
    key = p * np.int64(ev.n_vertices) + c.col
    uniq, inv = np.unique(key, return_inverse=True)
    up = uniq // ev.n_vertices
    start = np.searchsorted(up, np.arange(n_patches))
    slot_of_uniq = np.arange(len(uniq)) - start[up]
    width = max(int(slot_of_uniq.max()) + 1, 1) if len(uniq) else 1
    index = np.zeros((n_patches, width), dtype=np.int64)
    index[up, slot_of_uniq] = uniq % ev.n_vertices
    weight = np.zeros((n_patches, k, width))
    np.add.at(weight, (p, j, slot_of_uniq[inv]), c.data)
    return index, weight


def local_rows(n_src: int, idx: np.ndarray, w: np.ndarray) -> sp.csr_matrix:
    """``[P * K, n_src]`` from per-patch control weights ``w [P, K, m]`` over ``idx [P, m]``."""
    p, k, mm = w.shape
    rows = np.repeat(np.arange(p * k), mm)
    cols = np.repeat(idx[:, None, :], k, axis=1).reshape(-1)
    return coo_to_csr(rows, cols, w.reshape(-1), (p * k, n_src))


def _regular(ev, src, face, rot, val, sides, t, uv):
    pt = ev._patches
    uniq, pid = np.unique(face, return_inverse=True)
    first = np.zeros(len(uniq), dtype=np.int64)
    first[pid] = np.arange(len(face))
    idx, w = pt.regular_points(src, uniq, rot[first], sides[first])
    aff = compose_affine(pt.ROT[rot], t)
    return local_rows(src.topo.n_vertices, idx, w), pid, aff


def _extraordinary(ev, src, face, rot, val, sides, t, uv):
    pt = ev._patches
    st = apply_affine(compose_affine(pt.ROT[rot], t), uv)
    level = pt.ev_level(st)
    mant, expo = np.frexp(level)
    k = np.where(level > 0, np.maximum(-expo, 0), MAX_POWER + 1)
    k = np.where(level >= 1, 0, k)
    limit = k > MAX_POWER
    k = np.minimum(k, MAX_POWER)
    scale = np.ldexp(1.0, k)
    local = scale_affine(compose_affine(pt.ROT[rot], t), scale)
    sub = pt.child_index(apply_affine(local, uv))
    if np.any((sub == 0) & ~limit):  # the scaled point has max(u, v) (u + v) >= 1/2
        raise AssertionError("a scaled query fell into the extraordinary sub-face")
    sub = np.where(limit, 0, sub)
    aff = compose_affine(pt.CHILD[sub], local)
    # The limit point: a constant patch, at a constant point (derivatives exactly zero).
    aff[limit] = affine_rows([[0, 0, 0.25], [0, 0, 0.25]])
    # Patches: (face, valence, k, sub); the limit point is sub 0.
    rows_all, pid_all = [], np.zeros(len(face), dtype=np.int64)
    n_done = 0
    for n in np.unique(val):
        sel = val == n
        tables, limit_row, _ = stam_tables(ev, int(n))
        key = np.stack([face[sel], k[sel], sub[sel]], axis=1)
        uniq, pid = np.unique(key, axis=0, return_inverse=True)
        pid = pid.reshape(-1)
        f_u, k_u, s_u = uniq.T
        first = np.zeros(len(uniq), dtype=np.int64)
        first[pid] = np.nonzero(sel)[0]
        h0 = src.topo.faces.offsets[f_u] + rot[first]
        idx = pt.ev_points(src.topo, h0, int(n))
        w = np.where(
            (s_u == 0)[:, None, None],
            np.broadcast_to(limit_row, (len(uniq), pt.n_ctrl, len(limit_row))),
            tables[np.maximum(s_u, 1) - 1, k_u],
        )
        rows_all.append(local_rows(src.topo.n_vertices, idx, w))
        pid_all[sel] = n_done + pid
        n_done += len(uniq)
    return sp.vstack(rows_all).tocsr(), pid_all, aff


def fallback(ev, src, face, rot, val, sides, t, uv):
    """(Bi)linear interpolation of the exact limit points of the face's corners."""
    pt = ev._patches
    uniq, pid = np.unique(face, return_inverse=True)
    tp = src.topo
    n_c = len(pt.ROT)
    corners = tp.faces.corners[tp.faces.offsets[uniq][:, None] + np.arange(n_c)]
    lim = _limit_rows(ev, src, corners.reshape(-1))  # [F * n_c, n_src]
    cw = pt.corner_weights(pt.LATTICE)  # [K, n_c]
    rows = np.repeat(np.arange(len(uniq) * pt.n_ctrl), n_c)
    cols = (np.arange(len(uniq))[:, None, None] * n_c + np.arange(n_c)).repeat(pt.n_ctrl, axis=1).reshape(-1)
    vals = np.broadcast_to(cw, (len(uniq), pt.n_ctrl, n_c)).reshape(-1)
    comb = coo_to_csr(rows, cols, vals, (len(uniq) * pt.n_ctrl, len(uniq) * n_c))
    return (comb @ lim).tocsr(), pid, t.copy()


def _limit_rows(ev, src: PatchSource, verts: np.ndarray) -> sp.csr_matrix:
    """Limit-position masks of ``verts`` at the source level: those of ``sj.plan(...,
    limit=True)`` (:func:`subdiv_jax.limit.limit_masks`; level 0, as in :func:`refine_around`)."""
    return limit_rules.limit_masks(ev._rules, src.topo, src.sharp, 0).position[verts]


def refine_around(ev, src: PatchSource, face: np.ndarray, t: np.ndarray, uv: np.ndarray):
    """Refine the two-rings of ``face`` one level (as one union mesh) and move every query to
    the child face that holds it. Returns the new source, the queries' faces and maps."""
    pt = ev._patches
    tp = src.topo
    roots, copy_of = np.unique(face, return_inverse=True)
    nf, nv = tp.n_faces, tp.n_vertices
    inc = sp.csr_matrix((np.ones(len(tp.he_src)), (tp.he_face, tp.he_src)), shape=(nf, nv))
    sel = sp.csr_matrix((np.ones(len(roots)), (np.arange(len(roots)), roots)), shape=(len(roots), nf))
    ring = sel
    for _ in range(2):
        ring = ((ring @ inc) @ inc.T).tocsr()
    ring = ring.tocoo()
    order = np.lexsort((ring.col, ring.row))
    copy, f = ring.row[order].astype(np.int64), ring.col[order].astype(np.int64)
    sizes = tp.faces.sizes[f]
    start = np.repeat(tp.faces.offsets[f], sizes)
    local = np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    corner_v = tp.faces.corners[start + local]
    corner_copy = np.repeat(copy, sizes)
    vkey = corner_copy * np.int64(nv) + corner_v
    ukeys, new_v = np.unique(vkey, return_inverse=True)
    src_v = ukeys % nv
    union = Faces(corners=new_v.astype(np.int64), offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                  n_vertices=len(ukeys))
    ut = build_topology(union)
    e = crease_rules.find_edges(tp, src_v[ut.edges])
    edge_s = np.where(ut.boundary_edge, np.inf, src.sharp.edge[e])
    method = getattr(src.sharp, "method", "uniform")
    try:
        usharp = crease_rules.Sharpness(vertex=src.sharp.vertex[src_v], edge=edge_s, method=method)
    except TypeError:
        usharp = crease_rules.Sharpness(vertex=src.sharp.vertex[src_v], edge=edge_s)
    step = ev._rules.refine(ut, usharp, 0)
    m = step.level_matrix(ut.n_vertices)
    child = step.child_topology()
    csharp = step.child_sharpness(child, method)
    cage_map = (m @ src.cage_map[src_v]).tocsr()
    # The union face of each query's root, then its child holding the query.
    root_pos = np.searchsorted(copy * np.int64(nf) + f, np.arange(len(roots)) * np.int64(nf) + roots)
    uface = root_pos[copy_of]
    st = apply_affine(t, uv)
    i = pt.child_index(st)
    new_t = compose_affine(pt.CHILD[i], t)
    new_face = pt.child_face(union, uface, i)
    return PatchSource(child, csharp, cage_map), new_face, new_t
