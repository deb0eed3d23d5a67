"""Curve subdivision (two_point, four_point, chaikin, bspline): exact masks, end rules, counts,
limits, gradients, batching and errors (a specification of subdiv_jax.curves)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import row
from jax.test_util import check_grads
from scipy.interpolate import BSpline

from subdiv_jax import curves
from subdiv_jax.errors import EmptyMeshError, NonFiniteError, OptionError, SubdivError, VertexCountError

SCHEMES = ("two_point", "four_point", "chaikin", "bspline")
BOTH = [(s, c) for s in SCHEMES for c in (True, False)]


def rows_equal(matrix, expected):
    """Every row of ``matrix`` equals the dict in ``expected`` (exactly: the weights are dyadic)."""
    assert matrix.shape[0] == len(expected)
    for i, want in enumerate(expected):
        want = {k: v for k, v in want.items() if v != 0}
        got = row(matrix, i)
        assert sorted(got) == sorted(want), (i, got, want)
        for k in want:
            assert got[k] == pytest.approx(want[k], abs=1e-15), (i, got, want)


def add(d, k, v):
    d[k] = d.get(k, 0.0) + v
    return d


def refine(x, scheme, levels, closed=True, **options):
    """The composed map on the host (``plan.matrix() @ x``); the device apply is checked against it
    in the invariance, batching and gradient tests below."""
    return curves.plan(len(x), scheme, levels, closed=closed, **options).matrix() @ x


def wiggly(n, d=3, seed=0, closed=True):
    """A noisy closed loop (or open arc) of ``n`` points in ``R^d``."""
    t = 2 * np.pi * np.arange(n) / n if closed else np.linspace(0, 2, n)
    base = np.stack([np.cos(t), np.sin(t)] + [0.3 * np.cos((j + 2) * t) for j in range(d - 2)], axis=1)[:, :d]
    return base + 0.05 * np.random.default_rng(seed).standard_normal((n, d))


# ---------------------------------------------------------------- exact masks, closed


N = 7


def test_two_point_closed_mask():
    m = curves.plan(N, "two_point", 1).matrix()
    exp = []
    for i in range(N):
        exp += [{i: 1.0}, {i: 0.5, (i + 1) % N: 0.5}]
    rows_equal(m, exp)


@pytest.mark.parametrize("w", [1 / 16, 0.1, -0.02])
def test_four_point_closed_mask(w):
    m = curves.plan(N, "four_point", 1, tension=w).matrix()
    exp = []
    for i in range(N):
        exp += [{i: 1.0}, {(i - 1) % N: -w, i: 0.5 + w, (i + 1) % N: 0.5 + w, (i + 2) % N: -w}]
    rows_equal(m, exp)


def test_four_point_default_is_dyn_levin_gregory():
    m = curves.plan(N, "four_point", 1).matrix()
    assert row(m, 1) == {N - 1: -1 / 16, 0: 9 / 16, 1: 9 / 16, 2: -1 / 16}
    assert curves.plan(N, "four_point").tension == 1 / 16
    assert curves.plan(N, "four_point", tension=np.float32(0.125)).tension == 0.125  # numpy scalars, 0-d arrays
    assert curves.plan(N, "four_point", tension=jnp.asarray(0.0)).matrix().nnz == 3 * N  # w = 0: two_point
    assert curves.plan(N, "chaikin").tension is None


def test_chaikin_closed_mask():
    m = curves.plan(N, "chaikin", 1).matrix()
    exp = []
    for i in range(N):
        exp += [{i: 0.75, (i + 1) % N: 0.25}, {i: 0.25, (i + 1) % N: 0.75}]
    rows_equal(m, exp)


def test_bspline_closed_mask():
    m = curves.plan(N, "bspline", 1).matrix()
    exp = []
    for i in range(N):
        exp += [{(i - 1) % N: 1 / 8, i: 6 / 8, (i + 1) % N: 1 / 8}, {i: 0.5, (i + 1) % N: 0.5}]
    rows_equal(m, exp)


def test_smallest_closed_four_point_has_four_distinct_taps():
    m = curves.plan(4, "four_point", 1).matrix()
    assert row(m, 1) == {3: -1 / 16, 0: 9 / 16, 1: 9 / 16, 2: -1 / 16}
    assert row(m, 7) == {2: -1 / 16, 3: 9 / 16, 0: 9 / 16, 1: -1 / 16}


# ---------------------------------------------------------------- exact masks, open (end rules)


def test_two_point_open_mask():
    m = curves.plan(N, "two_point", 1, closed=False).matrix()
    exp = []
    for i in range(N - 1):
        exp += [{i: 1.0}, {i: 0.5, i + 1: 0.5}]
    rows_equal(m, exp + [{N - 1: 1.0}])


@pytest.mark.parametrize("w", [1 / 16, 0.1])
def test_four_point_open_mask_uses_the_quadratic_ghost(w):
    """End segments: the 4-point mask with p_-1 = 3 p0 - 3 p1 + p2 (and p_N mirrored)."""
    m = curves.plan(N, "four_point", 1, closed=False, tension=w).matrix()
    exp = []
    for i in range(N - 1):
        new = {}
        for j, c in zip((i - 1, i, i + 1, i + 2), (-w, 0.5 + w, 0.5 + w, -w)):
            if j < 0:
                for g, gc in zip((0, 1, 2), (3, -3, 1)):
                    add(new, g, c * gc)
            elif j >= N:
                for g, gc in zip((N - 1, N - 2, N - 3), (3, -3, 1)):
                    add(new, g, c * gc)
            else:
                add(new, j, c)
        exp += [{i: 1.0}, new]
    rows_equal(m, exp + [{N - 1: 1.0}])
    assert row(m, 1) == pytest.approx({0: 0.5 - 2 * w, 1: 0.5 + 4 * w, 2: -2 * w})


def test_four_point_open_end_rule_published_values():
    """w = 1/16: (3/8, 3/4, -1/8) (docs/formulas.md §9.1, cubic ghost), not the linear ghost's (7, 10, -1)/16."""
    m = curves.plan(5, "four_point", 1, closed=False).matrix()
    assert row(m, 1) == {0: 3 / 8, 1: 3 / 4, 2: -1 / 8}
    assert row(m, 7) == {4: 3 / 8, 3: 3 / 4, 2: -1 / 8}
    assert row(m, 3) == {0: -1 / 16, 1: 9 / 16, 2: 9 / 16, 3: -1 / 16}


