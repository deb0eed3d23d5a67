"""Catmull-Clark: OpenSubdiv 3.6 references, Spot's published level 2, exact masks, invariants.

Peers: OpenSubdiv 3.6 (``tests/refs``) is the reference, boundaries and creases included.
pymeshlab's Catmull-Clark is not used: it takes triangle meshes (with faux edges marking quads),
is right at regular vertices only (docs/peers.md: a cube corner at 11/36 instead of 5/18) and has no
boundary rule; the exact masks are tested directly instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, grid, load_scan, perturbed, quad_grid, row
from jax.test_util import check_grads
from opensubdiv_refs import load, match, ref_faces, ref_files

import subdiv_jax as sj

CC = "catmull_clark"
CATMARK_REFS = ref_files("catmark")


def _diag(v):
    return float(np.linalg.norm(np.ptp(np.asarray(v), axis=0)))


@pytest.mark.parametrize("path", CATMARK_REFS, ids=lambda p: p.stem)
def test_matches_opensubdiv(path):
    d = load(path)
    tags = {k: d[k] for k in ("creases", "crease_sharpness", "corners", "corner_sharpness") if k in d}
    for level in (1, 2, 3):
        p = sj.plan(ref_faces(d["F0"]), CC, level, boundary=d["boundary"], **tags)
        err, _ = match(p(d["V0"]), p.faces, d[f"V{level}"], d[f"F{level}"], _diag(d["V0"]))
        assert err < 1e-12, (path.name, level, err)


def test_spot_level_two_is_the_published_quad_mesh():
    """Keenan Crane's Spot: spot_quadrangulated.obj is Catmull-Clark level 2 of the control cage
    (quads, triangles and pentagons); the OBJ has about six significant digits."""
    v, f = load_scan("spot_control_mesh")
    q, qf = load_scan("spot_quadrangulated")
    p = sj.plan(f, CC, 2)
    out = np.asarray(p(v))
    diag = _diag(v)
    assert np.abs(out[:188] - q[:188]).max() / diag < 3e-6  # old vertices first, in their order
    err, _ = match(out, p.faces, q, qf, diag)
    assert err < 3e-6


def test_face_edge_and_vertex_masks():
    f = [[0, 1, 2, 3, 4], [0, 4, 5], [4, 3, 6, 5]]  # a pentagon, a triangle and a quad
    topo = sj.build_topology(sj.as_faces(f))
    m = sj.plan(f, CC, 1).matrix()
    n_v, n_e = 7, topo.n_edges
    assert row(m, n_v + n_e + 0) == {i: pytest.approx(0.2) for i in range(5)}
    assert row(m, n_v + n_e + 1) == {0: pytest.approx(1 / 3), 4: pytest.approx(1 / 3), 5: pytest.approx(1 / 3)}
    # interior edge (0, 4) between the pentagon and the triangle
    e = int(np.nonzero((topo.edges == [0, 4]).all(axis=1))[0][0])
    r = row(m, n_v + e)
    assert r[0] == pytest.approx(0.25 + 0.25 / 5 + 0.25 / 3)
    assert r[1] == pytest.approx(0.25 / 5) and r[5] == pytest.approx(0.25 / 3)
    assert sum(r.values()) == pytest.approx(1.0)


def test_smooth_vertex_rule_valence_three_cube_corner():
    out = np.asarray(sj.plan(CUBE_F, CC, 1)(CUBE_V))
    np.testing.assert_allclose(out[0], [-5 / 18] * 3, atol=1e-15)  # pymeshlab gives 11/36
    m = sj.plan(CUBE_F, CC, 1).matrix()
    r = row(m, 0)
    n = 3
    # (n-2)/n v + 1/n^2 sum(e) + 1/n^2 sum(face points), face points expanded to quad corners
    assert r[0] == pytest.approx((n - 2) / n + n * (1 / n**2) * (1 / 4))
    for nbr in (1, 2, 4):
        assert r[nbr] == pytest.approx(1 / n**2 + 2 * (1 / n**2) * (1 / 4))
    for diagonal in (3, 5, 6):
        assert r[diagonal] == pytest.approx(1 / n**2 / 4)


def test_all_quads_after_one_level_and_counts():
    v, f = load_scan("spot_control_mesh")
    p = sj.plan(f, CC, 1)
    topo = sj.build_topology(sj.as_faces(f))
    assert p.faces.shape == (int(topo.faces.sizes.sum()), 4)
    assert p.n_out == len(v) + topo.n_edges + topo.n_faces
    p2 = sj.plan(f, CC, 2)
    assert p2.faces.shape == (4 * len(p.faces), 4)
    euler = len(v) - topo.n_edges + topo.n_faces
    t2 = sj.build_topology(sj.as_faces(p2.faces))
    assert p2.n_out - t2.n_edges + t2.n_faces == euler


@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_open_grid_boundary_rules(boundary):
    v, f = quad_grid(4, height="sine")
    topo = sj.build_topology(sj.as_faces(f))
    m = sj.plan(f, CC, 1, boundary=boundary).matrix()
    for vert in np.nonzero(topo.boundary_vertex)[0]:
        r = row(m, vert)
        if boundary == "edge_and_corner" and topo.vertex_n_faces[vert] == 1:
            assert r == {vert: 1.0}
        else:
            assert r.pop(vert) == 0.75 and sorted(r.values()) == [0.125, 0.125]
    for e in np.nonzero(topo.boundary_edge)[0]:
        assert sorted(row(m, 16 + e).values()) == [0.5, 0.5]
    # a flat grid stays flat and its rows sum to one
    flat = np.asarray(sj.plan(f, CC, 3, boundary=boundary)(v * [1, 1, 0]))
    np.testing.assert_allclose(flat[:, 2], 0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(m.sum(axis=1)).ravel(), 1, atol=1e-14)


def test_semi_sharp_crease_blends():
    v, f = quad_grid(5)
    left, centre, right = 11, 12, 13
    topo = sj.build_topology(sj.as_faces(f))
    e = int(np.nonzero((topo.edges == [left, centre]).all(axis=1))[0][0])
    smooth = sj.plan(f, CC, 1).matrix()
    half = sj.plan(f, CC, 1, creases=[[left, centre], [centre, right]], crease_sharpness=[0.5, 0.5]).matrix()
    sharp_edge = {left: 0.5, centre: 0.5}
    expect = {k: 0.5 * w for k, w in row(smooth, 25 + e).items()}
    for k, w in sharp_edge.items():
        expect[k] += 0.5 * w
    assert row(half, 25 + e) == pytest.approx(expect)
    expect_v = {k: 0.5 * w for k, w in row(smooth, centre).items()}
    for k, w in {centre: 0.75, left: 0.125, right: 0.125}.items():
        expect_v[k] += 0.5 * w
    assert row(half, centre) == pytest.approx(expect_v)
    # s = 2: sharp for two levels, then smooth
    chain = [[10, 11], [11, 12], [12, 13], [13, 14]]
    out = np.asarray(sj.plan(f, CC, 2, creases=chain, crease_sharpness=[2.0] * 4)(v + [0, 0, 1]))
    np.testing.assert_allclose(out[:, 2], 1.0, atol=1e-15)


def test_mixed_polygons_as_padded_array_and_list():
    f_list = [[0, 1, 2, 3, 4], [0, 4, 5], [4, 3, 6, 5]]
    padded = np.array([[0, 1, 2, 3, 4], [0, 4, 5, -1, -1], [4, 3, 6, 5, -1]])
    v = np.random.default_rng(0).standard_normal((7, 3))
    np.testing.assert_allclose(np.asarray(sj.plan(f_list, CC, 2)(v)), np.asarray(sj.plan(padded, CC, 2)(v)))


def test_gradients():
    v, f = perturbed("cube")
    p = sj.plan(f, CC, 2, creases=[[0, 1]], crease_sharpness=[0.7])
    w = jnp.asarray(np.random.default_rng(2).standard_normal((p.n_out, 3)))
    check_grads(lambda c: jnp.sum(jnp.sin(p(c)) * w), (jnp.asarray(v),), order=2, modes=["rev", "fwd"])
    g = jax.grad(lambda c: jnp.sum(p(c) ** 2))(jnp.asarray(v))
    m = p.matrix()
    np.testing.assert_allclose(np.asarray(g), 2 * m.T @ (m @ v), atol=1e-12)


def test_triangle_grid_matches_loop_topology_counts():
    v, f = grid(4)
    p = sj.plan(f, CC, 1)
    assert p.faces.shape == (3 * len(f), 4)
