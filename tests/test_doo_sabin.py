"""Doo-Sabin: published corner weights, connectivity and orientation, counts, the boundary rule,
invariants, gradients, pymeshlab's connectivity.

Peers: pymeshlab's ``meshing_surface_subdivision_doo_sabin`` hangs on meshes with a boundary
(docs/peers.md), so it is only run on a closed quad mesh. It builds the same connectivity, but its corner
points are ``(p_i + centroid) / 2``, i.e. ``(10, 2, 2, 2)/16`` on a quad, not Doo-Sabin's
``(9, 3, 1, 3)/16`` (docs/peers.md; measured again here).
So only its faces are compared, and its weights are checked to be the other rule.
There is no peer for boundaries: the regular-grid test checks the boundary rule against the
tensor-product biquadratic B-spline with a doubled boundary row instead.
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, ZOO, bowtie, grid, mixed_polygons, perturbed, prism, quad_grid, row, signed_volume
from jax.test_util import check_grads

import subdiv_jax as sj
from subdiv_jax.errors import OptionError

DS = "doo_sabin"


def alpha(n):
    """Doo and Sabin's weights of an n-gon: alpha_0 = 1/4 + 5/(4n), alpha_k = (3 + 2cos(2pi k/n))/(4n)."""
    k = np.arange(n)
    return np.where(k == 0, 0.25 + 1.25 / n, (3 + 2 * np.cos(2 * np.pi * k / n)) / (4 * n))


# ---------------------------------------------------------------- exact weights


@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_corner_points_have_doo_sabin_weights(n):
    v, f = prism(n)
    m = sj.plan(f, DS, 1).matrix()
    a = alpha(n)
    # Child vertex h is corner h of the faces in order: the top cap's corners are n .. 2n-1.
    for i in range(n):
        r = row(m, n + i)
        assert sorted(r) == list(range(n, 2 * n))
        for k in range(n):
            assert r[n + (i + k) % n] == pytest.approx(a[k], abs=1e-15)
    # The side quads: (9, 3, 1, 3)/16 whatever n is.
    q = f[2]
    for i in range(4):
        r = row(m, 2 * n + i)
        assert [r[q[(i + k) % 4]] for k in range(4)] == pytest.approx([9 / 16, 3 / 16, 1 / 16, 3 / 16], abs=1e-15)


def test_published_values():
    np.testing.assert_allclose(alpha(3), [2 / 3, 1 / 6, 1 / 6], atol=1e-15)
    np.testing.assert_allclose(alpha(4), [9 / 16, 3 / 16, 1 / 16, 3 / 16], atol=1e-15)
    for n in range(3, 12):
        assert alpha(n).sum() == pytest.approx(1, abs=1e-15)


# ---------------------------------------------------------------- connectivity


@pytest.mark.parametrize("mesh", ["cube", "tetrahedron", "icosahedron", "valence_3_and_8", "mixed"])
def test_counts_valence_and_orientation_closed(mesh):
    v, f = mixed_polygons() if mesh == "mixed" else (CUBE_V, CUBE_F) if mesh == "cube" else ZOO[mesh]()
    p = sj.plan(f, DS, 2)
    topo = sj.build_topology(sj.as_faces(f))
    for level in (1, 2):
        faces = p.faces_at(level)
        child = sj.build_topology(sj.as_faces(faces))  # no OrientationError
        assert child.n_vertices == len(topo.he_src)  # one per face corner
        assert child.n_faces == topo.n_faces + topo.n_edges + topo.n_vertices
        assert not child.boundary_edge.any()
        assert np.all(child.valence == 4)
        topo = child
    # Same orientation as the cage: the enclosed volume keeps its sign.
    assert signed_volume(np.asarray(p(v)), p.faces) * signed_volume(v, f) > 0


def test_mixed_polygons_are_padded_and_feed_back():
    v, f = mixed_polygons()
    p = sj.plan(f, DS, 1)
    faces = p.faces
    assert faces.shape[1] == 5 and np.any(faces == -1)
    sizes = (faces >= 0).sum(1)
    topo = sj.build_topology(sj.as_faces(f))
    # F-faces (sizes of the parent faces), E-faces (quads), V-faces (the valences).
    np.testing.assert_array_equal(sizes, np.concatenate([topo.faces.sizes, np.full(topo.n_edges, 4), topo.valence]))
    sj.plan(faces, DS, 1)  # the padded output is valid input