def test_four_point_open_smallest_curve():
    m = curves.plan(3, "four_point", 1, closed=False).matrix()
    rows_equal(m, [{0: 1}, {0: 3 / 8, 1: 3 / 4, 2: -1 / 8}, {1: 1}, {0: -1 / 8, 1: 3 / 4, 2: 3 / 8}, {2: 1}])


def test_chaikin_open_mask_is_clamped_quadratic():
    """P0, (P0+P1)/2, (3P1+P2)/4, (P1+3P2)/4, ..., (P_N-2 + P_N-1)/2, P_N-1 (docs/formulas.md §9.2)."""
    m = curves.plan(N, "chaikin", 1, closed=False).matrix()
    exp = [{0: 1.0}, {0: 0.5, 1: 0.5}]
    for i in range(1, N - 2):
        exp += [{i: 0.75, i + 1: 0.25}, {i: 0.25, i + 1: 0.75}]
    exp += [{N - 2: 0.5, N - 1: 0.5}, {N - 1: 1.0}]
    rows_equal(m, exp)
    rows_equal(curves.plan(3, "chaikin", 1, closed=False).matrix(), [{0: 1}, {0: 0.5, 1: 0.5}, {1: 0.5, 2: 0.5}, {2: 1}])


def test_bspline_open_mask_fixes_the_endpoints():
    """OpenSubdiv crease ending at a corner (docs/formulas.md §9.3 (a))."""
    m = curves.plan(N, "bspline", 1, closed=False).matrix()
    exp = [{0: 1.0}, {0: 0.5, 1: 0.5}]
    for i in range(1, N - 1):
        exp += [{i - 1: 1 / 8, i: 6 / 8, i + 1: 1 / 8}, {i: 0.5, i + 1: 0.5}]
    rows_equal(m, exp + [{N - 1: 1.0}])
    rows_equal(curves.plan(2, "bspline", 1, closed=False).matrix(), [{0: 1}, {0: 0.5, 1: 0.5}, {1: 1}])


