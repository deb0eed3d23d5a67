"""Biquartic dual scheme (Zorin-Schroeder): the regular degree-4 B-spline mask, the construction
(bilinear quadrisection plus three centroid passes) against a plain reference, connectivity and
orientation, counts, the boundary rule, invariants, gradients.

No peer implements this scheme (docs/peers.md). The reference below is a loop-by-loop re-implementation
of the construction in the module docstring. It is written independently of the module, for closed
meshes. Not tested, because not implemented: Zorin and Schroeder's modified averaging near
extraordinary vertices (see the module docstring).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, ZOO, grid, mixed_polygons, perturbed, quad_grid, row, signed_volume
from jax.test_util import check_grads

import subdiv_jax as sj
from subdiv_jax.errors import OptionError

BQ = "biquartic"
W1 = {-1: 1 / 16, 0: 10 / 16, 1: 5 / 16}  # (1, 10, 5)/16, the 5 towards the corner's face


# ---------------------------------------------------------------- a plain reference (closed meshes)


def ref_linear(v, faces):
    pts, edge_id = list(v), {}
    for poly in faces:
        for a, b in zip(poly, poly[1:] + poly[:1]):
            if (b, a) not in edge_id:
                edge_id[(a, b)] = edge_id[(b, a)] = len(pts)
                pts.append((v[a] + v[b]) / 2)
    quads = []
    for poly in faces:
        c = len(pts)
        pts.append(np.mean([v[i] for i in poly], axis=0))
        n = len(poly)
        for i in range(n):
            a, prev, nxt = poly[i], poly[i - 1], poly[(i + 1) % n]
            quads.append([a, edge_id[(a, nxt)], c, edge_id[(prev, a)]])
    return np.array(pts), quads


def ref_dual(v, faces):
    centroids = np.array([np.mean([v[i] for i in poly], axis=0) for poly in faces])
    face_of = {(poly[i], poly[(i + 1) % len(poly)]): k for k, poly in enumerate(faces) for i in range(len(poly))}
    duals = []
    for x in sorted({i for poly in faces for i in poly}):
        start = next(k for k, poly in enumerate(faces) if x in poly)
        ring, k = [], start
        while True:  # counter-clockwise: the face across the edge entering x
            ring.append(k)
            poly = faces[k]
            k = face_of[(x, poly[poly.index(x) - 1])]
            if k == start:
                break
        duals.append(ring)
    return centroids, duals


def reference(v, faces, levels=1):
    for _ in range(levels):
        v, faces = ref_linear(v, faces)
        for _ in range(3):
            v, faces = ref_dual(v, faces)
    return v, faces


# ---------------------------------------------------------------- the construction


@pytest.mark.parametrize("mesh", ["cube", "tetrahedron", "valence_3_and_8", "mixed"])
def test_matches_the_plain_construction(mesh):
    if mesh == "cube":
        v, f = CUBE_V + 0.05 * np.random.default_rng(0).standard_normal((8, 3)), CUBE_F
    else:
        v, f = mixed_polygons() if mesh == "mixed" else perturbed(mesh)
    f = [list(map(int, q)) for q in f]
    p = sj.plan(f, BQ, 1)
    out = np.asarray(p(v))
    ref_v, ref_f = reference(v, f)
    assert out.shape == ref_v.shape
    d = np.linalg.norm(out[:, None] - ref_v[None], axis=-1)
    match = d.argmin(axis=1)
    assert d.min(axis=1).max() < 1e-13 and len(set(match.tolist())) == len(out)

    def canon(c):
        return min(tuple(c[i:] + c[:i]) for i in range(len(c)))

    ours = {canon([int(match[i]) for i in poly if i >= 0]) for poly in p.faces}
    assert ours == {canon(list(poly)) for poly in ref_f}  # same faces, same orientation


def test_regular_mask_is_degree_four_b_spline():
    n = 7
    v, f = quad_grid(n, height="sine")
    topo = sj.build_topology(sj.as_faces(f))
    m = sj.plan(f, BQ, 1).matrix()
    grid_of = {int(k): (k // n, k % n) for k in range(n * n)}
    n_checked = 0
    for h in range(len(topo.he_src)):
        x = int(topo.he_src[h])
        i, j = grid_of[x]
        if topo.boundary_vertex[x]:
            continue
        # The corner's face lies towards (di, dj).
        ci, cj = np.mean([grid_of[int(k)] for k in f[topo.he_face[h]]], axis=0)
        di, dj = int(np.sign(ci - i)), int(np.sign(cj - j))
        expect = {(i + a * di) * n + (j + b * dj): W1[a] * W1[b] for a in (-1, 0, 1) for b in (-1, 0, 1)}
        r = row(m, h)  # child vertex h is corner h
        assert sorted(r) == sorted(expect)
        for k, w in expect.items():
            assert r[k] == pytest.approx(w, abs=1e-15)
        n_checked += 1
    assert n_checked == 4 * (n - 2) ** 2
    # The 1-D rules: (5, 10, 1)/16 and (1, 10, 5)/16, from (1, 5, 10, 10, 5, 1)/16.
    mask = np.convolve(np.convolve([0.5, 1, 0.5], [0.5, 0.5]), np.convolve([0.5, 0.5], [0.5, 0.5]))
    np.testing.assert_allclose(mask * 16, [1, 5, 10, 10, 5, 1])


@pytest.mark.parametrize("name", sorted(ZOO))
def test_weights_are_a_convex_combination(name):
    """Biquartic's own property (rows summing to 1 and affine invariance are the contract's):
    every weight is non-negative."""
    _, f = perturbed(name)
    assert sj.plan(f, BQ, 1).matrix().min() >= 0


# ---------------------------------------------------------------- connectivity


@pytest.mark.parametrize("mesh", ["cube", "tetrahedron", "valence_3_and_8", "mixed"])
def test_counts_valence_and_orientation_closed(mesh):
    v, f = mixed_polygons() if mesh == "mixed" else (CUBE_V, CUBE_F) if mesh == "cube" else ZOO[mesh]()
    p = sj.plan(f, BQ, 2)
    topo = sj.build_topology(sj.as_faces(f))
    for level in (1, 2):
        child = sj.build_topology(sj.as_faces(p.faces_at(level)))  # no OrientationError
        assert child.n_vertices == len(topo.he_src)
        assert child.n_faces == topo.n_faces + topo.n_edges + topo.n_vertices
        assert np.all(child.valence == 4) and not child.boundary_edge.any()
        # The faces: V-faces (parent vertex order), E-quads, F-faces (parent face order).
        sizes = child.faces.sizes
        np.testing.assert_array_equal(
            sizes, np.concatenate([topo.valence, np.full(topo.n_edges, 4), topo.faces.sizes])
        )
        topo = child
    assert signed_volume(np.asarray(p(v)), p.faces) * signed_volume(v, f) > 0


# ---------------------------------------------------------------- boundaries


def _boundary_loop(topo):
    """The boundary vertices of a one-loop mesh in boundary order."""
    h = topo.edge_he[topo.boundary_edge, 0]
    nxt = dict(zip(topo.he_src[h].tolist(), topo.he_dst[h].tolist()))
    loop = [next(iter(nxt))]
    while len(loop) < len(nxt):
        loop.append(nxt[loop[-1]])
    return loop


def test_boundary_curve_is_a_quartic_b_spline():
    v, f = quad_grid(4, height="sine")
    topo = sj.build_topology(sj.as_faces(f))
    loop = _boundary_loop(topo)
    p = sj.plan(f, BQ, 1)
    m = p.matrix()
    child = sj.build_topology(sj.as_faces(p.faces))
    assert child.boundary_vertex.sum() == 2 * len(loop)
    nb = len(loop)
    seen = set()
    for i in np.nonzero(child.boundary_vertex)[0]:
        r = row(m, int(i))
        # (5, 10, 1)/16 or (1, 10, 5)/16 over three consecutive boundary vertices of the loop.
        pos = sorted(loop.index(k) for k in r)
        start = next(s for s in range(nb) if {(s + t) % nb for t in range(3)} == set(pos))
        w = [r[loop[(start + t) % nb]] for t in range(3)]
        assert w in ([5 / 16, 10 / 16, 1 / 16], [1 / 16, 10 / 16, 5 / 16])
        seen.add((start, w[0]))
    assert len(seen) == 2 * nb  # each rule once per boundary vertex
    assert np.all(child.valence[~child.boundary_vertex] == 4)


def test_corners_are_kept_with_edge_and_corner():
    v, f = quad_grid(4, height="sine")
    p = sj.plan(f, BQ, 2, boundary="edge_and_corner")
    out = np.asarray(p(v))
    for c in (0, 3, 12, 15):
        assert np.min(np.linalg.norm(out - v[c], axis=1)) < 1e-14
    m = sj.plan(f, BQ, 1, boundary="edge_and_corner").matrix()
    for c in (0, 3, 12, 15):
        assert sum(row(m, i) == {c: 1.0} for i in range(m.shape[0])) == 1


@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_open_meshes_keep_their_boundary(boundary):
    xs, ys = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    v = np.stack([xs, ys, 0 * xs], -1).reshape(-1, 3)
    for f in (quad_grid(5, height="sine")[1], grid(5)[1]):
        p = sj.plan(f, BQ, 2, boundary=boundary)
        out = np.asarray(p(v))
        np.testing.assert_allclose(out.min(0), [0, 0, 0], atol=1e-14)
        np.testing.assert_allclose(out.max(0), [1, 1, 0], atol=1e-14)
        child = sj.build_topology(sj.as_faces(p.faces))
        assert np.all(child.valence[~child.boundary_vertex] == 4)


def test_creases_are_refused():
    with pytest.raises(OptionError, match="crease"):
        sj.plan(CUBE_F, BQ, 1, creases=[[0, 1]])


def test_gradients():
    v, f = perturbed("bumpy_grid")
    p = sj.plan(f, BQ, 1)
    w = jnp.asarray(np.random.default_rng(0).standard_normal((p.n_out, 3)))
    check_grads(lambda x: jnp.sum(w * p(x) ** 2), (jnp.asarray(v),), order=1, modes=["rev"])