def test_face_structure():
    _v, f = CUBE_V, CUBE_F
    topo = sj.build_topology(sj.as_faces(f))
    faces = sj.plan(f, DS, 1).faces
    # F-face f is the corner points of f in its corner order.
    np.testing.assert_array_equal(faces[:6], np.arange(24).reshape(6, 4))
    # E-face of edge e joins the four corner points at its two ends.
    for e in range(topo.n_edges):
        ends = set(topo.edges[e].tolist())
        corner_vertices = {int(topo.he_src[c]) for c in faces[6 + e]}
        assert corner_vertices == ends
    # V-face of vertex x is the corner points at x, counter-clockwise (the order of topo.rings).
    offsets, ring_v, ring_f = topo.rings
    for x in range(8):
        vf = [c for c in faces[6 + topo.n_edges + x] if c >= 0]
        assert len(vf) == 3
        assert {int(topo.he_src[c]) for c in vf} == {x}
        assert [int(topo.he_face[c]) for c in vf] == ring_f[offsets[x] : offsets[x + 1]].tolist()


# ---------------------------------------------------------------- boundaries


@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_boundary_points_are_chaikin_points(boundary):
    v, f = quad_grid(4, height="sine")
    topo = sj.build_topology(sj.as_faces(f))
    p = sj.plan(f, DS, 1, boundary=boundary)
    m = p.matrix()
    n_h, hb = len(topo.he_src), topo.edge_he[topo.boundary_edge, 0]
    corners = np.nonzero((topo.vertex_n_faces == 1) & (topo.valence == 2))[0] if boundary == "edge_and_corner" else []
    assert p.n_out == n_h + 2 * len(hb) + len(corners)
    assert len(p.faces) == topo.n_faces + topo.n_edges + topo.n_vertices
    for j, h in enumerate(hb):
        u, w = int(topo.he_src[h]), int(topo.he_dst[h])
        assert row(m, n_h + 2 * j) == {u: 0.75, w: 0.25}
        assert row(m, n_h + 2 * j + 1) == {u: 0.25, w: 0.75}
    for i, c in enumerate(corners):
        assert row(m, n_h + 2 * len(hb) + i) == {int(c): 1.0}
    child = sj.build_topology(sj.as_faces(p.faces))
    # Every new boundary vertex is a boundary point or a corner copy; interior ones have valence 4.
    assert set(np.nonzero(child.boundary_vertex)[0]) == set(range(n_h, p.n_out))
    assert np.all(child.valence[~child.boundary_vertex] == 4)


def _chaikin_padded(x, levels):
    """Tensor-product biquadratic subdivision of a grid [n, n, 3] whose boundary rows and columns
    are doubled at every level (the regular case of the boundary rule)."""
    for _ in range(levels):
        for axis in (0, 1):
            x = np.moveaxis(x, axis, 0)
            g = np.concatenate([x[:1], x, x[-1:]])
            new = np.empty((2 * (len(g) - 1),) + g.shape[1:])
            new[0::2] = 0.75 * g[:-1] + 0.25 * g[1:]
            new[1::2] = 0.25 * g[:-1] + 0.75 * g[1:]
            x = np.moveaxis(new[1:-1], 0, axis)
    return x.reshape(-1, 3)


def test_regular_grid_is_biquadratic_spline_with_doubled_boundary():
    n = 5
    v, f = quad_grid(n, height="sine")
    v = v + 0.01 * np.random.default_rng(2).standard_normal(v.shape)
    for levels in (1, 2):
        out = np.asarray(sj.plan(f, DS, levels, boundary="edge_and_corner")(v))
        ref = _chaikin_padded(v.reshape(n, n, 3), levels)
        assert out.shape == ref.shape
        d = np.linalg.norm(out[:, None] - ref[None], axis=-1)
        assert d.min(axis=1).max() < 1e-12 and d.min(axis=0).max() < 1e-12


@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_open_meshes_keep_their_boundary(boundary):
    # A flat square: the boundary stays on the square (CGAL's rule would shrink it every level).
    xs, ys = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    v = np.stack([xs, ys, 0 * xs], -1).reshape(-1, 3)
    for f in (quad_grid(5, height="sine")[1], grid(5)[1]):
        p = sj.plan(f, DS, 3, boundary=boundary)
        out = np.asarray(p(v))
        np.testing.assert_allclose(out.min(0), [0, 0, 0], atol=1e-14)
        np.testing.assert_allclose(out.max(0), [1, 1, 0], atol=1e-14)
        child = sj.build_topology(sj.as_faces(p.faces))
        b = out[child.boundary_vertex]
        assert np.max(np.min(np.stack([b[:, 0], 1 - b[:, 0], b[:, 1], 1 - b[:, 1]]), axis=0)) < 0.07
        if boundary == "edge_and_corner":  # quads: all four corners; triangles: the 1-face ones
            corners = [[0, 0], [1, 0], [0, 1], [1, 1]] if f.shape[1] == 4 else [[1, 0], [0, 1]]
            for c in corners:
                assert np.min(np.linalg.norm(out[:, :2] - c, axis=1)) < 1e-14