# ---------------------------------------------------------------- counts and invariants


@pytest.mark.parametrize("scheme,closed", BOTH)
def test_point_counts(scheme, closed):
    n = 6
    p = curves.plan(n, scheme, 3, closed=closed)
    if closed:
        want = [n * 2**k for k in range(4)]
    elif scheme == "chaikin":
        want = [(n - 2) * 2**k + 2 for k in range(4)]  # N -> 2N - 2
    else:
        want = [(n - 1) * 2**k + 1 for k in range(4)]  # N -> 2N - 1
    assert p.counts == tuple(want)
    assert (p.n_in, p.n_out) == (n, want[-1])
    assert p.matrix().shape == (want[-1], n)
    assert all(curves.count(scheme, a, closed) == b for a, b in zip(want, want[1:]))


@pytest.mark.parametrize("scheme,closed", BOTH)
def test_rows_sum_to_one_and_affine_invariance(scheme, closed):
    opts = {"tension": 0.09} if scheme == "four_point" else {}
    p = curves.plan(6, scheme, 3, closed=closed, **opts)
    m = p.matrix()
    np.testing.assert_allclose(np.asarray(m.sum(axis=1)).ravel(), 1.0, atol=1e-14)
    x = wiggly(6, closed=closed)
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((3, 3)), rng.standard_normal(3)
    np.testing.assert_allclose(np.asarray(p(x @ a.T + b)), np.asarray(p(x)) @ a.T + b, atol=1e-12)
    out = np.asarray(p(x))
    assert out.shape == (p.n_out, 3)
    np.testing.assert_allclose(out, m @ x, atol=1e-13)


@pytest.mark.parametrize("scheme", ["two_point", "four_point"])
@pytest.mark.parametrize("closed", [True, False])
def test_interpolating_schemes_keep_old_points(scheme, closed):
    k, n = 3, 6
    m = curves.plan(n, scheme, k, closed=closed).matrix()
    for i in range(n):
        assert row(m, 2**k * i) == {i: 1.0}


@pytest.mark.parametrize("scheme", SCHEMES)
def test_open_curves_interpolate_their_endpoints(scheme):
    """Every scheme keeps p_0 and p_N-1 at every level, so the limit interpolates them."""
    p = curves.plan(6, scheme, 3, closed=False)
    m = p.matrix()
    assert row(m, 0) == {0: 1.0}
    assert row(m, p.n_out - 1) == {5: 1.0}
    x = wiggly(6, closed=False)
    np.testing.assert_array_equal((m @ x)[[0, -1]], x[[0, -1]])


def test_closed_curves_are_shift_equivariant():
    """Relabelling the closed polygon by one point shifts the refined polygon by two."""
    x = wiggly(8)
    for scheme in SCHEMES:
        np.testing.assert_allclose(refine(np.roll(x, -1, 0), scheme, 2), np.roll(refine(x, scheme, 2), -4, 0), atol=1e-13)


def test_open_curves_are_reversal_symmetric():
    x = wiggly(7, closed=False)
    for scheme in SCHEMES:
        np.testing.assert_allclose(refine(x[::-1], scheme, 2, False), refine(x, scheme, 2, False)[::-1], atol=1e-13)


# ---------------------------------------------------------------- polynomial precision and limits


