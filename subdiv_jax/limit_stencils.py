"""The device form of a plan's limit masks (:mod:`subdiv_jax.limit`) and the unit normal of two
limit tangents."""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .errors import OptionError
from .limit import LimitMasks
from .stencil import Stencil


class LimitStencils(eqx.Module):
    """Device form of :class:`LimitMasks`, held by a plan. ``position`` is ``None`` in a plan that
    keeps its refined positions and only holds the tangent masks."""

    position: Stencil | None
    tangent1: Stencil | None
    tangent2: Stencil | None
    tangent_error: str | None = eqx.field(static=True, default=None)

    @classmethod
    def from_masks(cls, masks: LimitMasks, dtype, *, position: bool = True) -> "LimitStencils":
        def pack(m):
            return None if m is None else Stencil.from_scipy(m, dtype=dtype)

        return cls(
            position=pack(masks.position) if position else None,
            tangent1=pack(masks.tangent1),
            tangent2=pack(masks.tangent2),
            tangent_error=masks.tangent_error,
        )

    @classmethod
    def from_masks_async(cls, masks: LimitMasks, executor, dtype, *, position: bool = True) -> Callable[[], "LimitStencils"]:
        """:meth:`from_masks` with the tables packed on ``executor`` threads; returns a function
        that waits for them and makes the device arrays in the calling thread."""
        def pack(m):
            return (lambda: None) if m is None else Stencil.from_scipy_async(m, executor, dtype=dtype)

        made = [pack(masks.position if position else None), pack(masks.tangent1), pack(masks.tangent2)]
        return lambda: cls(position=made[0](), tangent1=made[1](), tangent2=made[2](), tangent_error=masks.tangent_error)


def masks_from_stencils(maps: LimitStencils) -> LimitMasks:
    """The host masks of a plan's limit stencils (in their dtype; ``position`` ``None`` where the
    plan keeps its refined positions)."""
    host = lambda s: None if s is None else s.to_scipy()  # noqa: E731
    return LimitMasks(host(maps.position), host(maps.tangent1), host(maps.tangent2), maps.tangent_error)


def unit_normals(t1: Float[Array, "*b 3"], t2: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    """``t1 x t2`` normalised; zero where the cross product vanishes (with zero gradient there)."""
    if t1.shape[-1] != 3:
        raise OptionError(f"normals need 3-d points, got {t1.shape[-1]} channels")
    n = jnp.cross(t1, t2)
    sq = jnp.sum(n * n, axis=-1, keepdims=True)
    ok = sq > 0
    return jnp.where(ok, n / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)
