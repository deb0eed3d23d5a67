"""Ordinary JAX/equinox/optax idioms give the right numbers with plans inside models.

* Stencil weights are constants: no filter of inexact arrays selects them, so the standard
  ``eqx.filter_value_and_grad`` + optax loop trains the cage (and ``plan.params``), never the map.
* What a traced plan shows is what that plan holds: faces are leaves; host-only data refuses to be
  read while traced (plans of the same sizes share one compiled program).
* Low-precision cages are accumulated in float32; a narrower plan than the cage warns.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import trimesh

import subdiv_jax as sj
from subdiv_jax.errors import OptionError, PrecisionWarning


class Model(eqx.Module):
    plan: sj.Plan
    cage: jax.Array

    def __call__(self):
        return self.plan(self.cage)


def _sphere(subdivisions=1):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize("scheme", ["loop", "catmull_clark", "butterfly", "doo_sabin"])
def test_filtered_adam_trains_the_cage_not_the_stencils(scheme):
    verts, faces = _sphere()
    p = sj.plan(faces, scheme, levels=2)
    target = np.asarray(p(verts)) * 1.1
    model = Model(p, jnp.asarray(verts, jnp.float32))
    # Only the cage is an inexact array of the model: the stencils are not trainable.
    trainable = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))
    assert len(trainable) == 1 and trainable[0].shape == verts.shape

    loss = lambda m: jnp.sum((m() - target) ** 2)  # noqa: E731
    opt = optax.adamw(1e-2, weight_decay=0.1)  # decay would shrink any float leaf it saw
    state = opt.init(eqx.filter(model, eqx.is_inexact_array))

    @eqx.filter_jit
    def step(m, state):
        value, grads = eqx.filter_value_and_grad(loss)(m)
        updates, state = opt.update(grads, state, eqx.filter(m, eqx.is_inexact_array))
        return eqx.apply_updates(m, updates), state, value, grads

    leaves0 = [np.asarray(x) for x in jax.tree_util.tree_leaves(p)]
    for _ in range(5):
        model, state, _, grads = step(model, state)
    # The plan is bit-identical after training ...
    for a, b in zip(leaves0, jax.tree_util.tree_leaves(model.plan)):
        np.testing.assert_array_equal(a, np.asarray(b))
    # ... and the gradient is the transposed map, 2 S^T (S x - t), checked with scipy.
    S = p.matrix()
    x = np.asarray(model.cage, np.float64)
    _, grads = step(model, state)[2:]
    expected = 2 * S.T @ (S @ x - target)
    np.testing.assert_allclose(np.asarray(grads.cage), expected, rtol=2e-4, atol=2e-4 * np.abs(expected).max())
    assert np.allclose(np.asarray(S.sum(axis=1)).ravel(), 1.0)


def test_learnable_parameters_are_the_only_trained_plan_leaves():
    verts, faces = _sphere()
    p = sj.plan(faces, "loop", levels=2, learnable_beta=True)
    trainable = jax.tree_util.tree_leaves(eqx.filter(p, eqx.is_inexact_array))
    assert len(trainable) == 1 and trainable[0] is p.params["beta"]
    grad = eqx.filter_grad(lambda q: jnp.sum(q(verts) ** 2))(p)
    assert np.abs(np.asarray(grad.params["beta"])).max() > 0


def test_stencil_weights_read_back_exactly():
    verts, faces = _sphere()
    for dtype, bits in ((np.float32, jnp.uint32), (np.float64, jnp.uint64)):
        p = sj.plan(faces, "loop", levels=1, dtype=dtype)
        table = p.level_maps[0].base.forward[0]
        assert table.weight_bits.dtype == bits and table.weight.dtype == dtype
        exact = p.matrix().toarray().astype(dtype)
        np.testing.assert_array_equal(p.level_maps[0].base.to_scipy().toarray(), exact)


def _area(vertices, faces):
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return 0.5 * jnp.sum(jnp.linalg.norm(jnp.cross(b - a, c - a), axis=-1))


def test_traced_plan_shows_its_own_faces():
    verts, faces = _sphere()
    # Same sizes, other mesh: the faces relabelled by a permutation of the vertices.
    perm = np.random.default_rng(0).permutation(len(verts))
    inverse = np.argsort(perm)
    p1 = sj.plan(faces, "loop", levels=1)
    p2 = sj.plan(inverse[faces], "loop", levels=1)
    v2 = verts[perm]

    @jax.jit
    def area(p, cage):
        return _area(p(cage), p.faces)

    a1 = float(area(p1, verts))
    a2 = float(area(p2, v2))
    np.testing.assert_allclose(a1, a2, rtol=1e-5)
    np.testing.assert_allclose(a2, float(_area(np.asarray(p2(v2)), p2.faces)), rtol=1e-6)
    # one compiled program for both meshes
    assert area._cache_size() == 1
    assert isinstance(p1.faces, np.ndarray) and p1.faces.dtype == np.int32


def test_traced_plan_refuses_host_data():
    verts, faces = _sphere()
    p = sj.plan(faces, "loop", levels=1)
    with pytest.raises(OptionError, match="plan.report"):
        jax.jit(lambda q: q.report and 0)(p)
    with pytest.raises(OptionError, match="plan.matrix"):
        jax.jit(lambda q: q.matrix() and 0)(p)
    assert p.report is not None and p.matrix().shape == (p.n_out, p.n_in)


def test_low_precision_cages_accumulate_in_float32():
    verts, faces = _sphere(2)
    p = sj.plan(faces, "loop", levels=3)
    for low in (jnp.bfloat16, jnp.float16):
        c = jnp.asarray(verts, low)
        out = p(c)
        assert out.dtype == low
        np.testing.assert_array_equal(np.asarray(out), np.asarray(p(c.astype(jnp.float32)).astype(low)))


def test_integer_plan_dtype_is_refused():
    _, faces = _sphere()
    with pytest.raises(OptionError, match="float32 or float64"):
        sj.plan(faces, "loop", levels=1, dtype=np.int32)


def test_wider_cage_than_plan_warns():
    verts, faces = _sphere()
    with jax.enable_x64(True):
        p = sj.plan(faces, "loop", levels=1, dtype=np.float32)
        with pytest.warns(PrecisionWarning, match="float32 weights") as warned:
            p(jnp.asarray(verts, jnp.float64))
        assert [w.filename for w in warned] == [__file__]  # the caller's line, not the library's
        q = sj.plan(faces, "loop", levels=1)
        assert q.level_maps[0].base.forward[0].weight.dtype == jnp.float64


@pytest.mark.parametrize("scheme", ["loop", "catmull_clark", "sqrt3", "biquartic"])
def test_plans_pickle_for_worker_processes(scheme):
    import pickle

    verts, faces = _sphere()
    p = sj.plan(faces, scheme, levels=2)
    data = pickle.dumps(p)
    q = pickle.loads(data)
    np.testing.assert_array_equal(np.asarray(q(verts)), np.asarray(p(verts)))
    device = sum(x.nbytes for x in jax.tree_util.tree_leaves(p))
    assert len(data) < 1.1 * device + 64_000  # the device arrays and a description, no host copies
    np.testing.assert_array_equal(q.faces, p.faces)
    assert (q.matrix() != p.matrix()).nnz == 0
    # a plan without limit=True still builds its tangent masks after the round trip
    if scheme in ("loop", "catmull_clark"):
        np.testing.assert_array_equal(np.asarray(q.with_tangent_masks().normals(verts)),
                                      np.asarray(p.with_tangent_masks().normals(verts)))


def test_evaluator_tables_are_constants_too():
    verts, faces = _sphere()
    ev = sj.evaluator(faces, "loop")
    table = ev.patch_table
    assert not jax.tree_util.tree_leaves(eqx.filter(table, eqx.is_inexact_array))
    st = ev.stencil(np.zeros(4, int), np.full((4, 2), 0.25))
    # the only float leaf of a query stencil is the queries' own parameter map, not a weight
    assert [x.shape for x in jax.tree_util.tree_leaves(eqx.filter(st, eqx.is_inexact_array))] == [st.affine.shape]
    pos = table.evaluate(jnp.asarray(verts), jnp.zeros(4, jnp.int32), jnp.full((4, 2), 0.25), order=0)
    np.testing.assert_allclose(np.asarray(pos), np.asarray(ev(verts, np.zeros(4, int), np.full((4, 2), 0.25))), atol=1e-12)
