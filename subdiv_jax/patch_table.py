"""A device patch table: the limit surface at ``(ptex face, u, v)`` as one jitted gather program.

``table = ev.patch_table`` (built once per :class:`~subdiv_jax.evaluator.Evaluator` by
:mod:`subdiv_jax.patch_build`) holds, as device arrays, everything the evaluator's host path
decides per query:

* ``iso_node [n_ptex, 4^L]``: the face of the isolation level that holds each cell of a ptex
  face (the cell is found from ``(u, v)`` by ``iso_steps`` child steps, as the host descends);
* a forest of *nodes*: one per face of the isolation level, plus the quadtrees of sub-faces
  that adaptive refinement visits below the faces that are neither regular nor Stam's case.
  A node is a patch (kind 0: a regular box-spline/bicubic patch, with phantom points where it
  has them, or a (bi)linear fallback patch at ``max_depth``), Stam's case (kind 1: the ring of
  an extraordinary vertex with the tables of its valence) or internal (kind 2: ``node_child``);
* ``patch_weight [P, N, S]``: each patch's control points (Stam: its ``2n + 8`` / ``n + 6`` ring
  points) as combinations of the cage vertices ``patch_index [P, S]``;
* ``tables [E, K, N]``: entry 0 the identity, then per valence the limit row (broadcast) and
  ``Pick_j A^k`` for ``j = 1..3``, ``k = 0..MAX_POWER`` (:class:`~subdiv_jax.evaluator.stam._EVTables`).

A query descends the cells and the quadtree with comparisons only, picks its patch, table entry
and the affine map to local coordinates ``st``, and evaluates ``basis(st) @ tables[entry] @
(patch_weight[patch] @ cage[patch_index[patch]])``. The result equals the host path's (same
patches, same tables, same leaf rule) and is differentiable in the cage and in ``(u, v)``.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .errors import ParameterError
from .evaluator.stam import MAX_POWER
from .patch_bases import monomial_jets, power_jets
from .patches import QuadPatches, TrianglePatches
from .ptex import quad_ptex
from .schemes import SCHEMES
from .stencil import thawed

_FRAMES = {"bicubic": QuadPatches, "loop_box": TrianglePatches}  # by the schemes' PATCH trait
SHALLOW_LEVELS = 4  # Stam's sub-patches of levels 0..4 are tabled per call; deeper ones per query


class PatchTable(eqx.Module):
    """The limit surface of one topology as device arrays (see the module docstring).

    ``table.evaluate(cage, face_ids, uv, order)`` gives positions and derivatives,
    ``table.cage_weights(face_ids, uv)`` the limit points as rows over the cage. Both take
    traced ``face_ids [M]`` and ``uv [M, 2]`` (jit, vmap, grad).
    """

    iso_node: Int[Array, "ptex cells"]
    iso_steps: Int[Array, " ptex"]
    node_kind: Int[Array, " nodes"]
    node_rot: Int[Array, " nodes"]
    node_patch: Int[Array, " nodes"]
    node_entry: Int[Array, " nodes"]
    node_sub: Int[Array, " nodes"]
    node_child: Int[Array, "nodes children"]
    stam_patches: Int[Array, " stam"]
    patch_index: Int[Array, "patches support"]
    patch_weight_bits: Int[Array, "patches points support"]
    tables_bits: Int[Array, "entries controls points"]
    scheme: str = eqx.field(static=True)
    n_vertices: int = eqx.field(static=True)
    iso_levels: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    stam_groups: tuple = eqx.field(static=True)  # (first table entry, number of Stam patches) per valence

    # The weights are constants of the surface, stored as their floats' bit patterns (as a
    # stencil's, :mod:`subdiv_jax.stencil`): no inexact-array filter can train them.
    @property
    def patch_weight(self) -> Float[Array, "patches points support"]:
        return thawed(self.patch_weight_bits)

    @property
    def tables(self) -> Float[Array, "entries controls points"]:
        return thawed(self.tables_bits)

    @property
    def n_ptex(self) -> int:
        return self.iso_node.shape[0]

    def evaluate(self, cage: Float[Array, "*batch vertices channels"], face_ids, uv, order: int = 1, *, check: bool = True):
        """Limit positions and parametric derivatives at ptex faces ``face_ids [M]``, ``uv [M, 2]``.

        Returns ``pos`` for ``order=0``; ``(pos, (du, dv))`` for ``order=1``; ``(pos, (du, dv),
        (duu, duv, dvv))`` for ``order=2``; each ``[*batch, M, C]``. ``uv`` is located in the
        nearest point of the face's domain; values just outside extend the patch's polynomial.

        Raises: an error naming a face id outside ``0 .. n_ptex-1`` (at once for concrete ids, at
        run time under jit). ``check=False`` drops the run-time check, whose host callback keeps a
        jitted program out of JAX's persistent compilation cache: for ids known to be in range
        (those of :func:`subdiv_jax.ptex.walk`, say); a traced id out of range then gives NaN.
        """
        if order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        cage = jnp.asarray(cage)
        if cage.ndim < 2 or cage.shape[-2] != self.n_vertices:
            from .errors import VertexCountError

            raise VertexCountError(
                f"this patch table takes cages of shape [..., {self.n_vertices}, C], got {tuple(cage.shape)}"
            )
        face_ids, valid = self._checked(face_ids, check)
        out = _evaluate(self, cage, face_ids, jnp.asarray(uv), order)
        if valid is not None:
            out = jnp.where(valid[:, None], out, jnp.nan)
        if order == 0:
            return out[..., 0, :, :]
        pos, d1 = out[..., 0, :, :], (out[..., 1, :, :], out[..., 2, :, :])
        if order == 1:
            return pos, d1
        return pos, d1, (out[..., 3, :, :], out[..., 4, :, :], out[..., 5, :, :])

    def cage_weights(self, face_ids, uv, *, check: bool = True):
        """The limit points as rows over the cage: ``(index [M, S] int32, w, w_u, w_v)``, each
        ``[M, S]``, with ``pos = sum_s w[:, s, None] * cage[index[:, s]]`` (``w_u, w_v`` the rows
        of ``d/du, d/dv``; padding has weight 0). Face ids are checked as by :meth:`evaluate`."""
        face_ids, valid = self._checked(face_ids, check)
        index, w, wu, wv = _cage_weights(self, face_ids, jnp.asarray(uv))
        if valid is not None:
            w, wu, wv = (jnp.where(valid[:, None], a, jnp.nan) for a in (w, wu, wv))
        return index, w, wu, wv

    def _checked(self, face_ids, check: bool):
        """``(face_ids, valid)``: ids outside ``0 .. n_ptex-1`` refused at once when concrete, at
        run time (``eqx.error_if``) when traced and ``check``; traced without ``check``, they are
        replaced by 0 and ``valid [M]`` says which results to make NaN (never a neighbour's value)."""
        message = f"face_ids must be ptex faces 0 .. {self.n_ptex - 1}"
        if not isinstance(face_ids, jax.core.Tracer):
            ids = np.asarray(face_ids)
            bad = np.flatnonzero((ids < 0) | (ids >= self.n_ptex))
            if bad.size:
                raise ParameterError(f"{message}: face_ids[{bad[0]}] is {ids.flat[bad[0]]}")
            return jnp.asarray(face_ids), None
        face_ids = jnp.asarray(face_ids)
        valid = (face_ids >= 0) & (face_ids < self.n_ptex)
        if check:
            return eqx.error_if(face_ids, ~valid, message), None
        return jnp.where(valid, face_ids, 0), valid


# ---------------------------------------------------------------------------------------------
# Affine maps [M, 2, 3] of the parameter plane, on the device.


def _apply(t, uv):
    return t[:, :, 0] * uv[:, None, 0] + t[:, :, 1] * uv[:, None, 1] + t[:, :, 2]


def _compose(d, t, xp=jnp):
    """``d o t`` for stacks ``[M, 2, 3]`` (elementwise: these products are exact)."""
    return d[:, :, 0:1] * t[:, 0:1, :] + d[:, :, 1:2] * t[:, 1:2, :] + d[:, :, 2:3] * xp.asarray([0.0, 0.0, 1.0], t.dtype)


def _child_index(scheme: str, st, xp=jnp):
    s, t = st[:, 0], st[:, 1]
    if quad_ptex(scheme):
        return xp.where(s >= 0.5, xp.where(t >= 0.5, 2, 1), xp.where(t >= 0.5, 3, 0))
    return xp.where(s >= 0.5, 1, xp.where(t >= 0.5, 2, xp.where(s + t < 0.5, 0, 3)))


def _clip(scheme: str, uv):
    if quad_ptex(scheme):
        return jnp.clip(uv, 0.0, 1.0)
    uv = jnp.maximum(uv, 0.0)
    s = uv.sum(axis=1, keepdims=True)
    return jnp.where(s > 1, uv / jnp.maximum(s, 1.0), uv)


def iso_cells(scheme: str, iso_levels: int, steps, uv):
    """``(cell [M], affine [M, 2, 3])``: the cell of the isolation level that holds ``uv`` (the
    child indices of ``steps [M]`` levels, in base 4) and the map to that face's coordinates.
    Runs on numpy arrays too (the host builds the table with it)."""
    xp = np if isinstance(uv, np.ndarray) else jnp
    child = xp.asarray(_FRAMES[SCHEMES[scheme].PATCH].CHILD, dtype=uv.dtype)
    m = uv.shape[0]
    t = xp.broadcast_to(xp.eye(2, 3, dtype=uv.dtype), (m, 2, 3))
    cell = xp.zeros(m, dtype=np.int32)
    for level in range(iso_levels):
        i = _child_index(scheme, _apply(t, uv), xp)
        active = level < steps
        cell = xp.where(active, cell * 4 + i, cell)
        t = xp.where(active[:, None, None], _compose(child[i], t, xp), t)
    return cell, t


class _Located(NamedTuple):
    patch: Array  # [M] the query's patch (Stam: its ring)
    affine: Array  # [M, 2, 3] ptex (u, v) -> the local coordinates of the basis
    entry: Array  # [M] its entry in ``tables`` (0: the patch's own points)
    sub: Array  # [M] Stam's case at levels <= SHALLOW_LEVELS: its row in the sub-patch table, else -1


def _locate(table: PatchTable, fid, uv) -> _Located:
    """Each query's patch, table entry and local coordinates (no gradient flows here)."""
    fr = _FRAMES[SCHEMES[table.scheme].PATCH]
    uv = jax.lax.stop_gradient(_clip(table.scheme, uv))
    rot_maps = jnp.asarray(fr.ROT, dtype=uv.dtype)
    child = jnp.asarray(fr.CHILD, dtype=uv.dtype)
    cell, t = iso_cells(table.scheme, table.iso_levels, table.iso_steps[fid], uv)
    node = table.iso_node[fid, cell]

    def descend(_, carry):
        node, t = carry
        internal = table.node_kind[node] == 2
        i = _child_index(table.scheme, _apply(t, uv))
        t = jnp.where(internal[:, None, None], _compose(child[i], t), t)
        return jnp.where(internal, table.node_child[node, i], node), t

    node, t = jax.lax.fori_loop(0, table.depth, descend, (node, t))
    local = _compose(rot_maps[table.node_rot[node]], t)
    # Stam's case: the level k = floor(-log2 level(st)) sub-face at the vertex, and the regular
    # child of it that holds the query (the limit point below 2^-MAX_POWER and at the vertex).
    st = _apply(local, uv)
    level = st.max(axis=1) if quad_ptex(table.scheme) else st.sum(axis=1)
    _, expo = jnp.frexp(level)
    k = jnp.where(level > 0, jnp.maximum(-expo, 0), MAX_POWER + 1)
    k = jnp.where(level >= 1, 0, k)
    limit = k > MAX_POWER
    k = jnp.minimum(k, MAX_POWER)
    scaled = local * jnp.ldexp(jnp.ones_like(level), k)[:, None, None]
    sub = jnp.where(limit, 0, _child_index(table.scheme, _apply(scaled, uv)))
    stam = table.node_kind[node] == 1
    at_limit = jnp.asarray([[0.0, 0.0, 0.25], [0.0, 0.0, 0.25]], dtype=uv.dtype)  # a constant point
    affine = jnp.where(stam[:, None, None], jnp.where(limit[:, None, None], at_limit, _compose(child[sub], scaled)), local)
    entry = jnp.where(stam, table.node_entry[node] + jnp.where(limit, 0, 1 + (sub - 1) * (MAX_POWER + 1) + k), 0)
    shallow = stam & ~limit & (k <= SHALLOW_LEVELS)
    row = jnp.where(shallow, table.node_sub[node] + (sub - 1) * (SHALLOW_LEVELS + 1) + k, -1)
    return _Located(table.node_patch[node], affine, entry, row)


def _chain(rows: list, lin) -> list:
    """Partial derivatives with respect to ``st`` (order of ``JETS``, each ``[..., M, X]``) ->
    with respect to ``uv`` (``st = lin uv + o``, ``lin [M, 2, 2]``)."""
    out = [rows[0]]
    if len(rows) > 1:
        s, t = rows[1], rows[2]
        a, b, c, d = (lin[:, i, j, None] for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
        out += [s * a + t * c, s * b + t * d]
        if len(rows) > 3:
            ss, st, tt = rows[3], rows[4], rows[5]
            out += [
                ss * a * a + 2 * st * a * c + tt * c * c,
                ss * a * b + st * (a * d + c * b) + tt * c * d,
                ss * b * b + 2 * st * b * d + tt * d * d,
            ]
    return out


def _basis(table: PatchTable) -> str:
    return SCHEMES[table.scheme].PATCH


def _located(table: PatchTable, fid, uv, dtype):
    loc = _locate(table, fid, uv.astype(dtype))
    return loc, _apply(loc.affine, uv.astype(dtype))


def _general(table: PatchTable, loc: _Located, st, order: int, dtype):
    """``[M, D, N]``: each query's weights on its patch's rows (power coefficients or ring points),
    derivatives with respect to uv."""
    jets = monomial_jets(_basis(table), st, order)
    jets = jnp.stack(_chain([jets[:, i] for i in range(jets.shape[1])], loc.affine[:, :, :2]), axis=1)
    return jnp.einsum("mdk,mkn->mdn", jets, table.tables.astype(dtype)[loc.entry])


def _sub_patches(table: PatchTable, points, dtype):
    """Power coefficients ``[..., Q, n_mono, C]`` of Stam's sub-patches of levels
    0..SHALLOW_LEVELS (``Pick_j A^k`` times each ring ``points [..., P, N, C]``), in the rows of
    ``node_sub``."""
    n_mono = table.tables.shape[1]
    out, start = [], 0
    for entry, count in table.stam_groups:
        levels = table.tables[entry + 1 : entry + 1 + 3 * (MAX_POWER + 1)].reshape(3, MAX_POWER + 1, n_mono, -1)
        levels = levels[:, : SHALLOW_LEVELS + 1].astype(dtype).reshape(-1, n_mono, levels.shape[-1])
        ring = jnp.take(points, table.stam_patches[start : start + count], axis=-3)
        sub = jnp.einsum("ekn,...snc->...sekc", levels, ring)
        out.append(sub.reshape(sub.shape[:-4] + (-1,) + sub.shape[-2:]))
        start += count
    return jnp.concatenate(out, axis=-3) if out else points[..., :0, :n_mono, :]


@partial(jax.jit, static_argnames="order")
def _evaluate(table: PatchTable, cage, fid, uv, order: int):
    dtype = jnp.result_type(cage.dtype, uv.dtype, jnp.float32)
    loc, st = _located(table, fid, uv, dtype)
    n_mono = table.tables.shape[1]
    gathered = jnp.take(cage.astype(dtype), table.patch_index, axis=-2)  # [..., P, S, C]
    points = jnp.einsum("pns,...psc->...pnc", table.patch_weight.astype(dtype), gathered)
    # One polynomial per query: regular/fallback patches, then Stam's sub-patches.
    coef = jnp.concatenate([points[..., :n_mono, :], _sub_patches(table, points, dtype)], axis=-3)
    row = jnp.where(loc.sub >= 0, points.shape[-3] + loc.sub, loc.patch)
    rows = _chain(power_jets(_basis(table), st, jnp.take(coef, row, axis=-3), order), loc.affine[:, :, :2])
    out = jnp.stack(rows, axis=-3)  # [..., D, M, C]
    # Stam's case deeper than SHALLOW_LEVELS (and the limit point): its tables entry on its
    # ring, for the first ``cap`` such queries gathered together (all of them if there are more).
    deep = (loc.entry > 0) & (loc.sub < 0)
    m = fid.shape[0]
    cap = min(m, max(64, m // 32))

    def fix(out, idx):
        part = jax.tree_util.tree_map(lambda x: x[idx], loc)
        w = _general(table, part, st[idx], order, dtype)
        val = jnp.einsum("mdn,...mnc->...dmc", w, jnp.take(points, part.patch, axis=-3))
        return out.at[..., idx, :].set(val, mode="drop")

    return _compacted(deep, m, cap, fix, out)


def _compacted(mask, m: int, cap: int, fn, out):
    """``fn(out, idx)`` for the queries ``mask`` selects: the first ``cap`` of them gathered
    together, or all ``m`` queries (under a cond) when there are more."""
    rank = jnp.where(mask, jnp.cumsum(mask) - 1, cap)
    first = jnp.full(cap, m, dtype=rank.dtype).at[rank].set(jnp.arange(m, dtype=rank.dtype), mode="drop")
    return jax.lax.cond(mask.sum() > cap, lambda o: fn(o, jnp.where(mask, jnp.arange(m), m)), lambda o: fn(o, first), out)


@jax.jit
def _cage_weights(table: PatchTable, fid, uv):
    dtype = jnp.result_type(uv.dtype, jnp.float32)
    loc, st = _located(table, fid, uv, dtype)
    m, n_points = fid.shape[0], table.patch_weight.shape[1]
    # Weights on the patch's rows: the monomial jets themselves (regular and fallback patches),
    # or through Stam's table entry (gathered for those queries only).
    jets = monomial_jets(_basis(table), st, 1)
    jets = jnp.stack(_chain([jets[:, i] for i in range(3)], loc.affine[:, :, :2]), axis=1)
    coef = jnp.pad(jets, ((0, 0), (0, 0), (0, n_points - jets.shape[-1])))

    def stam(coef, idx):
        part = jax.tree_util.tree_map(lambda x: x[idx], loc)
        return coef.at[idx].set(_general(table, part, st[idx], 1, dtype), mode="drop")

    coef = _compacted(loc.entry > 0, m, min(m, max(64, m // 4)), stam, coef)
    w = jnp.einsum("mdn,mns->dms", coef, table.patch_weight.astype(dtype)[loc.patch])
    return table.patch_index[loc.patch], w[0], w[1], w[2]
