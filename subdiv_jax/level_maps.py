"""Level maps: one refinement step as device data, shared by surface and curve plans.

A step is a sparse map ``y = base x`` plus, for a scheme's learnable parameters, terms
``f(table)[index] * (S x)`` added to some of its rows (:class:`LevelMap`, :class:`ParameterMap`;
every map a :class:`~subdiv_jax.stencil.Stencil`, so the backward pass gathers too), ``f`` one
of the named :data:`BASES` (``"x"``, the parameter itself, unless a scheme's weights are not
affine in it). A plan of ``k`` levels applies its level maps in turn (:func:`refine`), or one
factorised stencil. On the host a level is its matrices (:mod:`subdiv_jax.host_levels`);
:func:`packed_level` packs them, :func:`host_levels_of` reads them back from the device tables.

Used by :class:`subdiv_jax.plan.Plan` (Loop's beta on the old vertices, the first rows) and
:class:`subdiv_jax.curves.CurvePlan` (the 4-point tension on the odd rows, one value for all).
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Int

from .host_levels import BASES, HostLevels, HostTerm
from .stencil import Stencil, on_device


class ParameterMap(eqx.Module):
    """``f(table)[index] * (stencil x)`` (``f(table)[0]`` on every row where ``index`` is
    ``None``), added to the rows ``start, start + step, ...`` of a level, ``rows = (start, step)``
    (default: the first ``stencil.n_out`` rows); ``f = BASES[basis]`` (default the table itself)."""

    stencil: Stencil
    index: Int[Array, " rows"] | None
    name: str = eqx.field(static=True)
    rows: tuple[int, int] = eqx.field(static=True, default=(0, 1))
    basis: str = eqx.field(static=True, default="x")

    def __check_init__(self):
        if self.basis not in BASES:
            raise ValueError(f"unknown parameter basis {self.basis!r} (one of {sorted(BASES)})")

    def __call__(self, x: Array, table: Array) -> Array:
        if self.basis != "x":  # in the working dtype (the identity leaves the table as it was)
            table = BASES[self.basis](table.astype(x.dtype))
        if self.index is None:
            return table[0].astype(x.dtype) * self.stencil(x)
        scale = table[self.index].astype(x.dtype)
        return scale.reshape(scale.shape + (1,) * (x.ndim - 1)) * self.stencil(x)


class LevelMap(eqx.Module):
    """One level: ``y = base x``, plus the terms of learnable parameters on their rows."""

    base: Stencil
    terms: tuple[ParameterMap, ...]

    def __call__(self, x: Array, params: dict[str, Array]) -> Array:
        y = self.base(x)
        for term in self.terms:
            value, (start, step) = term(x, params[term.name]), term.rows
            if (start, step) == (0, 1):  # the first rows: a concatenate, no scatter
                y = jnp.concatenate([y[: value.shape[0]] + value, y[value.shape[0] :]], axis=0)
            else:
                y = y.at[start : start + step * value.shape[0] : step].add(value)
        return y


def packed_level(base: sp.csr_matrix, terms: list[HostTerm], dtype, executor=None) -> Callable[[], LevelMap]:
    """A level's host matrices packed into tables (on ``executor`` threads when given, else now);
    the returned function makes the :class:`LevelMap` (device arrays, in the calling thread)."""
    if executor is None:
        stencils = [Stencil.from_scipy(m, dtype) for m in (base, *(t.matrix for t in terms))]
        made = [lambda s=s: s for s in stencils]
    else:
        made = [Stencil.from_scipy_async(m, executor, dtype=dtype) for m in (base, *(t.matrix for t in terms))]
    return lambda: LevelMap(
        base=made[0](),
        terms=tuple(
            ParameterMap(stencil=st(), index=None if t.index is None else on_device(t.index, np.int32),
                         name=t.name, rows=t.rows, basis=t.basis)
            for st, t in zip(made[1:], terms)
        ),
    )


def refine(level_maps: tuple[LevelMap, ...], composed: Stencil | None, x: Array, params: dict[str, Array]) -> Array:
    """Vertex-major ``x [n_in, ...]`` through the factorised stencil, or the level maps in turn."""
    if composed is not None:
        return composed(x)
    for level in level_maps:
        x = level(x, params)
    return x


def working(points: Array) -> Array:
    """Vertex-major ``points [..., n, C]`` in at least float32 (narrower points are accumulated
    in float32)."""
    return jnp.moveaxis(points, -2, 0).astype(jnp.promote_types(points.dtype, jnp.float32))


@jax.jit
def apply(level_maps: tuple[LevelMap, ...], composed: Stencil | None, points: Array, params: dict[str, Array]) -> Array:
    """``points [..., n_in, C]`` refined to ``[..., n_out, C]`` (in their own dtype)."""
    return jnp.moveaxis(refine(level_maps, composed, working(points), params), 0, -2).astype(points.dtype)


def host_levels_of(level_maps: tuple[LevelMap, ...], composed: Stencil | None) -> HostLevels:
    """The host matrices of a plan's levels, read back from its tables (in the tables' dtype);
    a factorised plan's from the level transposes its backward chain holds (no terms)."""
    if composed is not None:
        transposes = [Stencil((b,), (b,)).to_scipy() for b in composed.backward]
        return [(t.T.tocsr(), []) for t in reversed(transposes)]
    return [
        (m.base.to_scipy(), [HostTerm(t.name, t.stencil.to_scipy(), None if t.index is None else np.asarray(t.index),
                                      t.rows, t.basis) for t in m.terms])
        for m in level_maps
    ]
