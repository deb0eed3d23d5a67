"""The device half of the evaluator: per-query patches as device arrays (:class:`EvalStencil`),
evaluated at ``(u, v)`` by jitted programs (positions, and derivatives by linearisation).
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ..errors import ParameterError
from ..patch_bases import bicubic_basis, loop_box_basis
from ..stencil import thawed

_BASES = {"bicubic": bicubic_basis, "loop_box": loop_box_basis}


class EvalStencil(eqx.Module):
    """Per-query patches of the limit surface as device arrays.

    Attributes:
        index: ``[P, S]`` cage vertices of each patch (padded with vertex 0 at weight 0).
        weight_bits: ``[P, K, S]`` the patch's ``K`` control points as combinations of those
            vertices, stored as the bit patterns of the floats (constants: no inexact-array
            filter trains them); ``weight`` reads them.
        patch: ``[M']`` the patch of each query.
        affine: ``[M', 2, 3]`` local patch coordinates ``affine[:, :, :2] @ uv + affine[:, :, 2]``.
        basis: ``"bicubic"`` (K = 16) or ``"loop_box"`` (K = 12).
        n_queries: the number ``M`` of queries (``M' >= M``: sizes are padded to buckets so that
            similar calls share a compiled program).
    """

    index: Int[Array, "patches support"]
    weight_bits: Int[Array, "patches controls support"]
    patch: Int[Array, " queries"]
    affine: Float[Array, "queries 2 3"]
    basis: str = eqx.field(static=True)
    n_queries: int = eqx.field(static=True)

    @property
    def weight(self) -> Float[Array, "patches controls support"]:
        return thawed(self.weight_bits)

    def __call__(self, cage: Float[Array, "*batch vertices channels"], uv: Float[Array, "queries 2"]):
        """Limit positions ``[*batch, M, C]`` at ``uv`` (the parameters the stencil was built for,
        or nearby ones: the patches' polynomials are evaluated, extended past their domain)."""
        return _evaluate(self, jnp.asarray(cage), _padded(self, uv))[..., : self.n_queries, :]

    def derivatives(self, cage, uv):
        """``(positions, d/du, d/dv)``, each ``[*batch, M, C]``."""
        out = _derivatives(self, jnp.asarray(cage), _padded(self, uv))
        return tuple(x[..., : self.n_queries, :] for x in out)


def _padded(st: EvalStencil, uv: Array) -> Array:
    uv = jnp.asarray(uv)
    if uv.shape != (st.n_queries, 2):
        raise ParameterError(f"uv must have shape [{st.n_queries}, 2] for this stencil, got {uv.shape}")
    return jnp.pad(uv, ((0, st.patch.shape[0] - st.n_queries), (0, 0)))


def query_bucket(n: int) -> int:
    return 1 << max(int(n) - 1, 0).bit_length()


def _local(st: EvalStencil, uv: Array, dtype) -> Array:
    a = st.affine.astype(dtype)
    return jnp.einsum("mij,mj->mi", a[:, :, :2], uv.astype(dtype)) + a[:, :, 2]


@jax.jit
def _evaluate(st: EvalStencil, cage: Array, uv: Array) -> Array:
    dtype = jnp.result_type(cage.dtype, uv.dtype, jnp.float32)
    gathered = jnp.take(cage.astype(dtype), st.index, axis=-2)  # [..., P, S, C]
    ctrl = jnp.einsum("pks,...psc->...pkc", st.weight.astype(dtype), gathered)
    basis = _BASES[st.basis](_local(st, uv, dtype))  # [M, K]
    return jnp.einsum("mk,...mkc->...mc", basis, jnp.take(ctrl, st.patch, axis=-3))


@jax.jit
def _derivatives(st: EvalStencil, cage: Array, uv: Array):
    dtype = jnp.result_type(cage.dtype, uv.dtype, jnp.float32)
    uv = uv.astype(dtype)
    f = partial(_evaluate, st, cage)
    pos, lin = jax.linearize(f, uv)
    du = lin(jnp.zeros_like(uv).at[:, 0].set(1))
    dv = lin(jnp.zeros_like(uv).at[:, 1].set(1))
    return pos, du, dv
