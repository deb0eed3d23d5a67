"""Loop's exact masks, crease machinery, invariants, gradients and batching (a specification)."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import OPEN, ZOO, grid, perturbed, row, valence_3_and_8
from jax.test_util import check_grads

import subdiv_jax as sj
from subdiv_jax.schemes.loop import beta_table


def loop_beta(n):
    return (5 / 8 - (3 / 8 + np.cos(2 * np.pi / n) / 4) ** 2) / n


def edge_index(faces, a, b):
    topo = sj.build_topology(sj.as_faces(faces))
    e = np.nonzero((topo.edges[:, 0] == min(a, b)) & (topo.edges[:, 1] == max(a, b)))[0]
    return topo, int(e[0])


# ---------------------------------------------------------------- exact masks


@pytest.mark.parametrize("beta", ["loop", "warren"])
def test_interior_masks(beta):
    v, f = valence_3_and_8()
    topo = sj.build_topology(sj.as_faces(f))
    m = sj.plan(f, "loop", 1, beta=beta).matrix()
    for vert in range(len(v)):
        n = int(topo.valence[vert])
        b = loop_beta(n) if beta == "loop" else (3 / (8 * n) if n > 3 else 3 / 16)
        r = row(m, vert)
        assert r.pop(vert) == pytest.approx(1 - n * b, abs=1e-15)
        assert sorted(r) == sorted(topo.vertex_edges[2][topo.vertex_edges[0][vert] : topo.vertex_edges[0][vert + 1]].tolist())
        assert all(w == pytest.approx(b, abs=1e-15) for w in r.values())
    for e, (a, c) in enumerate(topo.edges):
        r = row(m, len(v) + e)
        assert r.pop(int(a)) == r.pop(int(c)) == 3 / 8
        assert sorted(r.values()) == [1 / 8, 1 / 8]


def test_published_beta_values():
    t = beta_table("loop", 8)
    assert t[6] == pytest.approx(1 / 16) and t[3] == pytest.approx(3 / 16)
    assert t[4] == pytest.approx((5 / 8 - (3 / 8) ** 2) / 4)
    w = beta_table("warren", 8)
    assert w[3] == 3 / 16 and w[4] == 3 / 32 and w[8] == 3 / 64


def test_boundary_masks_edge_only_and_corner():
    v, f = grid(4)
    topo = sj.build_topology(sj.as_faces(f))
    for mode in ("edge_only", "edge_and_corner"):
        m = sj.plan(f, "loop", 1, boundary=mode).matrix()
        for vert in np.nonzero(topo.boundary_vertex)[0]:
            r = row(m, vert)
            corner = topo.vertex_n_faces[vert] == 1 and topo.valence[vert] == 2
            if mode == "edge_and_corner" and corner:
                assert r == {vert: 1.0}
            else:
                assert r.pop(vert) == 0.75 and sorted(r.values()) == [0.125, 0.125]
                # the two 1/8 go to the boundary neighbours
                assert all(topo.boundary_vertex[k] for k in r)
        for e in np.nonzero(topo.boundary_edge)[0]:
            assert sorted(row(m, 16 + e).values()) == [0.5, 0.5]


def test_crease_dart_and_corner_rules():
    v, f = grid(5)
    centre, left, right, up = 12, 11, 13, 17  # interior vertices of the 5 x 5 grid
    topo = sj.build_topology(sj.as_faces(f))
    assert topo.valence[centre] == 6
    crease = sj.plan(f, "loop", 1, creases=[[left, centre], [centre, right]]).matrix()
    r = row(crease, centre)
    assert r == {centre: 0.75, left: 0.125, right: 0.125}
    _, e = edge_index(f, left, centre)
    assert row(crease, 25 + e) == {left: 0.5, centre: 0.5}
    dart = sj.plan(f, "loop", 1, creases=[[left, centre]]).matrix()
    r = row(dart, centre)
    assert r.pop(centre) == pytest.approx(1 - 6 / 16) and set(r.values()) == {1 / 16}
    three = sj.plan(f, "loop", 1, creases=[[left, centre], [centre, right], [centre, up]]).matrix()
    assert row(three, centre) == {centre: 1.0}
    tagged = sj.plan(f, "loop", 1, corners=[centre]).matrix()
    assert row(tagged, centre) == {centre: 1.0}


def test_sharp_tags_pass_to_children():
    """An infinitely sharp crease stays a crease at every level: its vertices stay collinear."""
    v, f = grid(5, bumpy=True)
    chain = [[10, 11], [11, 12], [12, 13], [13, 14]]  # a row of the grid, boundary to boundary
    p = sj.plan(f, "loop", 3, creases=chain)
    out = np.asarray(p(v))
    # The crease curve is a cubic B-spline of the chain: its points are in the chain's plane y = 0.5
    # and their (x, z) follow the uniform B-spline subdivision of the chain's (x, z) alone.
    on_crease = np.abs(out[:, 1] - 0.5) < 1e-12
    assert on_crease.sum() == 4 * 8 + 1
    curve = v[10:15][:, [0, 2]]
    for _ in range(3):
        n = len(curve)
        even = curve.copy()
        even[1:-1] = (curve[:-2] + 6 * curve[1:-1] + curve[2:]) / 8
        odd = (curve[:-1] + curve[1:]) / 2
        curve = np.empty((2 * n - 1, 2))
        curve[0::2], curve[1::2] = even, odd
    got = out[on_crease][:, [0, 2]]
    got = got[np.argsort(got[:, 0])]
    np.testing.assert_allclose(got, curve[np.argsort(curve[:, 0])], atol=1e-12)


def test_semi_sharp_edge_blend():
    v, f = grid(5)
    left, centre = 11, 12
    topo, e = edge_index(f, left, centre)
    m = sj.plan(f, "loop", 1, creases=[[left, centre]], crease_sharpness=[0.5]).matrix()
    r = row(m, 25 + e)
    assert r.pop(left) == r.pop(centre) == pytest.approx(0.5 * 0.5 + 0.5 * 3 / 8)
    assert sorted(r.values()) == pytest.approx([1 / 16, 1 / 16])


def test_semi_sharp_vertex_transition_blend():
    """A crease vertex whose edges have s = 0.5: half crease mask, half smooth mask."""
    v, f = grid(5)
    left, centre, right = 11, 12, 13
    m = sj.plan(f, "loop", 1, creases=[[left, centre], [centre, right]], crease_sharpness=[0.5, 0.3]).matrix()
    w = (0.5 + 0.3) / 2
    smooth = sj.plan(f, "loop", 1).matrix()
    expected = {k: (1 - w) * x for k, x in row(smooth, centre).items()}
    for k, x in {centre: 0.75, left: 0.125, right: 0.125}.items():
        expected[k] = expected.get(k, 0.0) + w * x
    got = row(m, centre)
    assert set(got) == set(expected)
    for k in expected:
        assert got[k] == pytest.approx(expected[k], abs=1e-15)


def test_semi_sharp_corner_lasts_its_sharpness():
    v, f = perturbed("icosahedron")
    for s, fixed_levels in [(2.0, 2), (1.0, 1), (3.0, 3)]:
        for levels in (1, 2, 3):
            out = np.asarray(sj.plan(f, "loop", levels, corners=[0], corner_sharpness=[s])(v))
            assert np.allclose(out[0], v[0], atol=1e-14) == (levels <= fixed_levels), (s, levels)
    # s = 0.5: half corner, half smooth at the first level
    half = sj.plan(f, "loop", 1, corners=[0], corner_sharpness=[0.5]).matrix()
    smooth = sj.plan(f, "loop", 1).matrix()
    np.testing.assert_allclose(half.getrow(0).toarray(), 0.5 * smooth.getrow(0).toarray() + 0.5 * np.eye(len(v))[0], atol=1e-15)


def test_sharpness_ten_or_more_is_infinite():
    v, f = perturbed("icosahedron")
    a = np.asarray(sj.plan(f, "loop", 3, corners=[0], corner_sharpness=[10.0])(v))
    np.testing.assert_allclose(a[0], v[0], atol=1e-14)


# ---------------------------------------------------------------- invariants


@pytest.mark.parametrize("name", sorted(ZOO))
def test_counts_euler_and_affine_invariance(name):
    v, f = perturbed(name)
    topo = sj.build_topology(sj.as_faces(f))
    euler = len(v) - topo.n_edges + len(f)
    p = sj.plan(f, "loop", 3)
    assert p.faces.shape == (len(f) * 4**3, 3) and p.faces.dtype == np.int32
    fine_topo = sj.build_topology(sj.as_faces(p.faces))
    assert p.n_out - fine_topo.n_edges + len(p.faces) == euler
    m = p.matrix()
    np.testing.assert_allclose(np.asarray(m.sum(axis=1)).ravel(), 1.0, atol=1e-14)
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((3, 3)), rng.standard_normal(3)
    np.testing.assert_allclose(np.asarray(p(v @ a.T + b)), np.asarray(p(v)) @ a.T + b, atol=1e-12)
    assert np.array_equal(p.faces[: len(f) * 4 : 4] >= 0, np.ones((len(f), 3), bool))
    # The first len(v) points of a level are the old vertices: row i is a mask on vertex i and its
    # neighbours only (its 1-ring), with a positive weight on vertex i itself.
    m1 = sj.plan(f, "loop", 1).matrix().tocsr()
    ring = {i: {i} for i in range(len(v))}
    for u, w in topo.edges:
        ring[int(u)].add(int(w))
        ring[int(w)].add(int(u))
    for i in range(len(v)):
        r = row(m1, i)
        assert set(r) <= ring[i] and r.get(i, 0) > 0, (i, r)


@pytest.mark.parametrize("name", OPEN)
def test_planar_input_stays_planar(name):
    v, f = ZOO[name]()
    v = v.copy()
    v[:, 2] = 0.0
    rot = np.linalg.qr(np.random.default_rng(3).standard_normal((3, 3)))[0]
    out = np.asarray(sj.plan(f, "loop", 3)(v @ rot.T)) @ rot
    np.testing.assert_allclose(out[:, 2], 0.0, atol=1e-13)


def test_old_vertices_first_and_order_reproducible():
    v, f = perturbed("cube")
    p1 = sj.plan(f, "loop", 2)
    p2 = sj.plan(f[::-1], "loop", 2)  # faces in another order: same vertices in the same order
    np.testing.assert_allclose(np.asarray(p1(v)), np.asarray(p2(v)), atol=1e-14)
    topo = sj.build_topology(sj.as_faces(f))
    one = np.asarray(sj.plan(f, "loop", 1)(v))
    mids = (v[topo.edges[:, 0]] + v[topo.edges[:, 1]]) / 2
    # Edge points V + e lie near the midpoint of edge e (the 3/8, 1/8 mask).
    assert np.all(np.linalg.norm(one[len(v) :] - mids, axis=1) < 0.5 * np.linalg.norm(v[topo.edges[:, 0]] - v[topo.edges[:, 1]], axis=1))
    np.testing.assert_array_equal(sj.plan(f, "loop", 1).faces[:4], [
        [f[0, 0], 8 + topo.he_edge[0], 8 + topo.he_edge[2]],
        [f[0, 1], 8 + topo.he_edge[1], 8 + topo.he_edge[0]],
        [f[0, 2], 8 + topo.he_edge[2], 8 + topo.he_edge[1]],
        [8 + topo.he_edge[0], 8 + topo.he_edge[1], 8 + topo.he_edge[2]],
    ])


def test_unreferenced_vertices_map_to_themselves():
    v, f = perturbed("tetrahedron")
    extra = np.array([[5.0, 6.0, 7.0]])
    p = sj.plan(f, "loop", 2, n_vertices=5)
    out = np.asarray(p(np.concatenate([v, extra])))
    np.testing.assert_allclose(out[4], extra[0])
    np.testing.assert_allclose(out[:4], np.asarray(sj.plan(f, "loop", 2)(v))[:4])


def test_nonmanifold_vertex_is_made_sharp_and_reported():
    from conftest import bowtie

    v, f = bowtie()
    with pytest.warns(sj.errors.NonManifoldVertexWarning, match=r"\[0\]"):
        p = sj.plan(f, "loop", 2)
    assert p.report["nonmanifold_vertices"] == [0]
    np.testing.assert_allclose(np.asarray(p(v))[0], v[0])


# ---------------------------------------------------------------- evaluation, dtype, batching


def test_float32_cage_stays_float32():
    v, f = perturbed("icosahedron")
    p = sj.plan(f, "loop", 2)
    out32 = p(v.astype(np.float32))
    assert out32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out32), np.asarray(p(v)), atol=2e-6)
    assert p(v).dtype == jnp.float64


def test_default_dtype_is_float32_without_x64():
    code = (
        "import numpy as np, trimesh, subdiv_jax as sj\n"
        "m = trimesh.creation.icosahedron()\n"
        "p = sj.plan(m.faces, 'loop', 1)\n"
        "out = p(np.asarray(m.vertices))\n"
        "assert out.dtype.name == 'float32', out.dtype\n"
        "assert p.level_maps[0].base.forward[0].weight.dtype.name == 'float32'\n"
        "import jax\n"
        "with jax.enable_x64(True):  # a thread-local setting: the packing threads must honour it\n"
        "    q = sj.plan(m.faces, 'loop', 2)\n"
        "    assert q.level_maps[1].base.backward[0].weight.dtype.name == 'float64'\n"
        "    assert q(np.asarray(m.vertices)).dtype.name == 'float64'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_batches_channels_and_vmap():
    v, f = perturbed("cube")
    p = sj.plan(f, "loop", 2)
    rng = np.random.default_rng(0)
    cages = v + 0.1 * rng.standard_normal((4, 2) + v.shape)
    out = np.asarray(p(cages))
    assert out.shape == (4, 2, p.n_out, 3)
    np.testing.assert_allclose(out[1, 1], np.asarray(p(cages[1, 1])), atol=1e-14)
    np.testing.assert_allclose(np.asarray(jax.vmap(p)(cages[:, 0])), out[:, 0], atol=1e-14)
    feats = rng.standard_normal((len(v), 7))  # any number of channels
    np.testing.assert_allclose(np.asarray(p(feats)), p.matrix() @ feats, atol=1e-13)


def test_same_sizes_reuse_the_compiled_program():
    v, f = perturbed("valence_3_and_8")
    perm = np.random.default_rng(0).permutation(len(v))
    inv = np.argsort(perm)
    p1 = sj.plan(f, "loop", 2)
    p2 = sj.plan(inv[f], "loop", 2)  # the same mesh, vertices relabelled
    run = jax.jit(lambda p, c: p(c))
    a = run(p1, v)
    b = run(p2, v[perm])
    assert run._cache_size() == 1
    np.testing.assert_allclose(np.sort(np.asarray(a), axis=0), np.sort(np.asarray(b), axis=0), atol=1e-13)


# ---------------------------------------------------------------- gradients


@pytest.mark.parametrize("evaluation", ["levels", "factorised"])
def test_gradients_match_finite_differences(evaluation):
    v, f = perturbed("valence_3_and_8")
    p = sj.plan(f, "loop", 2, evaluation=evaluation, creases=[[0, 1]], crease_sharpness=[1.5])
    target = np.random.default_rng(1).standard_normal((p.n_out, 3))

    def loss(cage):
        fine = p(cage)
        return jnp.sum(jnp.sin(fine) * target) + jnp.sum(fine**4)

    check_grads(loss, (jnp.asarray(v),), order=2, modes=["rev", "fwd"], atol=1e-6, rtol=1e-6)
    check_grads(p, (jnp.asarray(v),), order=1, modes=["rev", "fwd"])


def test_gradient_with_respect_to_beta():
    v, f = perturbed("valence_3_and_8")
    p = sj.plan(f, "loop", 2, learnable_beta=True)
    np.testing.assert_allclose(np.asarray(p(v)), np.asarray(sj.plan(f, "loop", 2)(v)), atol=1e-14)
    assert p.beta.shape == (10,)  # valences 0..9
    warren = jnp.asarray(beta_table("warren", 9))
    np.testing.assert_allclose(np.asarray(p(v, beta=warren)), np.asarray(sj.plan(f, "loop", 2, beta="warren")(v)), atol=1e-14)
    np.testing.assert_allclose(p.matrix(beta=np.asarray(warren)).toarray(), sj.plan(f, "loop", 2, beta="warren").matrix().toarray(), atol=1e-14)

    def loss(beta):
        return jnp.sum(p(jnp.asarray(v), beta=beta) ** 2)

    check_grads(loss, (p.beta,), order=2, modes=["rev"])
    g = jax.grad(loss)(p.beta)
    valences = set(np.bincount(sj.build_topology(sj.as_faces(f)).valence).nonzero()[0].tolist()) | {6, 4}
    assert np.all(np.asarray(g)[[n for n in range(10) if n not in valences]] == 0)
    assert np.all(np.asarray(g)[[3, 8, 9]] != 0)


def test_per_vertex_beta_is_each_cage_vertex_s_own_first_level_rule():
    """``learnable_beta="per_vertex"``: one beta per cage vertex at the first level, ``beta``'s
    rule at the later ones; the default table is each vertex's beta of its valence."""
    v, f = perturbed("valence_3_and_8")
    p = sj.plan(f, "loop", 2, learnable_beta="per_vertex")
    valence = sj.build_topology(sj.as_faces(f)).valence
    assert p.beta.shape == (len(v),)
    np.testing.assert_allclose(np.asarray(p.beta), beta_table("loop", 9)[valence], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(p(v)), np.asarray(sj.plan(f, "loop", 2)(v)), atol=1e-14)
    # Warren's beta on every cage vertex: Warren's first level, then Loop's second one
    warren = jnp.asarray(beta_table("warren", 9)[valence])
    first = sj.plan(f, "loop", 1, beta="warren")
    expected = sj.plan(first.faces_at(1), "loop", 1)(first(v))
    np.testing.assert_allclose(np.asarray(p(v, beta=warren)), np.asarray(expected), atol=1e-14)
    np.testing.assert_allclose(p.matrix(beta=np.asarray(warren)) @ np.asarray(v), np.asarray(expected), atol=1e-13)
    # one vertex's beta moves exactly what depends on that vertex's first-level point
    one = np.asarray(p.beta).copy()
    one[0] += 0.01
    moved = np.abs(np.asarray(p(v, beta=jnp.asarray(one))) - np.asarray(p(v))).max(axis=1) > 0
    reach = sj.plan(first.faces_at(1), "loop", 1).matrix().tocsc()[:, 0].toarray()[:, 0] != 0  # vertex 0 kept first
    assert np.array_equal(moved, reach)

    def loss(beta):
        return jnp.sum(p(jnp.asarray(v), beta=beta) ** 2)

    check_grads(loss, (p.beta,), order=1, modes=["rev", "fwd"])
    with pytest.raises(sj.errors.OptionError, match="learnable_beta must be one of"):
        sj.plan(f, "loop", 1, learnable_beta="per_face")


def test_grad_through_jit_and_vmap():
    v, f = perturbed("icosahedron")
    p = sj.plan(f, "loop", 2)
    cages = jnp.stack([jnp.asarray(v), 1.1 * jnp.asarray(v)])
    g = jax.jit(jax.vmap(jax.grad(lambda c: jnp.sum(p(c) ** 2))))(cages)
    m = p.matrix()
    np.testing.assert_allclose(np.asarray(g[1]), 2 * m.T @ (m @ (1.1 * v)), atol=1e-12)