def test_bumpy_open_grid_stays_in_the_convex_hull():
    v, f = perturbed("bumpy_grid")
    out = np.asarray(sj.plan(f, DS, 3)(v))
    assert np.all(out.min(0) >= v.min(0) - 1e-12) and np.all(out.max(0) <= v.max(0) + 1e-12)
    assert np.all(np.isfinite(out))


def test_nonmanifold_vertex_fans_come_apart():
    v, f = bowtie()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = sj.plan(f, DS, 2)
    child = sj.build_topology(sj.as_faces(p.faces_at(1)))
    assert not child.nonmanifold_vertex.any()
    m = p.matrix()
    assert np.allclose(np.asarray(m.sum(axis=1)).ravel(), 1)


def test_unreferenced_vertices_are_kept_last():
    v, f = prism(4)
    p = sj.plan(f, DS, 1, n_vertices=len(v) + 2)
    m = p.matrix()
    assert p.n_out == 24 + 2
    assert row(m, 24) == {8: 1.0} and row(m, 25) == {9: 1.0}


def test_creases_and_interior_corners_are_refused():
    _v, f = CUBE_V, CUBE_F
    with pytest.raises(OptionError, match="crease"):
        sj.plan(f, DS, 1, creases=[[0, 1]])
    with pytest.raises(OptionError, match="interior vertex 3"):
        sj.plan(f, DS, 1, corners=[3])
    with pytest.raises(OptionError):
        sj.plan(f, DS, 1, beta="loop")


# ---------------------------------------------------------------- gradients and peers


def test_gradients():
    v, f = perturbed("bumpy_grid")
    p = sj.plan(f, DS, 2)
    w = jnp.asarray(np.random.default_rng(0).standard_normal((p.n_out, 3)))
    check_grads(lambda x: jnp.sum(w * p(x) ** 2), (jnp.asarray(v),), order=1, modes=["rev"])


def test_pymeshlab_closed_quads_same_faces_other_weights():
    pymeshlab = pytest.importorskip("pymeshlab")
    xs, ys = [], []
    for seed in range(4):
        v = CUBE_V + 0.2 * np.random.default_rng(seed).standard_normal(CUBE_V.shape)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_list_of_indices=[np.array(q, np.uint32) for q in CUBE_F]))
        ms.meshing_surface_subdivision_doo_sabin(iterations=1)  # closed mesh only: it hangs on boundaries
        mesh = ms.current_mesh()
        xs.append(v.T)
        ys.append(mesh.vertex_matrix().T)
        pml_faces = [[int(i) for i in poly] for poly in mesh.polygonal_face_list()]
    # pymeshlab's map, recovered from four runs (its output order depends on topology only).
    w = np.linalg.lstsq(np.concatenate(xs), np.concatenate(ys), rcond=None)[0].T
    assert np.abs(np.concatenate(xs) @ w.T - np.concatenate(ys)).max() < 1e-5
    p = sj.plan(CUBE_F, DS, 1)
    ours = p.matrix().toarray()

    def key(r):  # (the face's vertices, the corner's vertex)
        return frozenset(np.nonzero(np.abs(r) > 1e-3)[0].tolist()), int(np.argmax(r))

    index = {key(r): i for i, r in enumerate(ours)}
    to_ours = [index[key(r)] for r in w]
    assert sorted(to_ours) == list(range(24))

    def canon(c):
        return min(tuple(c[i:] + c[:i]) for i in range(len(c)))

    assert {canon([to_ours[i] for i in poly]) for poly in pml_faces} == {
        canon([int(i) for i in poly if i >= 0]) for poly in p.faces
    }
    # pymeshlab's corner point is (p_i + centroid)/2: (10, 2, 2, 2)/16, ours (9, 3, 1, 3)/16.
    for i, r in enumerate(w):
        face = CUBE_F[[k for k, q in enumerate(CUBE_F) if set(q) == set(np.nonzero(np.abs(r) > 1e-3)[0])][0]]
        j = face.index(int(np.argmax(r)))
        np.testing.assert_allclose([r[face[(j + k) % 4]] for k in range(4)], [10 / 16, 2 / 16, 2 / 16, 2 / 16], atol=1e-5)
        np.testing.assert_allclose(
            [ours[to_ours[i], face[(j + k) % 4]] for k in range(4)], [9 / 16, 3 / 16, 1 / 16, 3 / 16], atol=1e-15
        )


