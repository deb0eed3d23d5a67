"""Midpoint (linear 1-to-4) subdivision: exact rows, counts, invariants, and three peers.

Peers (all the same rule, see docs/peers.md): ``igl.upsample``, ``trimesh.remesh.subdivide``
and pymeshlab's ``meshing_surface_subdivision_midpoint``; compared order-independently.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import ZOO, grid, perturbed
from opensubdiv_refs import match

import subdiv_jax as sj


def _diag(v):
    return float(np.linalg.norm(np.ptp(np.asarray(v), axis=0)))


def test_rows_are_identity_then_midpoints():
    v, f = perturbed("valence_3_and_8")
    topo = sj.build_topology(sj.as_faces(f))
    m = sj.plan(f, "midpoint", 1).matrix()
    n = len(v)
    assert m.shape == (n + topo.n_edges, n)
    np.testing.assert_array_equal(m[:n].toarray(), np.eye(n))
    for e, (a, b) in enumerate(topo.edges):
        r = m.getrow(n + e)
        assert dict(zip(r.indices.tolist(), r.data.tolist())) == {int(a): 0.5, int(b): 0.5}


def test_faces_follow_the_loop_split():
    v, f = perturbed("cube")
    topo = sj.build_topology(sj.as_faces(f))
    p = sj.plan(f, "midpoint", 1)
    e = len(v) + topo.he_edge.reshape(-1, 3)
    a, b, c = f.T
    expected = np.stack([np.stack([a, e[:, 0], e[:, 2]], 1), np.stack([b, e[:, 1], e[:, 0]], 1),
                         np.stack([c, e[:, 2], e[:, 1]], 1), e], 1).reshape(-1, 3)
    np.testing.assert_array_equal(p.faces, expected)
    np.testing.assert_array_equal(sj.plan(f, "midpoint", 1).faces, sj.plan(f, "loop", 1).faces)


@pytest.mark.parametrize("name", sorted(ZOO))
def test_counts_surface_and_affine_invariance(name):
    v, f = perturbed(name)
    topo = sj.build_topology(sj.as_faces(f))
    p = sj.plan(f, "midpoint", 2)
    assert p.faces.shape == (16 * len(f), 3)
    child = sj.build_topology(sj.as_faces(sj.plan(f, "midpoint", 1).faces))
    assert p.faces_at(1).shape == (4 * len(f), 3)
    assert child.n_vertices == len(v) + topo.n_edges
    assert child.n_edges == 2 * topo.n_edges + 3 * len(f)
    out = np.asarray(p(v))
    np.testing.assert_array_equal(out[: len(v)], v)  # old vertices do not move
    # Every refined vertex lies on the input surface: on its parent edge at level 1.
    one = np.asarray(sj.plan(f, "midpoint", 1)(v))
    np.testing.assert_allclose(one[len(v):], (v[topo.edges[:, 0]] + v[topo.edges[:, 1]]) / 2, atol=1e-15)
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((3, 3)), rng.standard_normal(3)
    np.testing.assert_allclose(np.asarray(p(v @ a.T + b)), out @ a.T + b, atol=1e-12)


def test_creases_and_boundary_modes_change_nothing():
    v, f = grid(5, bumpy=True)
    base = np.asarray(sj.plan(f, "midpoint", 2)(v))
    tagged = sj.plan(f, "midpoint", 2, creases=[[11, 12], [12, 13]], corners=[6],
                     boundary="edge_and_corner")
    np.testing.assert_array_equal(np.asarray(tagged(v)), base)


@pytest.mark.parametrize("name", sorted(ZOO))
def test_igl_upsample(name):
    import igl

    v, f = perturbed(name)
    ours, faces = sj.subdivide(v, f, "midpoint", 2)
    iv, i_f = igl.upsample(v, f.astype(np.int64), 2)
    err, _ = match(ours, faces, iv, i_f, _diag(v))
    assert err < 1e-14


@pytest.mark.parametrize("name", sorted(ZOO))
def test_trimesh_subdivide(name):
    v, f = perturbed(name)
    ours, faces = sj.subdivide(v, f, "midpoint", 1)
    tv, tf = trimesh.remesh.subdivide(v, f)
    err, _ = match(ours, faces, tv, tf, _diag(v))
    assert err < 1e-14


@pytest.mark.parametrize("name", ["bumpy_grid", "valence_3_and_8"])
def test_pymeshlab_midpoint(name):
    pymeshlab = pytest.importorskip("pymeshlab")
    v, f = perturbed(name)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    ms.meshing_surface_subdivision_midpoint(iterations=2, threshold=pymeshlab.PureValue(0.0))
    m = ms.current_mesh()
    ours, faces = sj.subdivide(v, f, "midpoint", 2)
    err, _ = match(ours, faces, m.vertex_matrix(), m.face_matrix(), _diag(v))
    assert err < 1e-12


def test_errors():
    with pytest.raises(sj.errors.FaceArityError, match="face 0 has 4"):
        sj.plan([[0, 1, 2, 3]], "midpoint", 1)
    with pytest.raises(sj.errors.OptionError, match="midpoint"):
        sj.plan([[0, 1, 2]], "midpoint", 1, tension=0.1)
