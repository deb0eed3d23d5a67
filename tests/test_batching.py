"""Datasets of many meshes: bucketed plans share one compiled program, stacks of plans of other
topologies map zero-padded cages exactly as their plans do, with padded rows exactly zero."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

import subdiv_jax as sj
from subdiv_jax.batching import bucket_size
from subdiv_jax.errors import OptionError

MESHES = [
    trimesh.creation.icosphere(subdivisions=2),
    trimesh.creation.uv_sphere(count=[14, 14]),
    trimesh.creation.capsule(count=[12, 12]),
]


def _padded(v, n):
    out = np.zeros((n, 3))
    out[: len(v)] = v
    return out


def test_bucket_sizes():
    assert [bucket_size(n) for n in (1, 64, 65, 100, 129, 161, 1000, 1025)] == [64, 64, 80, 112, 160, 192, 1024, 1280]
    assert all(bucket_size(n) >= n and bucket_size(n) <= 1.25 * n + 64 for n in range(1, 5000, 37))


@pytest.mark.parametrize("scheme", ["loop", "catmull_clark", "butterfly"])
def test_bucketed_plan_equals_the_plan_with_zero_padding(scheme):
    m = MESHES[1]
    p = sj.plan(np.asarray(m.faces), scheme, 2)
    b = sj.plan(np.asarray(m.faces), scheme, 2, bucket=True)
    assert (b.n_in, b.n_out) == (bucket_size(p.n_in), bucket_size(p.n_out))
    assert (b.n_vertices_in, b.n_vertices_out) == (p.n_in, p.n_out)
    out = np.asarray(b(_padded(m.vertices, b.n_in)))
    np.testing.assert_allclose(out[: p.n_out], np.asarray(p(m.vertices)), atol=1e-14)  # other sum order
    assert not out[p.n_out:].any()  # rows past the mesh's own are exactly zero
    np.testing.assert_array_equal(b.faces, p.faces)  # the mesh's own faces outside jit
    assert (b.matrix()[: p.n_out, : p.n_in] != p.matrix()).nnz == 0
    with pytest.raises(sj.errors.VertexCountError, match=rf"its mesh's {p.n_in} vertices zero-padded to {b.n_in}"):
        b(m.vertices)  # the unpadded cage: the message says both counts


def test_similar_meshes_share_one_compiled_step():
    """Two meshes of different topology (a relabelled, edge-flipped sphere) in one bucket."""
    m = trimesh.creation.icosphere(subdivisions=3)
    f = np.asarray(m.faces).copy()
    a, b = trimesh.Trimesh(m.vertices, f, process=False).face_adjacency[0]
    shared = set(f[a]) & set(f[b])
    k = next(k for k in range(3) if {f[a][k], f[a][(k + 1) % 3]} == shared)
    x, y, p = np.roll(f[a], -k)  # a = (x, y, p), b = (y, x, q)
    q = next(v for v in f[b] if v not in shared)
    f2 = f.copy()
    f2[a], f2[b] = (x, q, p), (y, p, q)  # the edge flipped: same counts, other topology
    p1 = sj.plan(f, "loop", 2, bucket=True)
    p2 = sj.plan(f2, "loop", 2, bucket=True)
    assert jax.tree_util.tree_structure(p1) == jax.tree_util.tree_structure(p2)
    assert [x.shape for x in jax.tree_util.tree_leaves(p1)] == [x.shape for x in jax.tree_util.tree_leaves(p2)]

    @jax.jit
    def loss(p, c):
        return jnp.sum(p(c) ** 2)

    c = jnp.asarray(_padded(m.vertices, p1.n_in))
    for p, faces in ((p1, f), (p2, f2)):
        np.testing.assert_allclose(float(loss(p, c)), float(np.sum(np.asarray(sj.plan(faces, "loop", 2)(m.vertices)) ** 2)), rtol=1e-12)
    assert loss._cache_size() == 1


@pytest.mark.parametrize("options", [{}, {"learnable_beta": True}, {"limit": True}])
def test_stacked_plans_equal_their_plans(options):
    faces = [np.asarray(m.faces) for m in MESHES]
    plans = [sj.plan(f, "loop", 2, **options) for f in faces]
    stack = sj.stack_plans(plans)
    assert stack.counts.shape[0] == len(plans)
    np.testing.assert_array_equal(stack.n_vertices_in, [p.n_in for p in plans])
    cages = np.stack([_padded(m.vertices, stack.n_in) for m in MESHES])
    out = np.asarray(stack(cages))
    grads = np.asarray(jax.grad(lambda c: jnp.sum(jnp.sin(stack(c))))(jnp.asarray(cages)))
    for i, (p, m) in enumerate(zip(plans, MESHES)):
        ref = np.asarray(p(m.vertices))
        np.testing.assert_allclose(out[i, : p.n_out], ref, atol=1e-13)
        assert not out[i, p.n_out:].any()
        g = np.asarray(jax.grad(lambda c: jnp.sum(jnp.sin(p(c))))(jnp.asarray(m.vertices)))
        np.testing.assert_allclose(grads[i, : p.n_in], g, atol=1e-12)
        assert not grads[i, p.n_in:].any()
    # vmap over the stack works as well
    vm = np.asarray(jax.vmap(lambda q, c: q(c))(stack, jnp.asarray(cages)))
    np.testing.assert_allclose(vm, out, atol=1e-13)


def test_per_vertex_beta_of_a_stack_is_one_beta_per_vertex_and_sample():
    """A stack of ``learnable_beta="per_vertex"`` plans holds ``beta [B, Vb]``: sample ``b``
    refines with its own row, as its own plan does with it (kaolin's per-sample ``alpha``)."""
    meshes = MESHES[:2]
    plans = [sj.plan(np.asarray(m.faces), "loop", 2, learnable_beta="per_vertex") for m in meshes]
    stack = sj.stack_plans(plans)
    assert stack.beta.shape == (len(plans), stack.n_in)
    rng = np.random.default_rng(3)
    betas = np.asarray(stack.beta) * (1 + 0.2 * rng.random(stack.beta.shape))
    cages = jnp.asarray(np.stack([_padded(m.vertices, stack.n_in) for m in meshes]))
    out = np.asarray(stack(cages, beta=jnp.asarray(betas)))
    g = np.asarray(jax.grad(lambda b: jnp.sum(jnp.sin(stack(cages, beta=b))))(jnp.asarray(betas)))
    for i, (p, m) in enumerate(zip(plans, meshes)):
        own = jnp.asarray(betas[i, : p.n_in])
        np.testing.assert_allclose(out[i, : p.n_out], np.asarray(p(m.vertices, beta=own)), atol=1e-13)
        assert not out[i, p.n_out:].any()
        ref = np.asarray(jax.grad(lambda b: jnp.sum(jnp.sin(p(jnp.asarray(m.vertices), beta=b))))(own))
        np.testing.assert_allclose(g[i, : p.n_in], ref, atol=1e-12)
        assert not g[i, p.n_in:].any()


def test_stacking_refuses_unlike_plans():
    f = np.asarray(MESHES[0].faces)
    with pytest.raises(OptionError, match="differs from plan 0"):
        sj.stack_plans([sj.plan(f, "loop", 2), sj.plan(f, "loop", 1)])
    with pytest.raises(OptionError, match="differs from plan 0"):
        sj.stack_plans([sj.plan(f, "loop", 2), sj.plan(f, "loop", 2, beta="warren")])
    with pytest.raises(OptionError, match="at least one"):
        sj.stack_plans([])
    with pytest.raises(OptionError, match="stack of plans"):
        sj.stack_plans([sj.plan(f, "loop", 1)]).matrix()


def test_bucketed_plan_tangents_and_file(tmp_path):
    m = MESHES[2]
    b = sj.plan(np.asarray(m.faces), "loop", 1, bucket=True)
    p = sj.plan(np.asarray(m.faces), "loop", 1)
    n = np.asarray(b.with_tangent_masks().normals(_padded(m.vertices, b.n_in)))
    np.testing.assert_allclose(n[: p.n_out], np.asarray(p.with_tangent_masks().normals(m.vertices)), atol=1e-12)
    t = sj.plan(np.asarray(m.faces), "loop", 1, bucket=True, tangents=True)
    np.testing.assert_array_equal(np.asarray(t.normals(_padded(m.vertices, b.n_in))), n)
    sj.save_plan(tmp_path / "b.npz", b)
    q = sj.load_plan(tmp_path / "b.npz")
    np.testing.assert_array_equal(np.asarray(q(_padded(m.vertices, b.n_in))), np.asarray(b(_padded(m.vertices, b.n_in))))
    np.testing.assert_array_equal(q.faces, p.faces)
    # a loaded bucketed plan builds its masks from its own faces (the mesh's counts, not the padded ones)
    np.testing.assert_array_equal(np.asarray(q.with_tangent_masks().normals(_padded(m.vertices, b.n_in))), n)


def test_stacked_plans_give_each_plans_tangents(tmp_path):
    """A stack of plans with tangent masks (one of them loaded from a file) gives every plan's
    tangents; plans with and without limit positions do not stack; a stack builds no masks."""
    plans = [sj.plan(np.asarray(mm.faces), "loop", 1, tangents=True) for mm in MESHES[:2]]
    sj.save_plan(tmp_path / "t.npz", plans[1])
    stack = sj.stack_plans([plans[0], sj.load_plan(tmp_path / "t.npz")])
    cages = np.stack([_padded(mm.vertices, stack.n_in) for mm in MESHES[:2]])
    normals = np.asarray(stack.normals(cages))
    np.testing.assert_array_equal(normals, np.asarray(jax.vmap(lambda q, c: q.normals(c))(stack, cages)))
    for i, (p, mm) in enumerate(zip(plans, MESHES)):
        np.testing.assert_allclose(normals[i, : p.n_out], np.asarray(p.normals(mm.vertices)), atol=1e-12)
        np.testing.assert_array_equal(normals[i, p.n_out:], 0)
    limit = sj.plan(np.asarray(MESHES[1].faces), "loop", 1, limit=True)
    with pytest.raises(OptionError, match="differs from plan 0"):
        sj.stack_plans([plans[0], limit])
    plain = sj.stack_plans([sj.plan(np.asarray(mm.faces), "loop", 1) for mm in MESHES[:2]])
    with pytest.raises(OptionError, match="stack of plans"):
        plain.with_tangent_masks()


def test_stacked_learnable_sharpness_keeps_its_check():
    from conftest import grid

    v, f = grid(5, bumpy=True)
    v2, f2 = grid(6, bumpy=True)
    plans = [sj.plan(ff, "loop", 2, creases=[[10, 11]], crease_sharpness=[1.5], learnable_sharpness=True) for ff in (f, f2)]
    stack = sj.stack_plans(plans)
    cages = np.stack([_padded(v, stack.n_in), _padded(v2, stack.n_in)])
    out = np.asarray(stack(cages, crease_sharpness=jnp.asarray([[1.7], [1.2]])))
    for i, (p, vv) in enumerate(zip(plans, (v, v2))):
        np.testing.assert_allclose(out[i, : p.n_out], np.asarray(p(vv, crease_sharpness=jnp.asarray([[1.7], [1.2]][i]))), atol=1e-13)
    with pytest.raises(sj.errors.SharpnessError):
        stack(cages, crease_sharpness=jnp.asarray([[1.7], [2.5]]))
