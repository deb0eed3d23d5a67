"""Patch bases of the limit surface and their derivatives, at local coordinates ``st [M, 2]``.

* ``"bicubic"``: the uniform bicubic B-spline of a regular Catmull-Clark face, 16 control points;
  point ``4 j + i`` sits at grid position ``(i - 1, j - 1)``.
* ``"loop_box"``: Loop's quartic box spline of a regular triangle, 12 control points at
  ``LOOP_LATTICE`` (the triangle's frame: ``c0 = (0, 0), c1 = (1, 0), c2 = (0, 1)``).

:func:`basis_jets` gives the functions with their first and second partial derivatives, in
closed form (the polynomials differentiated term by term).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

# Loop's quartic box spline on the 12 control points of a regular triangle, in the order of
# ``TrianglePatches.ev_points`` with n = 6 (lattice coordinates ``LOOP_LATTICE``): rows are control
# points, columns the monomials u^a v^b of ``LOOP_MONOMIALS``, times 1/24. Derived from our own
# Loop stencils and the regular limit mask 1/2 v + 1/12 sum(e): the limit values at the 15
# lattice points of level 2 in the triangle determine a quartic exactly (the values at the 45
# points of level 3 agree to 1e-13; tests/test_evaluator.py derives the table again). Stam
# (1999) tabulates the same functions in his own order; the table was not copied from there.
LOOP_LATTICE = np.array(
    [[0, 0], [1, 0], [0, 1], [-1, 1], [-1, 0], [0, -1], [1, -1], [2, -1], [2, 0], [1, 1], [0, 2], [-1, 2]],
    dtype=np.float64,
)
LOOP_MONOMIALS = [(a, d - a) for d in range(5) for a in range(d, -1, -1)]

# fmt: off
_LOOP_BASIS_TABLE = np.array([
    # 1  u   v  u2 uv  v2  u3 u2v uv2 v3  u4 u3v u2v2 uv3 v4
    [12,  0,  0, -24, -24, -24, 16, 24, 24, 16, -2, -4, 0, -4, -2],  # c0 (0, 0)
    [2,   8,  4,  12,  12,   0, -8, -12, -24, -8, -2, -4, 0, 8, 4],  # c1 (1, 0)
    [2,   4,  8,   0,  12,  12, -8, -24, -12, -8, 4, 8, 0, -4, -2],  # c2 (0, 1)
    [2,  -4,  4,   0, -12,   0, 4, 12, 0, -8, -2, -4, 0, 8, 4],      # (-1, 1)
    [2,  -8, -4,  12,  12,   0, -8, -12, 0, 4, 2, 4, 0, -4, -2],     # (-1, 0)
    [2,  -4, -8,   0,  12,  12, 4, 0, -12, -8, -2, -4, 0, 4, 2],     # (0, -1)
    [2,   4, -4,   0, -12,   0, -8, 0, 12, 4, 4, 8, 0, -4, -2],      # (1, -1)
    [0,   0,  0,   0,   0,   0, 4, 0, 0, 0, -2, -4, 0, 0, 0],        # (2, -1)
    [0,   0,  0,   0,   0,   0, 0, 0, 0, 0, 2, 4, 0, 0, 0],          # (2, 0)
    [0,   0,  0,   0,   0,   0, 4, 12, 12, 4, -2, -4, 0, -4, -2],    # (1, 1)
    [0,   0,  0,   0,   0,   0, 0, 0, 0, 0, 0, 0, 0, 4, 2],          # (0, 2)
    [0,   0,  0,   0,   0,   0, 0, 0, 0, 4, 0, 0, 0, -4, -2],        # (-1, 2)
], dtype=np.float64)
# fmt: on

N_CONTROL = {"bicubic": 16, "loop_box": 12}
# The power basis of each patch: monomials s^a t^b (bicubic: a, b <= 3, a fastest; Loop: degree <= 4).
MONOMIALS = {"bicubic": [(a, b) for b in range(4) for a in range(4)], "loop_box": LOOP_MONOMIALS}
# The partial derivatives, in order: (value, d/ds, d/dt, d2/ds2, d2/dsdt, d2/dt2).
JETS = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))
# Cubic B-spline pieces in the power basis: B_i(t) = sum_a _BSPLINE[a, i] t^a.
_BSPLINE = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]], dtype=np.float64) / 6.0


def power_matrix(basis: str) -> np.ndarray:
    """``[n_mono, K]``: a patch's power-basis coefficients from its ``K`` control points."""
    if basis == "bicubic":
        # control point 4 j + i has the basis function B_i(s) B_j(t)
        return np.stack([np.outer(_BSPLINE[b], _BSPLINE[a]).reshape(16) for a, b in MONOMIALS["bicubic"]])
    return _LOOP_BASIS_TABLE.T / 24.0


