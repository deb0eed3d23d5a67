"""The gather tables of :mod:`subdiv_jax.stencil` at every width: the unrolled blocks of 8
columns and their remainder, the loop over blocks of tables wider than 64, the overflow list, and
the transpose rule (rows summed in partial sums) equal to the transposed matrix."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from subdiv_jax.stencil import Stencil


def _matrix(n_rows, n_cols, row_counts, seed=0):
    """A random sparse matrix whose row ``i`` has ``row_counts[i]`` entries."""
    rng = np.random.default_rng(seed)
    rows = np.repeat(np.arange(n_rows), row_counts)
    cols = np.concatenate([rng.choice(n_cols, c, replace=False) for c in row_counts])
    return sp.csr_matrix((rng.uniform(-1, 1, len(rows)), (rows, cols)), shape=(n_rows, n_cols))


@pytest.mark.parametrize("width", [1, 3, 4, 7, 8, 9, 16, 19, 25, 36, 64, 70, 83])
def test_every_width_applies_the_matrix_and_its_transpose(width):
    rng = np.random.default_rng(width)
    counts = np.full(40, width)
    counts[::3] = max(1, width - 2)  # padded slots
    m = _matrix(40, 120, counts, seed=width)
    s = Stencil.from_scipy(m)
    assert s.forward[0].width == width
    x = rng.standard_normal((120, 3)).astype(np.float32)
    g = rng.standard_normal((40, 3)).astype(np.float32)
    np.testing.assert_allclose(np.asarray(s(jnp.asarray(x))), m @ x, rtol=2e-5, atol=2e-5)
    _, vjp = jax.vjp(s, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(vjp(jnp.asarray(g))[0]), m.T @ g, rtol=2e-5, atol=2e-5)
    # The transposed map applied as a map of its own sums in column order, as the forward does:
    # both equal ``S^T g`` to rounding.
    np.testing.assert_allclose(np.asarray(s.T(jnp.asarray(g))), m.T @ g, rtol=2e-5, atol=2e-5)
    # ... and the reverse of that map runs the wide forward table in partial sums.
    _, vjp_t = jax.vjp(s.T, jnp.asarray(g))
    np.testing.assert_allclose(np.asarray(vjp_t(jnp.asarray(x))[0]), m @ x, rtol=2e-5, atol=2e-5)


def test_overflow_entries_and_reverse_of_reverse():
    # Most rows short, a few long: the chosen width leaves the long rows' ends in the overflow list.
    counts = np.full(300, 3)
    counts[[5, 77, 210]] = 90
    m = _matrix(300, 400, counts, seed=1)
    s = Stencil.from_scipy(m)
    assert s.forward[0].tail_row.shape[0] > 0 and s.forward[0].width < 90
    x = jnp.asarray(np.random.default_rng(2).standard_normal((400, 2)), jnp.float32)
    g = jnp.asarray(np.random.default_rng(3).standard_normal((300, 2)), jnp.float32)
    np.testing.assert_allclose(np.asarray(s(x)), m @ np.asarray(x), rtol=2e-5, atol=2e-5)
    transpose = jax.linear_transpose(s, x)
    np.testing.assert_allclose(np.asarray(transpose(g)[0]), m.T @ np.asarray(g), rtol=2e-5, atol=2e-5)
    # Transposing twice gives the forward map back, summed in column order: the same bits as s(x).
    again = jax.linear_transpose(lambda h: transpose(h)[0], g)
    np.testing.assert_array_equal(np.asarray(again(x)[0]), np.asarray(s(x)))


def test_transpose_under_jit_vmap_and_forward_mode():
    m = _matrix(50, 80, np.full(50, 21), seed=4)
    s = Stencil.from_scipy(m)
    x = jnp.asarray(np.random.default_rng(5).standard_normal((4, 80, 3)), jnp.float32)
    loss = jax.jit(jax.vmap(jax.grad(lambda c: jnp.sum(s(c) ** 2))))
    want = np.stack([2 * m.T @ (m @ np.asarray(c, np.float64)) for c in x])
    np.testing.assert_allclose(np.asarray(loss(x)), want, rtol=1e-4, atol=1e-4)
    _, tangent = jax.jvp(s, (x[0],), (x[1],))
    np.testing.assert_allclose(np.asarray(tangent), m @ np.asarray(x[1]), rtol=2e-5, atol=2e-5)
