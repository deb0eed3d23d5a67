"""Midedge (Peters-Reif): edge-midpoint rule, connectivity and orientation, counts, the
four-direction box spline mask, the boundary rule, invariants, gradients.

No peer implements this scheme (docs/peers.md). OpenMesh's ``MidpointT`` has the same interior
connectivity but no boundary faces; it is not on PyPI. The rules are tested directly. Known
limitation (see the module docstring): Peters and Reif's improved n-gon weights were not
recovered, so the plain midpoint is used next to n-gons too, and a test pins that down.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, ZOO, grid, perturbed, prism, quad_grid, row, signed_volume
from jax.test_util import check_grads

import subdiv_jax as sj
from subdiv_jax.errors import OptionError

ME = "midedge"


# ---------------------------------------------------------------- exact weights


@pytest.mark.parametrize("name", sorted(ZOO))
def test_edge_points_are_midpoints(name):
    v, f = ZOO[name]()
    topo = sj.build_topology(sj.as_faces(f))
    m = sj.plan(f, ME, 1).matrix()
    for e, (a, b) in enumerate(topo.edges):
        assert row(m, e) == {int(a): 0.5, int(b): 0.5}


@pytest.mark.parametrize("n", [3, 5, 6, 8])
def test_ngon_neighbourhood_uses_plain_midpoints(n):
    """The documented limitation: no Peters-Reif n-gon weights, the midpoint at every n."""
    v, f = prism(n)
    level1 = sj.plan(f, ME, 1).faces  # the n-gon caps are now n-gon faces of edge points
    m1 = sj.plan(level1, ME, 1).matrix()  # the second step
    child = sj.build_topology(sj.as_faces(level1))
    assert sorted(set((level1 >= 0).sum(1).tolist())) == sorted({3, 4, n})
    for e, (a, b) in enumerate(child.edges):
        assert row(m1, e) == {int(a): 0.5, int(b): 0.5}


def test_two_steps_give_the_four_direction_box_spline():
    # Regular quad grid: every level-2 point away from the boundary is 1/2 v + 1/4 (u + w), with
    # u, v, w consecutive corners of one face.
    v, f = quad_grid(6, height="sine")
    topo = sj.build_topology(sj.as_faces(f))
    m = sj.plan(f, ME, 2).matrix()
    interior = ~topo.boundary_vertex
    n_inner = 0
    for i in range(m.shape[0]):
        r = row(m, i)
        if not all(interior[k] for k in r):
            continue
        n_inner += 1
        (centre,) = [k for k, x in r.items() if x == 0.5]
        others = sorted(k for k, x in r.items() if x == 0.25)
        assert len(r) == 3 and len(others) == 2
        # u and w are the two neighbours of v in one face.
        assert any(set(others) <= set(q) and centre in q for q in f.tolist())
    assert n_inner > 20


# ---------------------------------------------------------------- connectivity


@pytest.mark.parametrize("mesh", ["cube", "tetrahedron", "icosahedron", "valence_3_and_8", "prism5"])
def test_counts_valence_and_orientation_closed(mesh):
    v, f = prism(5) if mesh == "prism5" else (CUBE_V, CUBE_F) if mesh == "cube" else ZOO[mesh]()
    p = sj.plan(f, ME, 2)
    topo = sj.build_topology(sj.as_faces(f))
    for level in (1, 2):
        child = sj.build_topology(sj.as_faces(p.faces_at(level)))  # no OrientationError
        assert child.n_vertices == topo.n_edges
        assert child.n_faces == topo.n_faces + topo.n_vertices
        assert np.all(child.valence == 4) and not child.boundary_edge.any()
        topo = child
    assert signed_volume(np.asarray(p(v)), p.faces) * signed_volume(v, f) > 0


def test_face_structure():
    topo = sj.build_topology(sj.as_faces(CUBE_F))
    faces = sj.plan(CUBE_F, ME, 1).faces
    # Face f: the edge points of f's edges in its corner order.
    np.testing.assert_array_equal(faces[:6], topo.he_edge.reshape(6, 4))
    # Vertex face of x: the edge points of x's edges, counter-clockwise.
    offsets, ring_v, _ = topo.rings
    for x in range(8):
        vf = [int(c) for c in faces[6 + x] if c >= 0]
        nbrs = ring_v[offsets[x] : offsets[x + 1]]
        expect = [int(np.nonzero((topo.edges == sorted((x, int(y)))).all(1))[0][0]) for y in nbrs]
        k = vf.index(expect[0])
        assert vf[k:] + vf[:k] == expect


# ---------------------------------------------------------------- boundaries


@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_boundary_rule(boundary):
    v, f = quad_grid(4, height="sine")
    topo = sj.build_topology(sj.as_faces(f))
    p = sj.plan(f, ME, 1, boundary=boundary)
    m = p.matrix()
    bverts = np.nonzero(topo.boundary_vertex)[0]
    assert p.n_out == topo.n_edges + len(bverts)
    assert len(p.faces) == topo.n_faces + topo.n_vertices
    offsets, _, other = topo.vertex_edges
    for i, x in enumerate(bverts):
        r = row(m, topo.n_edges + i)
        corner = boundary == "edge_and_corner" and topo.vertex_n_faces[x] == 1
        if corner:
            assert r == {int(x): 1.0}
        else:
            assert r.pop(int(x)) == 0.75 and sorted(r.values()) == [0.125, 0.125]
            assert all(topo.boundary_vertex[k] for k in r)
    child = sj.build_topology(sj.as_faces(p.faces))
    assert np.all(child.valence[~child.boundary_vertex] == 4)
    # The new boundary polygon: boundary edge points and boundary vertex points, alternating.
    bnew = np.nonzero(child.boundary_vertex)[0]
    assert len(bnew) == 2 * len(bverts)
    for e in np.nonzero(child.boundary_edge)[0]:
        a, b = child.edges[e]
        assert (a < topo.n_edges) != (b < topo.n_edges)


def test_boundary_curve_is_a_cubic_b_spline():
    # Along the boundary the scheme is the cubic B-spline curve rule: a straight boundary of equally
    # spaced points stays straight and equally spaced, and the boundary rows only see boundary points.
    v, f = grid(5)
    p = sj.plan(f, ME, 3)
    m = p.matrix()
    child = sj.build_topology(sj.as_faces(p.faces))
    parent = sj.build_topology(sj.as_faces(f))
    for i in np.nonzero(child.boundary_vertex)[0]:
        assert all(parent.boundary_vertex[k] for k in row(m, int(i)))
    # One step on the bottom side (x = 0, 1/4, ..., 1): vertex points stay put, edge points are
    # midpoints, so the inner part of the side is sampled every 1/8.
    p1 = sj.plan(f, ME, 1)
    out = np.asarray(p1(v))
    c1 = sj.build_topology(sj.as_faces(p1.faces))
    side = out[c1.boundary_vertex & (np.abs(out[:, 1]) < 1e-14)]
    x = np.sort(side[:, 0][(side[:, 0] > 0.2) & (side[:, 0] < 0.8)])
    np.testing.assert_allclose(x, np.arange(0.25, 0.76, 0.125), atol=1e-14)


@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_open_meshes_keep_their_boundary(boundary):
    xs, ys = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    v = np.stack([xs, ys, 0 * xs], -1).reshape(-1, 3)
    for f in (quad_grid(5, height="sine")[1], grid(5)[1]):
        p = sj.plan(f, ME, 4, boundary=boundary)
        out = np.asarray(p(v))
        np.testing.assert_allclose(out.min(0), [0, 0, 0], atol=1e-14)
        np.testing.assert_allclose(out.max(0), [1, 1, 0], atol=1e-14)
        sj.build_topology(sj.as_faces(p.faces))
        if boundary == "edge_and_corner":
            corners = [[0, 0], [1, 0], [0, 1], [1, 1]] if f.shape[1] == 4 else [[1, 0], [0, 1]]
            for c in corners:
                assert np.min(np.linalg.norm(out[:, :2] - c, axis=1)) < 1e-14


def test_creases_are_refused():
    with pytest.raises(OptionError, match="crease"):
        sj.plan(CUBE_F, ME, 1, creases=[[0, 1]])


def test_gradients():
    v, f = perturbed("bumpy_grid")
    p = sj.plan(f, ME, 2)
    w = jnp.asarray(np.random.default_rng(0).standard_normal((p.n_out, 3)))
    check_grads(lambda x: jnp.sum(w * p(x) ** 2), (jnp.asarray(v),), order=1, modes=["rev"])