def test_four_point_reproduces_quadratics_up_to_the_ends():
    """w = 1/16 refines samples of a quadratic onto the quadratic, end segments included (the
    reason for the quadratic ghost); cubics are exact only away from the ends."""
    n, k = 7, 3
    t = np.arange(n, dtype=np.float64)
    quad = lambda s: np.stack([s, 0.3 * s**2 - s, 1 - 0.1 * s**2], axis=1)  # noqa: E731
    cubic = lambda s: np.stack([s, 0.05 * s**3], axis=1)  # noqa: E731
    fine = np.arange((n - 1) * 2**k + 1) / 2**k
    np.testing.assert_allclose(refine(quad(t), "four_point", k, False), quad(fine), atol=1e-12)
    out = refine(cubic(t), "four_point", 1, False)
    fine1 = np.arange(2 * n - 1) / 2
    np.testing.assert_allclose(out[3:-3], cubic(fine1)[3:-3], atol=1e-12)
    assert np.abs(out[1] - cubic(fine1)[1]).max() > 1e-3
    # The linear ghost would miss quadratics already at the first new point.
    linear_ghost = (7 * quad(t)[0] + 10 * quad(t)[1] - quad(t)[2]) / 16
    assert np.abs(linear_ghost - quad(np.array([0.5]))[0]).max() > 1e-3


def test_four_point_end_rule_keeps_the_interior_spectrum():
    """The local end matrix on (p0, p1, p2, p3) has eigenvalues 1, 1/2, 1/4, -1/16 (C1-compatible)."""
    m = curves.plan(8, "four_point", 1, closed=False).matrix().toarray()[:4, :4]
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(m).real)[::-1], [1, 0.5, 0.25, -1 / 16], atol=1e-12)


def test_four_point_refines_a_circle_polygon_convergently():
    """Regular 8-gon: each level moves the new points less than the last (ratio -> 1/4), and the
    refined points stay close to the circle."""
    t = 2 * np.pi * np.arange(8) / 8
    x = np.stack([np.cos(t), np.sin(t)], 1)
    p = curves.plan(8, "four_point", 6)
    details, prev = [], x
    for k in range(1, 7):
        q = refine(prev, "four_point", 1)
        np.testing.assert_array_equal(q[::2], prev)  # interpolating
        details.append(np.abs(q[1::2] - (prev + np.roll(prev, -1, 0)) / 2).max())
        prev = q
    np.testing.assert_allclose(prev, np.asarray(p(x)), atol=1e-13)  # the device agrees at level 6
    ratios = np.array(details[1:]) / np.array(details[:-1])
    assert np.all(ratios < 0.3) and np.all(ratios > 0.2), ratios
    assert np.abs(np.linalg.norm(prev, axis=1) - 1).max() < 1e-2


def periodic_quadratic(c, h=1.0):
    """Uniform periodic quadratic B-spline of the closed polygon ``c`` on knots of step ``h``
    (basis ``j`` centred at ``(j - 1/2) h``; the domain [0, h len(c)] is one period)."""
    return BSpline((np.arange(len(c) + 5) - 2.0) * h, np.concatenate([c, c[:2]]), 2)


def test_chaikin_closed_is_exact_quadratic_knot_insertion_and_converges():
    n = 6
    x = wiggly(n, d=2)
    s = np.linspace(0, n, 301)
    curve = periodic_quadratic(x)(s)
    for k in (1, 3):
        # Level k is the same spline on knots of step 2^-k.
        q = refine(x, "chaikin", k)
        np.testing.assert_allclose(periodic_quadratic(q, 2.0**-k)(s), curve, atol=1e-12)
    # Deep refinement converges to the spline: level-k points lie within O(4^-k) of it at their
    # Greville abscissae (j - 1/2) 2^-k.
    errs = []
    for k in (4, 8):
        q = refine(x, "chaikin", k)
        g = np.mod((np.arange(len(q)) - 0.5) * 2.0**-k, n)
        errs.append(np.linalg.norm(q - periodic_quadratic(x)(g), axis=1).max())
    assert errs[1] < 1e-4
    assert errs[1] < errs[0] / 100


