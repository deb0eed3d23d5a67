"""The energy of :mod:`fitting.losses` as JAX residuals, for the optimistix inner solves of
:mod:`fitting.solve` (the direct solve of :mod:`fitting.direct` assembles the same quadratic on
the host)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from subdiv_jax.errors import OptionError
from subdiv_jax.plan import Plan
from subdiv_jax.stencil import Stencil

from .losses import ROBUST_LOSSES


class Terms(eqx.Module):
    """Everything an outer iteration freezes: footpoints, correspondences, weights.

    Square roots of the weights are stored (``s*``), already divided by the counts ``M``, ``K``,
    ``N`` and multiplied by the problem's overall scale.
    """

    plan: Plan
    # scan to surface
    tri: Int[Array, "M 3"]
    bary: Float[Array, "M 3"]
    points: Float[Array, "M 3"]
    normal: Float[Array, "M 3"]
    s_plane: Float[Array, " M"]
    s_point: Float[Array, " M"]
    # surface to scan (one row per refined vertex)
    near: Float[Array, "K 3"]
    near_normal: Float[Array, "K 3"]
    u_plane: Float[Array, " K"]
    u_point: Float[Array, " K"]
    # fairness
    laplacian: Stencil
    x_ref: Float[Array, "N 3"]
    s_fair: Float[Array, ""]


def residuals(x: Float[Array, "N 3"], terms: Terms):
    """The residual blocks of :math:`E` (a tuple of arrays; ``E = sum of squares``).

    Sums over the three corners and the three coordinates are written out: XLA on a CPU runs
    reductions over a length-3 axis several times slower than the unrolled sums (this function
    is applied, forward and transposed, at every conjugate-gradient step)."""
    refined = terms.plan(x)
    b, t = terms.bary, terms.tri
    q = b[:, 0:1] * refined[t[:, 0]] + b[:, 1:2] * refined[t[:, 1]] + b[:, 2:3] * refined[t[:, 2]]
    d = q - terms.points
    e = refined - terms.near
    return (
        terms.s_plane * _dot3(terms.normal, d),
        terms.s_point[:, None] * d,
        terms.u_plane * _dot3(terms.near_normal, e),
        terms.u_point[:, None] * e,
        terms.s_fair * terms.laplacian(x - terms.x_ref),
    )


def _dot3(a: Float[Array, "n 3"], b: Float[Array, "n 3"]) -> Float[Array, " n"]:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def energy(x: Float[Array, "N 3"], args) -> Float[Array, ""]:
    """The objective BFGS minimises: ``rho`` of the point-to-plane residuals (scan to surface and
    surface to scan) and half the squares of the others. ``args = (terms, kind, c_scan, c_surf)``
    where ``c_*`` are the robust scales of each row in residual units (the distance scale times
    the row's square-root weight)."""
    terms, kind, c_scan, c_surf = args
    r = residuals(x, terms)
    return (
        jnp.sum(_rho(r[0], kind, c_scan))
        + jnp.sum(_rho(r[2], kind, c_surf))
        + 0.5 * (jnp.sum(r[1] ** 2) + jnp.sum(r[3] ** 2) + jnp.sum(r[4] ** 2))
    )


def _rho(r, kind: str, c):
    if kind == "l2":
        return 0.5 * r**2
    c = jnp.maximum(c, 1e-300)
    if kind == "huber":
        a = jnp.abs(r)
        return jnp.where(a <= c, 0.5 * r**2, c * a - 0.5 * c**2)
    if kind == "cauchy":
        return 0.5 * c**2 * jnp.log1p((r / c) ** 2)
    if kind == "geman_mcclure":
        return 0.5 * r**2 / (1 + (r / c) ** 2)
    raise OptionError(f"unknown robust loss {kind!r}; choose from {ROBUST_LOSSES}")
