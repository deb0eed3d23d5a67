"""Ptex parameters of the evaluator: the queries checked, each taken down to its face of the
isolation level, and the ptex location of every vertex of a refined level.
"""

from __future__ import annotations

import numpy as np

from .. import creases as crease_rules
from ..errors import OptionError, ParameterError
from ..mesh import Faces
from ..patches import apply_affine, compose_affine
from ..ptex import quad_ptex
from ..topology import build_topology


def validate(ev, face_ids, uv):
    """``(face_ids, uv)`` of queries as int64 and float64 arrays, checked, ``uv`` clipped to the domain.

    Raises:
        ParameterError: as :meth:`Evaluator.stencil <subdiv_jax.evaluator.Evaluator.stencil>`.
    """
    fid = np.asarray(face_ids)
    if fid.ndim != 1 or not (np.issubdtype(fid.dtype, np.integer) or fid.size == 0):
        raise ParameterError(f"face_ids must be a 1-d integer array, got shape {fid.shape} dtype {fid.dtype}")
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape != (len(fid), 2):
        raise ParameterError(f"uv must have shape [{len(fid)}, 2] for {len(fid)} face ids, got {uv.shape}")
    bad = np.nonzero((fid < 0) | (fid >= ev.n_ptex))[0]
    if bad.size:
        i = int(bad[0])
        raise ParameterError(
            f"face_ids[{i}] = {int(fid[i])} is not a ptex face (0 <= id < {ev.n_ptex}; "
            f"{bad.size} such queries)"
        )
    if not np.all(np.isfinite(uv)):
        i = int(np.nonzero(~np.isfinite(uv).all(axis=1))[0][0])
        raise ParameterError(f"uv[{i}] = {uv[i].tolist()} is not finite")
    out = ~ev._patches.in_domain(uv, 1e-9)
    if np.any(out):
        i = int(np.nonzero(out)[0][0])
        dom = "[0, 1]^2" if quad_ptex(ev.scheme) else "the triangle u, v >= 0, u + v <= 1"
        raise ParameterError(f"uv[{i}] = {uv[i].tolist()} is outside {dom} ({int(out.sum())} such queries)")
    return fid.astype(np.int64), ev._patches.clip(uv)


def to_level(ev, fid: np.ndarray, uv: np.ndarray):
    """Face of the isolation level and the affine map from ptex (u, v) to its coordinates."""
    pt = ev._patches
    m = len(fid)
    face = np.searchsorted(ev.ptex_offsets, fid, side="right") - 1
    sub = fid - ev.ptex_offsets[face]
    t = np.broadcast_to(pt.ROT[0], (m, 2, 3)).copy()
    base = ev._level_faces[0]
    sizes = base.sizes[face]
    if quad_ptex(ev.scheme):
        quad = sizes == 4
        i = np.where(quad, pt.child_index(uv), sub)
        t[quad] = pt.CHILD[i[quad]]
        cur = base.offsets[face] + i
    else:
        i = pt.child_index(uv)
        t = pt.CHILD[i].copy()
        cur = 4 * face + i
    for level in range(1, ev.isolation_levels):
        st = apply_affine(t, uv)
        i = pt.child_index(st)
        t = compose_affine(pt.CHILD[i], t)
        cur = pt.child_face(ev._level_faces[level], cur, i)
    return cur, t


def level_parameters(ev, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Evaluator.level_parameters <subdiv_jax.evaluator.Evaluator.level_parameters>` of ``ev``."""
    if not isinstance(levels, (int, np.integer)) or levels < 0:
        raise OptionError(f"levels must be a non-negative integer, got {levels!r}")
    pt = ev._patches
    inv_child = np.stack([_invert(c) for c in pt.CHILD])
    base = ev.faces
    if levels == 0:
        # Corner i of a quad (Loop: triangle) is corner i of its ptex face; corner k of an
        # n-gon is (0, 0) of its sub-face k.
        corner = np.arange(len(base.corners)) - np.repeat(base.offsets[:-1], base.sizes)
        f_of = base.face_of_corner
        single = (base.sizes == len(pt.ROT))[f_of]
        fid = ev.ptex_offsets[f_of] + np.where(single, 0, corner)
        uv = np.where(single[:, None], _corner_uv(pt, corner % len(pt.ROT)), 0.0)
        return _first_per_vertex(base.corners, base.n_vertices, fid, uv)
    # Faces of level ``levels`` and their maps to ptex coordinates, parent by parent.
    faces = _plan_faces(ev, levels)
    m = faces.n_faces
    q = np.arange(m)
    t = np.broadcast_to(pt.ROT[0], (m, 2, 3)).copy()
    for _ in range(levels - 1):
        i = q % 4
        t = compose_affine(inv_child[i], t)
        q = q // 4
    if quad_ptex(ev.scheme):
        f = base.face_of_corner[q]
        i = q - base.offsets[f]
        quad = base.sizes[f] == 4
        t[quad] = compose_affine(inv_child[i[quad]], t[quad])
        fid = ev.ptex_offsets[f] + np.where(quad, 0, i)
    else:
        i = q % 4
        t = compose_affine(inv_child[i], t)
        fid = ev.ptex_offsets[q // 4]
    n_c = len(pt.ROT)
    local = _corner_uv(pt, np.arange(n_c))  # [n_c, 2]
    uv = np.einsum("fij,cj->fci", t[:, :, :2], local) + t[:, None, :, 2]
    corners = faces.corners.reshape(m, n_c)
    return _first_per_vertex(corners.reshape(-1), faces.n_vertices, np.repeat(fid, n_c), uv.reshape(-1, 2))


def _invert(a: np.ndarray) -> np.ndarray:
    lin = np.linalg.inv(a[:, :2])
    return np.concatenate([lin, -(lin @ a[:, 2])[:, None]], axis=1)


def _corner_uv(pt, corner: np.ndarray) -> np.ndarray:
    quad = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
    tri = np.array([[0, 0], [1, 0], [0, 1]], np.float64)
    return (quad if len(pt.ROT) == 4 else tri)[corner]


def _first_per_vertex(corners, n_vertices, fid, uv):
    out_f = np.full(n_vertices, -1, dtype=np.int64)
    out_uv = np.full((n_vertices, 2), np.nan)
    order = np.arange(len(corners))[::-1]  # the first occurrence wins
    out_f[corners[order]] = fid[order]
    out_uv[corners[order]] = uv[order]
    return out_f, out_uv


def _plan_faces(ev, levels: int) -> Faces:
    """The faces of level ``levels`` (they do not depend on sharpness)."""
    topo = build_topology(ev.faces)
    faces = ev.faces
    for level in range(levels):
        step = ev._rules.refine(topo, crease_rules.Sharpness(
            vertex=np.zeros(topo.n_vertices), edge=np.where(topo.boundary_edge, np.inf, 0.0)), level)
        faces = step.faces
        if level + 1 < levels:
            topo = step.child_topology()
    return faces