def test_chaikin_open_is_the_clamped_quadratic_bspline():
    n = 6
    x = wiggly(n, d=2, closed=False)
    clamped = lambda c, h: BSpline(  # noqa: E731
        np.concatenate([[0, 0], np.arange(0, round((n - 2) / h) + 1) * h, [n - 2, n - 2]]), c, 2
    )
    s = np.linspace(0, n - 2, 301)
    curve = clamped(x, 1.0)(s)
    for k in (1, 3):
        q = refine(x, "chaikin", k, False)
        np.testing.assert_allclose(clamped(q, 2.0**-k)(s), curve, atol=1e-12)
    q8 = refine(x, "chaikin", 8, False)
    h = 2.0**-8
    knots = np.concatenate([[0, 0], np.arange(0, round((n - 2) / h) + 1) * h, [n - 2, n - 2]])
    greville = (knots[1:-2] + knots[2:-1]) / 2
    assert np.linalg.norm(q8 - clamped(x, 1.0)(greville), axis=1).max() < 1e-4


def test_bspline_closed_is_exact_cubic_knot_insertion():
    n = 6
    x = wiggly(n, d=2)
    spline = lambda c, h: BSpline((np.arange(len(c) + 7) - 2.0) * h, np.concatenate([c, c[:3]]), 3)  # noqa: E731
    s = np.linspace(1, n, 301)
    curve = spline(x, 1.0)(s)
    for k in (1, 3):
        q = refine(x, "bspline", k)
        np.testing.assert_allclose(spline(q, 2.0**-k)(s), curve, atol=1e-12)


def test_bspline_open_is_the_cubic_with_linear_ghosts():
    n = 6
    x = wiggly(n, d=2, closed=False)

    def spline(c, h):
        g = np.concatenate([[2 * c[0] - c[1]], c, [2 * c[-1] - c[-2]]])
        return BSpline((np.arange(len(g) + 4) - 3.0) * h, g, 3)

    s = np.linspace(0, n - 1, 301)
    curve = spline(x, 1.0)(s)
    for k in (1, 3):
        q = refine(x, "bspline", k, False)
        np.testing.assert_allclose(spline(q, 2.0**-k)(s), curve, atol=1e-12)


@pytest.mark.parametrize("closed", [True, False])
def test_bspline_deep_refinement_reaches_the_limit_points(closed):
    """Level 8 point 2^8 i is within O(4^-8) of the limit (p_i-1 + 4 p_i + p_i+1)/6 (open: the
    endpoints are their own limits)."""
    n, k = 6, 8
    x = wiggly(n, d=3, closed=closed)
    if closed:
        limit = (np.roll(x, 1, 0) + 4 * x + np.roll(x, -1, 0)) / 6
    else:
        limit = x.copy()
        limit[1:-1] = (x[:-2] + 4 * x[1:-1] + x[2:]) / 6
    errs = []
    for level in (4, k):
        q = refine(x, "bspline", level, closed)
        errs.append(np.abs(q[:: 2**level][:n] - limit).max())
    assert errs[1] < 1e-4
    assert errs[1] < errs[0] / 100  # 4^-4 = 1/256 asymptotically
    if not closed:
        q = refine(x, "bspline", k, False)
        np.testing.assert_array_equal(q[[0, -1]], x[[0, -1]])


# ---------------------------------------------------------------- evaluation, batching, dtype


@pytest.mark.parametrize("scheme,closed", [("four_point", True), ("chaikin", False), ("bspline", True)])
def test_factorised_matches_levels(scheme, closed):
    x = wiggly(6, closed=closed)
    a = curves.plan(6, scheme, 3, closed=closed)
    b = curves.plan(6, scheme, 3, closed=closed, evaluation="factorised")
    np.testing.assert_allclose(np.asarray(a(x)), np.asarray(b(x)), atol=1e-13)
    np.testing.assert_allclose((a.matrix() - b.matrix()).toarray(), 0, atol=1e-15)


