"""Stam's tables of an extraordinary vertex: ``Pick_j A^k`` and the limit row, read off the
scheme's own level-1 matrix of a canonical neighbourhood (:mod:`subdiv_jax.neighbourhood`),
cached per scheme, options and valence.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..neighbourhood import closed_block, refine_disk, ring_disk

MAX_POWER = 60  # deepest level of Stam's recursion; below 2^-60 the limit point is used
_EV_CACHE: dict = {}  # Stam's tables per (scheme, options, valence), shared by evaluators


class _EVTables(NamedTuple):
    """``tables [3, MAX_POWER + 1, K, N]``: the control points of child ``j + 1`` of the
    level-``k`` sub-face at the vertex, ``Pick_j A^k``; ``limit [N]``: the limit point's row
    (``lim A^k``); ``matrix [N, N]``: the extended subdivision matrix ``A``."""

    tables: np.ndarray
    limit: np.ndarray
    matrix: np.ndarray


def stam_tables(ev, n: int) -> _EVTables:
    """Stam's tables for valence ``n``, from the scheme's own level-1 matrix of a canonical
    neighbourhood (see :class:`_EVTables`)."""
    key = ev._ev_key + (n,)
    if key in _EV_CACHE:
        return _EV_CACHE[key]
    pt = ev._patches
    disk = refine_disk(ring_disk(n, pt.ev_rings, pt.quads), ev.scheme, 1, ev._scheme_options)
    t0, t1 = disk.parent, disk.child
    h0 = np.array([t0.faces.offsets[0]])  # face 0 has its corner 0 at the centre
    c0 = pt.ev_points(t0, h0, n)[0]
    n_children = len(pt.CHILD)
    kids = pt.child_face(t0.faces, np.zeros(n_children, dtype=np.int64), np.arange(n_children))
    hk = t1.faces.offsets[kids]
    c1 = pt.ev_points(t1, hk[:1], n)[0]
    a = _restrict(disk.matrix, c1, c0, "extended subdivision matrix")
    picks = [_restrict(disk.matrix, pt.grid_points(t1, hk[j : j + 1])[0], c0, "sub-patch") for j in range(1, 4)]
    powers = np.empty((MAX_POWER + 1,) + a.shape)
    powers[0] = np.eye(len(c0))
    for k in range(1, MAX_POWER + 1):
        powers[k] = a @ powers[k - 1]
    tables = np.einsum("jkm,pmn->jpkn", np.stack(picks), powers)
    lim = a.copy()
    for _ in range(12):  # A^4096: the subdominant part is below 0.66^4096
        lim = lim @ lim
    limit_row = lim[0] / lim[0].sum()
    _EV_CACHE[key] = _EVTables(tables, limit_row, a)
    return _EV_CACHE[key]


def _restrict(s, rows: np.ndarray, cols: np.ndarray, what: str) -> np.ndarray:
    block = closed_block(s, rows, cols)
    if block is None:
        raise AssertionError(f"the {what} needs points outside the canonical neighbourhood")
    return block
