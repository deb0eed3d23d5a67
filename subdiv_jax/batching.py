"""Datasets of many meshes: plans of bucketed shapes, and stacks of plans.

``sj.plan(faces, scheme, levels, bucket=True)`` rounds every shape of the plan up to a bucket:
the vertex and face counts of every level to :func:`bucket_size` (quarter-octave steps: at most
25% padding), every table's width to one of :data:`subdiv_jax.table_packing.WIDTHS`, every overflow
list to a power of two. Meshes of similar size then give plans whose leaves have identical
shapes, so a jitted step compiles once for all of them. The padded vertices are zero in, zero out
(rows past a mesh's own count are exactly zero); padded faces are rows of ``-1``; each plan keeps
its own counts (``plan.n_vertices_in``, ``plan.n_vertices_out``; ``plan.n_in`` and
``plan.n_out`` are the padded sizes).

``sj.stack_plans(plans)`` pads plans of one scheme, level count and options to a common shape
(the largest of each) and stacks them: every leaf gets a leading axis ``B``; the stack maps
zero-padded cages ``[B, V_in, C]`` to ``[B, V_out, C]``, and ``jax.vmap`` over it works too.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import limit as limit_rules
from . import limit_stencils
from .errors import OptionError
from .host_levels import HostTerm, padded
from .level_maps import LevelMap, ParameterMap
from .plan import Plan
from .stencil import Stencil, layout


def bucket_size(n: int) -> int:
    """The smallest of ``2^k, 1.25 2^k, 1.5 2^k, 1.75 2^k`` (at least 64) that is ``>= n``."""
    n = max(int(n), 1)
    if n <= 64:
        return 64
    base = 1 << (n.bit_length() - 1)
    return next(int(base * m) for m in (1, 1.25, 1.5, 1.75, 2) if base * m >= n)


def bucketed(plan: Plan) -> Plan:
    """``plan`` with every shape rounded up to its bucket (see the module docstring)."""
    info = plan._host("bucketing")
    sizes = [bucket_size(n) for n in info.n_vertices]
    rows = [bucket_size(f.n_faces) for f in info.faces]
    term_rows = {(lv, k): bucket_size(t.matrix.shape[0]) for lv, (_, terms) in enumerate(info.host_levels)
                 for k, t in enumerate(terms)}
    return _repack(plan, sizes, rows, term_rows, layouts=None)


def stack_plans(plans: list[Plan]) -> Plan:
    """Plans of one scheme, level count and options, padded to a common shape and stacked (a
    leading axis ``B`` on every leaf).

    Raises:
        OptionError: no plans, or plans that differ in scheme, levels, options, dtype or
            learnable parameters, or factorised plans.
    """
    plans = list(plans)
    if not plans:
        raise OptionError("stack_plans needs at least one plan")
    infos = [p._host("stack_plans") for p in plans]
    first = infos[0]
    def build(info, p):
        options = {k: v for k, v in info.options.items() if k != "bucket"}
        return (info.scheme, info.levels, np.dtype(info.dtype).name, repr(sorted(options.items())), sorted(p.params))

    for i, info in enumerate(infos[1:], 1):
        same = build(info, plans[i]) == build(first, plans[0])
        if not same or _limit_kind(plans[i]) != _limit_kind(plans[0]):
            raise OptionError(f"plan {i} differs from plan 0 in scheme, levels, options, dtype or parameters: "
                              "only plans built alike can be stacked")
    sizes = [max(v) for v in zip(*(info.n_vertices for info in infos))]
    rows = [max(f) for f in zip(*([int(n) for n in np.asarray(p.counts)[:, 1]] for p in plans))]
    term_rows = {}
    for p in plans:
        for lv, (_, terms) in enumerate(p._host_levels()):
            for k, t in enumerate(terms):
                term_rows[(lv, k)] = max(term_rows.get((lv, k), 0), t.matrix.shape[0])
    # Padding first, then the widest layout of every table across the plans.
    mats = [_matrices(p, sizes, term_rows) for p in plans]
    layouts = {}
    for m in mats:
        for key, matrix in m.items():
            fw, bw = layout(matrix, bucket=True), layout(matrix.T.tocsr(), bucket=True)
            old = layouts.get(key, ((0, 0), (0, 0)))
            layouts[key] = tuple((max(a[0], b[0]), max(a[1], b[1])) for a, b in zip(old, (fw, bw)))
    padded = [_repack(p, sizes, rows, term_rows, layouts) for p in plans]
    # Parameter tables of other lengths (Loop's per-valence beta, one sharpness per tag): padded
    # with entries no row reads.
    for name in plans[0].params:
        n = max(q.params[name].shape[0] for q in padded)
        padded = [_with_params(q, name, n) for q in padded]
    stacked = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *padded)
    info = padded[0].info
    return Plan(
        level_maps=stacked.level_maps, composed=None, params=stacked.params, face_levels=stacked.face_levels,
        counts=stacked.counts,
        info=dataclasses.replace(info, faces=None, host_levels=None, limit=None, batch=len(plans),
                                 report=[i.report for i in infos]),
        limit_maps=stacked.limit_maps, param_bounds=stacked.param_bounds,
    )


def _with_params(plan: Plan, name: str, n: int) -> Plan:
    from .parameters import UNBOUNDED

    table = plan.params[name]
    params = dict(plan.params, **{name: jnp.pad(table, (0, n - table.shape[0]))})
    bounds = dict(plan.param_bounds)
    if name in bounds:
        extra = jnp.tile(jnp.asarray([[0, UNBOUNDED, 0]], jnp.int32), (n - table.shape[0], 1))
        bounds[name] = jnp.concatenate([bounds[name], extra])
    return Plan(plan.level_maps, plan.composed, params, plan.face_levels, plan.counts, plan.info, plan.limit_maps, bounds)


def _limit_kind(plan: Plan) -> tuple[bool, bool]:
    """Whether ``plan`` has limit stencils, and a limit position among them."""
    return plan.limit_maps is not None, plan.limit_maps is not None and plan.limit_maps.position is not None


def _matrices(plan: Plan, sizes: list[int], term_rows: dict) -> dict:
    """Every host matrix of ``plan`` padded to ``sizes``, keyed by its place in the plan."""
    info = plan.info
    if plan.composed is not None:
        raise OptionError("bucketed and stacked plans need evaluation='levels'")
    out = {}
    for level, (base, terms) in enumerate(plan._host_levels()):
        out[("base", level)] = padded(base, sizes[level + 1], sizes[level])
        for k, t in enumerate(terms):
            out[("term", level, k)] = padded(t.matrix, term_rows[(level, k)], sizes[level])
    if plan.limit_maps is not None:  # the masks the plan holds
        masks = info.limit if info.limit is not None else limit_stencils.masks_from_stencils(plan.limit_maps)
        n = sizes[-1]
        for name in ("position", "tangent1", "tangent2"):
            m = getattr(masks, name)
            if m is not None and (name != "position" or plan.limit_maps.position is not None):
                out[("limit", name)] = padded(m, n, n)
    return out


def _repack(plan: Plan, sizes: list[int], rows: list[int], term_rows: dict, layouts) -> Plan:
    info = plan._host("bucketing")
    mats = _matrices(plan, sizes, term_rows)
    dtype = info.dtype

    def stencil(key):
        m = mats[key]
        shapes = layouts[key] if layouts is not None else (layout(m, bucket=True), layout(m.T.tocsr(), bucket=True))
        return Stencil.from_scipy(m, dtype, shapes=shapes)

    level_maps = tuple(
        LevelMap(
            base=stencil(("base", level)),
            terms=tuple(
                ParameterMap(stencil=stencil(("term", level, k)), name=term.name, rows=term.rows, basis=term.basis,
                             index=jnp.pad(term.index, (0, term_rows[(level, k)] - term.index.shape[0])))
                for k, term in enumerate(plan.level_maps[level].terms)
            ),
        )
        for level in range(info.levels)
    )
    limit_maps = None
    if plan.limit_maps is not None:
        limit_maps = limit_stencils.LimitStencils(
            position=stencil(("limit", "position")) if ("limit", "position") in mats else None,
            tangent1=stencil(("limit", "tangent1")) if ("limit", "tangent1") in mats else None,
            tangent2=stencil(("limit", "tangent2")) if ("limit", "tangent2") in mats else None,
            tangent_error=plan.limit_maps.tangent_error,
        )
    faces = tuple(_padded_faces(plan._host_faces(lv).as_array(), r) for lv, r in enumerate(rows))
    host_levels = [(mats[("base", lv)], [HostTerm(t.name, mats[("term", lv, k)], t.index, t.rows, t.basis)
                                         for k, t in enumerate(terms)])
                   for lv, (_, terms) in enumerate(plan._host_levels())]
    limit = None if info.limit is None else limit_rules.padded_masks(info.limit, sizes[-1])
    return Plan(
        level_maps=level_maps, composed=None, params=plan.params, face_levels=faces, counts=plan.counts,
        info=dataclasses.replace(info, options=dict(info.options, bucket=True), n_vertices=tuple(sizes),
                                 host_levels=host_levels, limit=limit),
        limit_maps=limit_maps, param_bounds=plan.param_bounds,
    )


def _padded_faces(faces: np.ndarray, rows: int):
    out = np.full((rows, faces.shape[1]), -1, dtype=np.int32)
    out[: len(faces)] = faces
    return jnp.asarray(out)