def test_zero_levels_is_the_identity():
    x = wiggly(6)
    p = curves.plan(6, "bspline", 0)
    assert p.counts == (6,) and p.n_out == 6
    np.testing.assert_array_equal(np.asarray(p(x)), x)
    np.testing.assert_array_equal(p.matrix().toarray(), np.eye(6))


def test_batches_any_dimension_and_vmap():
    p = curves.plan(6, "four_point", 2)
    rng = np.random.default_rng(0)
    batch = rng.standard_normal((4, 2, 6, 3))
    out = np.asarray(p(batch))
    assert out.shape == (4, 2, p.n_out, 3)
    np.testing.assert_allclose(out[1, 1], np.asarray(p(batch[1, 1])), atol=1e-14)
    np.testing.assert_allclose(np.asarray(jax.vmap(p)(batch[:, 0])), out[:, 0], atol=1e-14)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(jax.vmap(p)))(batch)), out, atol=1e-14)
    m = p.matrix()
    for d in (1, 2, 5):
        x = rng.standard_normal((6, d))
        np.testing.assert_allclose(np.asarray(p(x)), m @ x, atol=1e-13)


def test_float32_points_stay_float32():
    x = wiggly(6)
    p = curves.plan(6, "chaikin", 2)
    out32 = p(x.astype(np.float32))
    assert out32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out32), p.matrix() @ x, atol=2e-6)
    assert p(x).dtype == jnp.float64
    lp = curves.plan(6, "four_point", 2, learnable_tension=True)  # the tension is cast too
    out32 = lp(x.astype(np.float32))
    assert out32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out32), lp.matrix() @ x, atol=2e-6)
    assert curves.plan(6, "bspline", 1)(np.arange(12).reshape(6, 2)).dtype == jnp.float64  # ints -> float


def test_weight_dtype():
    """Weights default to jnp.result_type(float) (float32 unless x64 is on, as surface plans);
    dtype=float32 gives float32 tables and tension, still applied in the points' dtype."""
    p = curves.plan(5, "four_point", 2, learnable_tension=True)
    assert p.level_maps[0].base.forward[0].weight.dtype == jnp.result_type(float)
    q = curves.plan(5, "four_point", 2, learnable_tension=True, dtype=jnp.float32)
    assert q.level_maps[0].terms[0].stencil.forward[0].weight.dtype == jnp.float32  # the tension term
    assert q.params["tension"].dtype == jnp.float32
    x = wiggly(5)
    np.testing.assert_allclose(np.asarray(q(x)), np.asarray(p(x)), atol=1e-6)


def test_same_sizes_reuse_the_compiled_program():
    run = jax.jit(lambda p, x: p(x))
    x = wiggly(6)
    a = run(curves.plan(6, "four_point", 2, tension=0.05), x)
    b = run(curves.plan(6, "four_point", 2, tension=0.1), x)
    assert run._cache_size() == 1
    assert np.abs(np.asarray(a) - np.asarray(b)).max() > 1e-3


# ---------------------------------------------------------------- gradients


@pytest.mark.parametrize("scheme,closed", [("two_point", True), ("four_point", False), ("chaikin", False), ("bspline", True)])
def test_gradients_are_the_transposed_map(scheme, closed):
    """Reverse and forward derivatives of every scheme are exactly M^T and M."""
    p = curves.plan(6, scheme, 3, closed=closed, **({"tension": 0.09} if scheme == "four_point" else {}))
    x = jnp.asarray(wiggly(6, closed=closed))
    rng = np.random.default_rng(1)
    target, dx = rng.standard_normal((p.n_out, 3)), rng.standard_normal((6, 3))
    m = p.matrix()
    g = jax.grad(lambda pts: jnp.sum(p(pts) * target))(x)
    np.testing.assert_allclose(np.asarray(g), m.T @ target, atol=1e-13)
    _, dout = jax.jvp(p, (x,), (jnp.asarray(dx),))
    np.testing.assert_allclose(np.asarray(dout), m @ dx, atol=1e-13)


