"""The shared crease machinery: child sharpness (uniform and Chaikin) and the Chaikin edge rule."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid, quad_grid

import subdiv_jax as sj
from subdiv_jax import creases
from subdiv_jax.schemes.catmull_clark import child_faces


def child_sharpness_of(f, tags, values, method):
    topo = sj.build_topology(sj.as_faces(f))
    sharp, _ = creases.initial_sharpness(
        topo, boundary="edge_only", creases=tags, crease_sharpness=values, crease_method=method
    )
    child = sj.build_topology(child_faces(topo))
    out = creases.child_edge_sharpness(topo, sharp, child)
    e_of = {tuple(e): i for i, e in enumerate(topo.edges.tolist())}
    c_of = {tuple(e): i for i, e in enumerate(child.edges.tolist())}

    def half(a, b):  # the half of edge (a, b) at a
        mid = topo.n_vertices + e_of[tuple(sorted((a, b)))]
        return out[c_of[(a, mid)]]

    return half


def test_uniform_children_decrement():
    _, f = quad_grid()
    half = child_sharpness_of(f, [[11, 12], [12, 13]], [1.5, 2.5], "uniform")
    assert half(11, 12) == half(12, 11) == pytest.approx(0.5)
    assert half(12, 13) == half(13, 12) == pytest.approx(1.5)


def test_chaikin_children_average_along_the_crease():
    _, f = quad_grid()
    half = child_sharpness_of(f, [[11, 12], [12, 13]], [1.5, 2.5], "chaikin")
    assert half(12, 11) == pytest.approx(0.75 * 1.5 + 0.25 * 2.5 - 1)  # at the shared vertex
    assert half(12, 13) == pytest.approx(0.75 * 2.5 + 0.25 * 1.5 - 1)
    assert half(11, 12) == pytest.approx(0.5)  # alone at its end: plain decrement
    assert half(13, 12) == pytest.approx(1.5)


def test_chaikin_ignores_infinite_edges_in_the_average():
    _, f = quad_grid()
    half = child_sharpness_of(f, [[11, 12], [12, 13]], [1.5, 10.0], "chaikin")
    assert half(12, 11) == pytest.approx(0.5)
    assert np.isinf(half(12, 13))


def test_chaikin_edge_stays_a_crease_when_both_halves_stay_sharp():
    v, f = quad_grid()
    tags = [[11, 12], [12, 13], [13, 14], [10, 11]]
    s = [5.0, 0.9, 5.0, 5.0]  # the middle edge is weaker than 1 but flanked by strong ones
    topo = sj.build_topology(sj.as_faces(f))
    e = int(np.nonzero((topo.edges == [12, 13]).all(axis=1))[0][0])
    m_chaikin = sj.plan(f, "catmull_clark", 1, creases=tags, crease_sharpness=s, crease_method="chaikin").matrix()
    m_uniform = sj.plan(f, "catmull_clark", 1, creases=tags, crease_sharpness=s).matrix()
    r = m_chaikin.getrow(25 + e)
    assert dict(zip(r.indices.tolist(), r.data.tolist())) == {12: 0.5, 13: 0.5}
    r = m_uniform.getrow(25 + e)
    assert r.nnz > 2  # uniform: a 0.9 blend of crease and smooth


def test_chaikin_equals_uniform_without_semi_sharp_neighbours():
    v, f = grid(5, bumpy=True)
    tags = [[11, 12], [12, 13]]
    a = sj.plan(f, "loop", 3, creases=tags, crease_sharpness=[2.0, 10.0], crease_method="chaikin")
    b = sj.plan(f, "loop", 3, creases=tags, crease_sharpness=[2.0, 10.0])
    np.testing.assert_allclose(np.asarray(a(v)), np.asarray(b(v)), atol=1e-14)


def test_bad_crease_method():
    _, f = grid(3)
    with pytest.raises(sj.errors.OptionError, match="crease_method"):
        sj.plan(f, "loop", 1, crease_method="smooth")


@pytest.mark.parametrize("scheme", ["loop", "catmull_clark"])
def test_learnable_sharpness_is_exact_and_differentiable(scheme):
    """Crease sharpness as a parameter: the plan at other values (in the same unit intervals)
    equals a plan built at those values, and the gradient matches finite differences of plans."""
    import jax
    import jax.numpy as jnp
    from jax.test_util import check_grads

    v, f = grid(5, bumpy=True) if scheme == "loop" else quad_grid(5)
    v = v + 0.05 * np.random.default_rng(0).standard_normal(v.shape)
    tags = [[10, 11], [11, 12], [12, 13], [13, 14], [7, 12]]
    s0 = np.array([0.5, 1.7, 1.3, 10.0, 0.2])
    p = sj.plan(f, scheme, 3, creases=tags, crease_sharpness=s0, learnable_sharpness=True)
    np.testing.assert_allclose(p.params["crease_sharpness"], np.minimum(s0, 10.0))
    np.testing.assert_allclose(np.asarray(p(v)), np.asarray(sj.plan(f, scheme, 3, creases=tags, crease_sharpness=s0)(v)), atol=1e-14)
    s1 = np.array([0.6, 1.9, 1.1, 10.0, 0.9])
    np.testing.assert_allclose(
        np.asarray(p(v, crease_sharpness=jnp.asarray(s1))),
        np.asarray(sj.plan(f, scheme, 3, creases=tags, crease_sharpness=s1)(v)),
        atol=1e-14,
    )
    np.testing.assert_allclose(p.matrix(crease_sharpness=s1).toarray(), sj.plan(f, scheme, 3, creases=tags, crease_sharpness=s1).matrix().toarray(), atol=1e-14)

    def loss(s):
        return jnp.sum(jnp.sin(p(jnp.asarray(v), crease_sharpness=s)))

    check_grads(loss, (jnp.asarray(s0),), order=1, modes=["rev", "fwd"])
    g = np.asarray(jax.grad(loss)(jnp.asarray(s0)))
    eps = 1e-6
    for i in range(len(s0)):
        e = np.zeros(len(s0))
        e[i] = eps
        up = np.sum(np.sin(np.asarray(sj.plan(f, scheme, 3, creases=tags, crease_sharpness=s0 + e)(v))))
        down = np.sum(np.sin(np.asarray(sj.plan(f, scheme, 3, creases=tags, crease_sharpness=s0 - e)(v))))
        assert g[i] == pytest.approx((up - down) / (2 * eps), rel=1e-5, abs=1e-9)
    assert g[3] == 0 and np.all(g[[0, 1, 2, 4]] != 0)  # infinite tags never fade


def test_learnable_sharpness_options():
    _, f = grid(4)
    with pytest.raises(sj.errors.OptionError, match="creases="):
        sj.plan(f, "loop", 1, learnable_sharpness=True)
    with pytest.raises(sj.errors.OptionError, match="uniform"):
        sj.plan(f, "loop", 1, creases=[[5, 6]], learnable_sharpness=True, crease_method="chaikin")
    with pytest.raises(sj.errors.OptionError, match="scheme"):
        sj.plan(f, "sqrt3", 1, creases=[[5, 6]], learnable_sharpness=True)


def test_learnable_sharpness_refuses_values_where_the_plan_is_inexact():
    """Outside a tag's interval of exactness the plan would silently differ from a plan built
    at that value: a SharpnessError for concrete values, a run-time error under jit."""
    import jax
    import jax.numpy as jnp

    v, f = grid(5, bumpy=True)
    tags = [[10, 11], [11, 12], [12, 13]]
    p = sj.plan(f, "loop", 3, creases=tags, crease_sharpness=[1.5, 2.0, 10.0], learnable_sharpness=True)
    np.testing.assert_array_equal(np.asarray(p.param_bounds["crease_sharpness"])[:, 0], [1, 2, 3])
    ok = np.array([2.0, 2.0, 3.0])  # the unit interval's upper end, the integer tag, never fading
    np.testing.assert_allclose(
        np.asarray(p(v, crease_sharpness=ok)),
        np.asarray(sj.plan(f, "loop", 3, creases=tags, crease_sharpness=ok)(v)), atol=1e-13)
    for bad in ([2.5, 2.0, 10.0], [1.0, 2.0, 10.0], [1.5, 2.3, 10.0], [1.5, 2.0, 2.9], [np.nan, 2.0, 10.0]):
        with pytest.raises(sj.errors.SharpnessError, match="rebuild the plan"):
            p(v, crease_sharpness=np.array(bad))
    f_jit = jax.jit(lambda q, s: q(v, crease_sharpness=s))
    f_jit(p, jnp.asarray(ok)).block_until_ready()
    with pytest.raises(Exception, match="rebuild the plan"):
        f_jit(p, jnp.asarray([2.5, 2.0, 10.0])).block_until_ready()