def _factor(a: int, d: int) -> float:
    """``d``-th derivative factor of ``x^a``: ``a (a-1) .. (a-d+1)``."""
    return float(np.prod(np.arange(a - d + 1, a + 1))) if d <= a else 0.0


def monomial_jets(basis: str, st: Float[Array, "m 2"], order: int) -> Float[Array, "m d n"]:
    """The monomials of ``basis`` and their partial derivatives up to ``order`` at ``st``:
    ``[M, D, n_mono]`` with ``D = 1, 3, 6`` rows in the order of ``JETS``."""
    s, t = st[:, 0], st[:, 1]
    rows = []
    for ds, dt in JETS[: (1, 3, 6)[order]]:
        cols = []
        for a, b in MONOMIALS[basis]:
            f = _factor(a, ds) * _factor(b, dt)
            cols.append(f * s ** max(a - ds, 0) * t ** max(b - dt, 0) if f else jnp.zeros_like(s))
        rows.append(jnp.stack(cols, axis=-1))
    return jnp.stack(rows, axis=1)


def power_jets(basis: str, st: Float[Array, "m 2"], coef, order: int) -> list:
    """The polynomials ``coef [..., M, n_mono, C]`` and their partial derivatives up to
    ``order`` at ``st`` (``D`` arrays ``[..., M, C]``, order of ``JETS``), as one elementwise sum."""
    s, t = st[:, 0, None], st[:, 1, None]
    top = 5
    sp_, tp_ = [jnp.ones_like(s)], [jnp.ones_like(t)]
    for _ in range(top):
        sp_.append(sp_[-1] * s)
        tp_.append(tp_[-1] * t)
    out = []
    for ds, dt in JETS[: (1, 3, 6)[order]]:
        acc = None
        for n, (a, b) in enumerate(MONOMIALS[basis]):
            f = _factor(a, ds) * _factor(b, dt)
            if f:
                term = (f * sp_[a - ds] * tp_[b - dt]) * coef[..., n, :]
                acc = term if acc is None else acc + term
        out.append(acc)
    return out


def _bspline_1d(t, d: int = 0):
    """The four cubic B-spline pieces at ``t`` (``d``-th derivative), ``[M, 4]``."""
    if d == 0:
        t2, t3 = t * t, t * t * t
        return jnp.stack([(1 - t) ** 3, 3 * t3 - 6 * t2 + 4, -3 * t3 + 3 * t2 + 3 * t + 1, t3], axis=-1) / 6.0
    if d == 1:
        t2 = t * t
        return jnp.stack([-0.5 * (1 - t) ** 2, 1.5 * t2 - 2 * t, -1.5 * t2 + t + 0.5, 0.5 * t2], axis=-1)
    return jnp.stack([1 - t, 3 * t - 2, 1 - 3 * t, t], axis=-1)


def bicubic_basis(st: Float[Array, "m 2"]) -> Float[Array, "m 16"]:
    """Uniform bicubic B-spline basis; control point ``4 j + i`` sits at grid ``(i - 1, j - 1)``."""
    bu = _bspline_1d(st[:, 0])
    bv = _bspline_1d(st[:, 1])
    return (bv[:, :, None] * bu[:, None, :]).reshape(st.shape[0], 16)


def loop_box_basis(st: Float[Array, "m 2"]) -> Float[Array, "m 12"]:
    """Loop's quartic box-spline basis at ``(u, v)`` in the regular triangle (12 functions)."""
    u, v = st[:, 0], st[:, 1]
    mono = jnp.stack([u**a * v**b for a, b in LOOP_MONOMIALS], axis=-1)
    return mono @ jnp.asarray(_LOOP_BASIS_TABLE, dtype=st.dtype).T / 24.0