def test_gradients_match_finite_differences():
    """Second-order reverse and forward derivatives in the points and the tension together
    (open four_point: the ghost end rows included)."""
    x = jnp.asarray(wiggly(5, closed=False))
    p = curves.plan(5, "four_point", 1, closed=False, learnable_tension=True)  # compiles dominate: one level
    target = np.random.default_rng(2).standard_normal((p.n_out, 3))

    @jax.jit
    def loss(pts, t):
        fine = p(pts, tension=t)
        return jnp.sum(jnp.sin(fine) * target) + jnp.sum(fine**4)

    check_grads(loss, (x, jnp.array([0.11])), order=2, modes=["rev", "fwd"], atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("closed", [True, False])
def test_learnable_tension(closed):
    x = wiggly(6, closed=closed)
    p = curves.plan(6, "four_point", 2, closed=closed, learnable_tension=True)
    assert p.params["tension"].shape == (1,)
    assert float(p.params["tension"][0]) == 1 / 16
    np.testing.assert_allclose(np.asarray(p(x)), refine(x, "four_point", 2, closed), atol=1e-14)
    w = jnp.array([0.11])
    fixed = curves.plan(6, "four_point", 2, closed=closed, tension=0.11)
    np.testing.assert_allclose(np.asarray(p(x, tension=w)), fixed.matrix() @ x, atol=1e-14)
    np.testing.assert_allclose(p.matrix(tension=np.array([0.11])).toarray(), fixed.matrix().toarray(), atol=1e-15)
    # Two levels: the output is quadratic in w, so a centred difference of step 0.01 is exact.
    target = np.random.default_rng(2).standard_normal((p.n_out, 3))
    g = jax.grad(lambda t: jnp.sum(p(x, tension=t) * target))(w)
    at = lambda v: np.sum(refine(x, "four_point", 2, closed, tension=v) * target)  # noqa: E731
    assert float(g[0]) == pytest.approx((at(0.12) - at(0.10)) / 0.02, rel=1e-10)


def test_tension_derivative_is_the_affine_part():
    """One level is A + w B: d/dw of the output is B x = (M(1) - M(0)) x, on the new points only."""
    x = wiggly(6, closed=False)
    p = curves.plan(6, "four_point", 1, closed=False, learnable_tension=True)
    _, dout = jax.jvp(lambda t: p(x, tension=t), (p.params["tension"],), (jnp.ones(1),))
    b = p.matrix(tension=np.ones(1)) - p.matrix(tension=np.zeros(1))
    np.testing.assert_allclose(np.asarray(dout), b @ x, atol=1e-14)
    assert np.all(np.asarray(dout)[::2] == 0)
    rows_equal(p.matrix(tension=np.zeros(1)), [row(curves.plan(6, "two_point", 1, closed=False).matrix(), i) for i in range(11)])
    # vmap over tensions
    ws = jnp.array([[0.0], [0.05], [0.1]])
    out = jax.vmap(lambda t: p(x, tension=t))(ws)
    np.testing.assert_allclose(np.asarray(out[2]), refine(x, "four_point", 1, False, tension=0.1), atol=1e-14)


# ---------------------------------------------------------------- one-shot and errors


def test_subdivide_one_shot():
    x = wiggly(6)
    out = curves.subdivide(x, "chaikin", 2)
    assert isinstance(out, np.ndarray)
    np.testing.assert_allclose(out, curves.plan(6, "chaikin", 2).matrix() @ x, atol=1e-13)
    out_j = curves.subdivide(jnp.asarray(x), levels=1, closed=False, tension=0.1)
    assert isinstance(out_j, jax.Array) and out_j.shape == (11, 3)
    g = jax.grad(lambda pts: jnp.sum(curves.subdivide(pts, "bspline", 1) ** 2))(jnp.asarray(x))
    assert g.shape == x.shape


def test_nonfinite_points_are_rejected():
    x = wiggly(6)
    x[3, 1] = np.nan
    with pytest.raises(NonFiniteError, match="vertex 3"):
        curves.subdivide(x)
    x[3, 1] = np.inf
    with pytest.raises(NonFiniteError):
        curves.subdivide(x, "bspline")


@pytest.mark.parametrize("scheme,closed", BOTH)
def test_too_few_points(scheme, closed):
    need = curves.MIN_POINTS[scheme][0 if closed else 1]
    assert curves.plan(need, scheme, 2, closed=closed).n_in == need
    with pytest.raises(VertexCountError, match=f"at least {need}"):
        curves.plan(need - 1, scheme, 1, closed=closed)
    with pytest.raises(EmptyMeshError):
        curves.plan(0, scheme, 1, closed=closed)


def test_minimum_point_table():
    assert curves.MIN_POINTS == {"two_point": (3, 2), "four_point": (4, 3), "chaikin": (3, 3), "bspline": (3, 2)}


def test_wrong_point_count_at_apply_time():
    p = curves.plan(6, "four_point", 1)
    with pytest.raises(VertexCountError, match=r"\[\.\.\., 6, D\]"):
        p(np.zeros((5, 3)))
    with pytest.raises(VertexCountError):
        p(np.zeros(6))
    with pytest.raises(VertexCountError):
        curves.subdivide(np.zeros(6))
    with pytest.raises(EmptyMeshError):
        curves.subdivide(np.zeros((0, 2)))


@pytest.mark.parametrize(
    "call",
    [
        lambda: curves.plan(6, "butterfly"),
        lambda: curves.plan(6, "four_point", -1),
        lambda: curves.plan(6, "four_point", 1.5),
        lambda: curves.plan(6, "four_point", 1, closed="yes"),
        lambda: curves.plan(6.0, "four_point"),
        lambda: curves.plan(6, "four_point", evaluation="fast"),
        lambda: curves.plan(6, "four_point", tension=float("nan")),
        lambda: curves.plan(6, "four_point", tension="1/16"),
        lambda: curves.plan(6, "four_point", tension=np.array([0.1, 0.2])),
        lambda: curves.plan(6, "four_point", tension=1j),
        lambda: curves.plan(6, "four_point", tension=True),
        lambda: curves.plan(6, "chaikin", tension=0.1),
        lambda: curves.plan(6, "bspline", learnable_tension=True),
        lambda: curves.plan(6, "four_point", learnable_tension="yes"),
        lambda: curves.plan(6, "four_point", 2, learnable_tension=True, evaluation="factorised"),
        lambda: curves.plan(6, "four_point")(np.zeros((6, 2)), tension=jnp.ones(1)),
        lambda: curves.plan(6, "four_point", learnable_tension=True)(np.zeros((6, 2)), tension=jnp.ones(2)),
        lambda: curves.plan(6, "four_point", learnable_tension=True)(np.zeros((6, 2)), beta=jnp.ones(1)),
        lambda: curves.subdivide(np.zeros((6, 2)), "four_point", 1, smoothness=3),
    ],
)
def test_bad_options(call):
    with pytest.raises(OptionError):
        call()


def test_every_error_is_a_subdiv_error():
    for err in (OptionError, VertexCountError, NonFiniteError, EmptyMeshError):
        assert issubclass(err, SubdivError) and issubclass(err, ValueError)
    with pytest.raises(OptionError, match="learnable_tension=True"):
        curves.plan(6, "four_point")(np.zeros((6, 2)), tension=jnp.ones(1))
    with pytest.raises(OptionError, match="choose from"):
        curves.plan(6, "loop")
