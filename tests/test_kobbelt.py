"""Kobbelt's interpolatory quad scheme (Eurographics '96): exact masks, interpolation, boundaries.

No peer on PyPI implements this scheme (pymeshlab's filters have no Kobbelt/4-point quad rule;
igl and trimesh have none), so the published weights are tested directly: the regular masks are
the Dyn-Levin-Gregory 4-point rule and its tensor product, and the virtual-vertex rule at
extraordinary vertices is checked against an independent transcription of the formula in the
module docstring (docs/formulas.md section 5; XCHECK-3P, not verified against the paper).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import quad_grid
from jax.test_util import check_grads

import subdiv_jax as sj
from subdiv_jax import creases
from subdiv_jax.schemes.kobbelt import diagonal_weight, virtual_vertex_weights

W = 1 / 16


# ---------------------------------------------------------------- meshes


def quad_cube():
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    f = np.array([[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]])
    return v, f


class Disk:
    """``n`` sectors of ``m x m`` quads around a centre of valence ``n``; sector ``s`` has grid
    coordinates ``(i, j)``, and its edge ``j = 0`` is the edge ``i = 0`` of sector ``s + 1``."""

    def __init__(self, n, m=3, seed=0):
        self.n, self.m, self.index = n, m, {}
        faces = [
            [self.vid(s, i, j), self.vid(s, i + 1, j), self.vid(s, i + 1, j + 1), self.vid(s, i, j + 1)]
            for s in range(n)
            for i in range(m)
            for j in range(m)
        ]
        self.faces = np.array(faces)
        rng = np.random.default_rng(seed)
        self.vertices = rng.standard_normal((len(self.index), 3))

    def key(self, s, i, j):
        s %= self.n
        if i == 0 and j == 0:
            return ("centre",)
        if i == 0:
            return ((s - 1) % self.n, j, 0)
        return (s, i, j)

    def vid(self, s, i, j):
        return self.index.setdefault(self.key(s, i, j), len(self.index))


ZOO = {
    "cube": quad_cube(),
    "grid": quad_grid(5, 4, height="sine_noise"),
    "disk3": (Disk(3, 2).vertices, Disk(3, 2).faces),
    "disk5": (Disk(5).vertices, Disk(5).faces),
}


def row(matrix, i):
    r = matrix.getrow(i)
    return {k: x for k, x in zip(r.indices.tolist(), r.data.tolist()) if x != 0}


def edge_id(faces, a, b):
    topo = sj.build_topology(sj.as_faces(faces))
    return int(creases.find_edges(topo, np.array([[a, b]]))[0])


def four_point_1d(n, w=W):
    """The open 4-point curve scheme on ``n`` points (linear ghosts at both ends): ``[2n-1, n]``."""
    ext = np.zeros((n + 2, n))
    ext[1:-1] = np.eye(n)
    ext[0, [0, 1]] = [2, -1]
    ext[-1, [-1, -2]] = [2, -1]
    out = np.zeros((2 * n - 1, n))
    out[0::2] = np.eye(n)
    for i in range(n - 1):
        out[2 * i + 1] = (0.5 + w) * (ext[i + 1] + ext[i + 2]) - w * (ext[i] + ext[i + 3])
    return out


# ---------------------------------------------------------------- exact masks


def test_regular_edge_and_face_masks():
    n = 7
    v, f = quad_grid(n)
    m = sj.plan(f, "kobbelt", 1).matrix()
    at = lambda i, j: j * n + i  # noqa: E731
    mask = [-1 / 16, 9 / 16, 9 / 16, -1 / 16]
    e = edge_id(f, at(3, 3), at(4, 3))  # along x
    assert row(m, n * n + e) == pytest.approx(dict(zip([at(i, 3) for i in range(2, 6)], mask)))
    e = edge_id(f, at(3, 2), at(3, 3))  # along y
    assert row(m, n * n + e) == pytest.approx(dict(zip([at(3, j) for j in range(1, 5)], mask)))
    topo = sj.build_topology(sj.as_faces(f))
    face = int(np.nonzero((f == at(3, 3)).any(1) & (f == at(4, 4)).any(1))[0][0])
    w4 = {-1: -1, 0: 9, 1: 9, 2: -1}
    expected = {at(3 + di, 3 + dj): w4[di] * w4[dj] / 256 for di in w4 for dj in w4}
    assert row(m, n * n + topo.n_edges + face) == pytest.approx(expected, abs=1e-15)
    assert sorted(set(np.round(np.abs(list(expected.values())) * 256))) == [1, 9, 81]


@pytest.mark.parametrize("tension", [W, 0.1, 0.0])
@pytest.mark.parametrize("levels", [1, 2])
def test_regular_open_grid_is_the_tensor_product_of_the_4_point_curve(tension, levels):
    """On a rectangular grid, boundary and corners included, the scheme is exactly the tensor
    product of the open 4-point curve scheme with linear ghosts at both ends."""
    nx, ny = 5, 4
    v, f = quad_grid(nx, ny)
    p = sj.plan(f, "kobbelt", levels, tension=tension)
    sx, sy = np.eye(nx), np.eye(ny)
    for _ in range(levels):
        sx, sy = four_point_1d(len(sx), tension) @ sx, four_point_1d(len(sy), tension) @ sy
    reference = np.kron(sy, sx)  # vertex (i, j) at j nx + i, as quad_grid numbers them
    # The scheme reproduces the (linear) grid coordinates, which tells which reference row is which.
    uv = np.asarray(p(v[:, :2]))
    ruv = reference @ v[:, :2]
    d = np.linalg.norm(uv[:, None] - ruv[None], axis=-1)
    match = d.argmin(axis=1)
    assert d.min(axis=1).max() < 1e-12 and len(set(match.tolist())) == len(ruv) == p.n_out
    np.testing.assert_allclose(p.matrix().toarray(), reference[match], atol=1e-14)


def test_boundary_masks():
    n = 5
    v, f = quad_grid(n)
    m = sj.plan(f, "kobbelt", 1).matrix()
    at = lambda i, j: j * n + i  # noqa: E731
    rowe = lambda a, b: row(m, n * n + edge_id(f, a, b))  # noqa: E731
    # Along the boundary polygon: the 4-point rule.
    assert rowe(at(1, 0), at(2, 0)) == pytest.approx({at(0, 0): -W, at(1, 0): 0.5 + W, at(2, 0): 0.5 + W, at(3, 0): -W})
    # Next to a corner (one face): ghost 2 p0 - p1, the end rule (7, 10, -1)/16.
    assert rowe(at(0, 0), at(1, 0)) == pytest.approx({at(0, 0): 7 / 16, at(1, 0): 10 / 16, at(2, 0): -1 / 16})
    # Interior edge leaving the boundary: the same end rule along the edge.
    assert rowe(at(2, 0), at(2, 1)) == pytest.approx({at(2, 0): 7 / 16, at(2, 1): 10 / 16, at(2, 2): -1 / 16})
    # The boundary curve depends on boundary vertices only.
    topo = sj.build_topology(sj.as_faces(f))
    for e in np.nonzero(topo.boundary_edge)[0]:
        assert all(topo.boundary_vertex[k] for k in row(m, n * n + e))


def test_concave_boundary_vertex_is_smooth_and_tagged_corner_ends_the_curve():
    """An L-shaped grid: the concave corner (three faces) stays on the boundary curve; tagging it
    as a corner ends the curve there (a ghost point beyond it)."""
    v, f = quad_grid(4)
    lower_left = f[:, 0]
    f = f[(lower_left % 4 == 0) | (lower_left // 4 == 0)]  # drop the quads at (i >= 1, j >= 1)
    concave = 5  # vertex (1, 1)
    topo = sj.build_topology(sj.as_faces(f))
    assert topo.boundary_vertex[concave] and topo.vertex_n_faces[concave] == 3
    e = edge_id(f, concave, 6)  # boundary edge (1, 1) - (2, 1): beyond lie (1, 2) and (3, 1)
    m = sj.plan(f, "kobbelt", 1, n_vertices=16).matrix()
    assert row(m, 16 + e) == pytest.approx({9: -W, concave: 0.5 + W, 6: 0.5 + W, 7: -W})
    # An interior edge between two boundary vertices: ghosts at both ends, the midpoint.
    assert row(m, 16 + edge_id(f, 1, concave)) == pytest.approx({1: 0.5, concave: 0.5})
    m = sj.plan(f, "kobbelt", 1, n_vertices=16, corners=[concave]).matrix()
    assert row(m, 16 + e) == pytest.approx({concave: 0.5 - W, 6: 0.5 + 2 * W, 7: -W})


# ---------------------------------------------------------------- extraordinary vertices


@pytest.mark.parametrize("n", [3, 4, 5, 6, 8])
def test_virtual_vertex_weights(n):
    for k in range(n):
        wa, wc = virtual_vertex_weights(n, k)
        assert wa.sum() + wc.sum() == pytest.approx(1.0)
        # symmetric about the edge k
        np.testing.assert_allclose(wa, np.roll(wa[::-1], 2 * k + 1), atol=1e-15)
        np.testing.assert_allclose(wc, np.roll(wc[::-1], 2 * k), atol=1e-15)
        if n == 4:  # the real opposite neighbour
            np.testing.assert_allclose(wa, np.eye(4)[(k + 2) % 4], atol=1e-15)
            np.testing.assert_allclose(wc, 0, atol=1e-15)
    assert diagonal_weight(W) == pytest.approx(1 / 5)  # omega / (4 + omega) with omega = 16 w


@pytest.mark.parametrize("n", [3, 5, 6])
@pytest.mark.parametrize("tension", [W, 0.1])
def test_extraordinary_edge_and_face_points(n, tension):
    """Edge points next to a valence-n vertex use the virtual vertex; face points average the two
    directions of the quad. Both checked against an independent transcription of the rules."""
    disk = Disk(n)
    f, nv = disk.faces, len(disk.index)
    idx = lambda s, i, j: disk.index[disk.key(s, i, j)]  # noqa: E731
    m = sj.plan(f, "kobbelt", 1, tension=tension).matrix().toarray()
    w, lam = tension, 4 * tension / (1 + 4 * tension)
    centre = idx(0, 0, 0)
    a = [idx(s, 1, 0) for s in range(n)]  # edge neighbours
    c = [idx(s, 1, 1) for s in range(n)]  # diagonal c_s in face (s, 0, 0), between a_s and a_{s-1}

    def vec(*pairs):
        out = np.zeros(nv)
        for k, x in pairs:
            out[k] += x
        return out

    def edge_row(x, y):
        return m[nv + edge_id(f, x, y)]

    for s in range(n):
        virtual = (
            vec(*[(a[t], 4 / n) for t in range(n)])
            - vec((a[s - 1], 1), (a[s], 1), (a[(s + 1) % n], 1))
            + vec(*[(c[(s + d) % n], lam) for d in (-1, 0, 1, 2)])
            - vec(*[(c[t], 4 * lam / n) for t in range(n)])
        )
        expected = (0.5 + w) * vec((centre, 1), (a[s], 1)) - w * (virtual + vec((idx(s, 2, 0), 1)))
        np.testing.assert_allclose(edge_row(centre, a[s]), expected, atol=1e-15)

    for s in range(n):
        # Face (s, 0, 0) = (centre, a_s, c_s, a_{s-1}); edge points beyond each of its edges.
        d1 = (0.5 + w) * (edge_row(centre, a[s]) + edge_row(c[s], a[s - 1])) - w * (
            edge_row(a[(s + 1) % n], c[(s + 1) % n]) + edge_row(idx(s, 1, 2), idx(s, 0, 2))
        )
        d2 = (0.5 + w) * (edge_row(a[s], c[s]) + edge_row(a[s - 1], centre)) - w * (
            edge_row(idx(s, 2, 0), idx(s, 2, 1)) + edge_row(c[s - 1], a[s - 2])
        )
        face = int(np.nonzero((f == centre).any(1) & (f == c[s]).any(1))[0][0])
        np.testing.assert_allclose(m[nv + sj.build_topology(sj.as_faces(f)).n_edges + face], (d1 + d2) / 2, atol=1e-15)
        if n != 4:
            assert np.abs(d1 - d2).max() > 1e-4  # the two directions really differ here


# ---------------------------------------------------------------- invariants


@pytest.mark.parametrize("name", sorted(ZOO))
def test_interpolates_counts_and_faces(name):
    v, f = ZOO[name]
    topo = sj.build_topology(sj.as_faces(f))
    euler = len(v) - topo.n_edges + len(f)
    p = sj.plan(f, "kobbelt", 2)
    levels = [v, np.asarray(sj.plan(f, "kobbelt", 1)(v)), np.asarray(p(v))]
    n = len(v)
    for k in (1, 2):
        t = sj.build_topology(sj.as_faces(p.faces_at(k - 1)))
        assert p.faces_at(k).shape == (len(f) * 4**k, 4)
        np.testing.assert_array_equal(
            p.faces_at(k),
            np.stack([t.he_src, n + t.he_edge, n + t.n_edges + t.he_face, n + t.he_edge[t.he_prev]], 1),
        )
        n += t.n_edges + t.n_faces  # V + E + F
        child = sj.build_topology(sj.as_faces(p.faces_at(k)))
        assert child.n_vertices == n == len(levels[k]) and n - child.n_edges + child.n_faces == euler
        # Every vertex of the level before is interpolated, in its place.
        np.testing.assert_array_equal(levels[k][: len(levels[k - 1])], levels[k - 1])


@pytest.mark.parametrize("name", ["grid", "disk5"])
def test_planar_input_stays_planar(name):
    v, f = ZOO[name]
    v = v.copy()
    v[:, 2] = 0.0
    rot = np.linalg.qr(np.random.default_rng(3).standard_normal((3, 3)))[0]
    out = np.asarray(sj.plan(f, "kobbelt", 3)(v @ rot.T)) @ rot
    np.testing.assert_allclose(out[:, 2], 0.0, atol=1e-13)


def test_symmetric_mesh_gives_symmetric_surface():
    """The cube's symmetry group maps the refined cube onto itself."""
    v, f = quad_cube()
    out = np.asarray(sj.plan(f, "kobbelt", 2)(v))
    for flip in (np.diag([-1, 1, 1]), np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1]])):
        d = np.linalg.norm((out @ flip)[:, None] - out[None], axis=-1)
        assert d.min(axis=1).max() < 1e-12


def test_tension_zero_is_the_bilinear_split():
    v, f = ZOO["disk5"]
    p = sj.plan(f, "kobbelt", 1, tension=0.0)
    topo = sj.build_topology(sj.as_faces(f))
    out = np.asarray(p(v))
    np.testing.assert_allclose(out[len(v) : len(v) + topo.n_edges], v[topo.edges].mean(axis=1), atol=1e-15)
    np.testing.assert_allclose(out[len(v) + topo.n_edges :], v[f].mean(axis=1), atol=1e-15)


# ---------------------------------------------------------------- creases and non-manifold input


def test_sharp_crease_is_a_4_point_curve():
    """A sharp chain through an extraordinary vertex, boundary to boundary (its ends have three
    sharp edges: corners), becomes the open 4-point curve of the chain; the net is cut along it."""
    disk = Disk(5)
    v, f = disk.vertices, disk.faces
    idx = lambda s, i: disk.index[disk.key(s, i, 0)]  # noqa: E731
    chain = [idx(0, 3), idx(0, 2), idx(0, 1), idx(0, 0), idx(2, 1), idx(2, 2), idx(2, 3)]
    p = sj.plan(f, "kobbelt", 2, creases=list(zip(chain[:-1], chain[1:])))
    out = np.asarray(p(v))
    ref = four_point_1d(13) @ four_point_1d(7) @ v[chain]
    d = np.linalg.norm(ref[:, None] - out[None], axis=-1)
    assert d.min(axis=1).max() < 1e-12
    smooth = np.asarray(sj.plan(f, "kobbelt", 2)(v))
    assert np.linalg.norm(ref[:, None] - smooth[None], axis=-1).min(axis=1).max() > 1e-3
    # Off the chain, edges ending on it use the ghost 2 p - q, as at a boundary.
    e = edge_id(f, idx(0, 0), idx(1, 1))
    assert row(p.matrix(), len(v) + e) == pytest.approx({idx(0, 0): 7 / 16, idx(1, 1): 10 / 16, idx(1, 2): -1 / 16})


def test_nonmanifold_vertex_is_a_corner():
    """Two squares meeting at vertex 0 only: every vertex is a corner (one face, or non-manifold),
    so the first step is the bilinear split (all curves have ghost ends on both sides)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [-1, 0, 0.2], [-1, -1, 0.5], [0, -1, 0.2]], float)
    f = np.array([[0, 1, 2, 3], [0, 4, 5, 6]])
    with pytest.warns(sj.errors.NonManifoldVertexWarning, match=r"\[0\]"):
        p = sj.plan(f, "kobbelt", 2)
    topo = sj.build_topology(sj.as_faces(f))
    with pytest.warns(sj.errors.NonManifoldVertexWarning):
        one = np.asarray(sj.plan(f, "kobbelt", 1)(v))
    np.testing.assert_allclose(one[7 : 7 + topo.n_edges], v[topo.edges].mean(axis=1), atol=1e-15)
    np.testing.assert_allclose(one[7 + topo.n_edges :], v[f].mean(axis=1), atol=1e-15)
    out = np.asarray(p(v))
    np.testing.assert_allclose(out[: len(one)], one, atol=1e-15)
    np.testing.assert_allclose(out[np.abs(out[:, 0]) + np.abs(out[:, 1]) < 1e-15], v[:1])


# ---------------------------------------------------------------- gradients and errors


@pytest.mark.parametrize("evaluation", ["levels", "factorised"])
def test_gradients_match_finite_differences(evaluation):
    v, f = quad_cube()
    p = sj.plan(f, "kobbelt", 2, evaluation=evaluation)
    target = np.random.default_rng(1).standard_normal((p.n_out, 3))

    def loss(cage):
        fine = p(cage)
        return jnp.sum(jnp.sin(fine) * target) + jnp.sum(fine**4)

    check_grads(loss, (jnp.asarray(v),), order=1, modes=["rev"], atol=1e-6, rtol=1e-6)
    g = np.asarray(jax.grad(lambda c: jnp.sum(p(c) * target))(jnp.asarray(v)))
    np.testing.assert_allclose(g, p.matrix().T @ target, atol=1e-12)


def test_errors():
    _, f = quad_grid(4)
    with pytest.raises(sj.errors.FaceArityError, match=r"'kobbelt' takes faces with 4 corners, but face 1 has 3"):
        sj.plan([[0, 1, 2, 3], [0, 3, 4]], "kobbelt", 1)
    for bad in (-0.1, np.nan, np.inf, "high"):
        with pytest.raises(sj.errors.OptionError, match="tension"):
            sj.plan(f, "kobbelt", 1, tension=bad)
    with pytest.raises(sj.errors.OptionError, match=r"'kobbelt' takes only infinitely sharp creases .* edge \(5, 6\)"):
        sj.plan(f, "kobbelt", 1, creases=[[5, 6]], crease_sharpness=[0.5])
    with pytest.raises(sj.errors.OptionError, match="kobbelt"):
        sj.plan(f, "kobbelt", 1, beta="loop")


# ---------------------------------------------------------------- learnable tension


def _learn_meshes():
    """Extraordinary vertices (closed and open), boundaries with a tagged corner, and a sharp
    crease through a valence-5 vertex ending inside the net (a dart end)."""
    disk = Disk(5)
    chain = [disk.index[disk.key(s, i, 0)] for s, i in ((0, 2), (0, 1), (0, 0), (2, 1))]
    return {
        "cube": (*quad_cube(), {}),
        "disk3": (*ZOO["disk3"], {}),
        "open_grid_corner": (*ZOO["grid"], {"corners": [7]}),
        "creased_disk5": (disk.vertices, disk.faces, {"creases": list(zip(chain[:-1], chain[1:]))}),
    }


LEARN = _learn_meshes()


@pytest.mark.parametrize("levels", [1, 2, 3])
@pytest.mark.parametrize("name", sorted(LEARN))
def test_learnable_tension_is_the_fixed_tension_plan(name, levels):
    """The exact split of each level into ``f_k(w) M_k`` gives the fixed-tension plan at every
    ``w`` (far outside the build value too); the map is really not affine in ``w``."""
    v, f, options = LEARN[name]
    p = sj.plan(f, "kobbelt", levels, learnable_tension=True, **options)
    assert p.params["tension"].shape == (1,) and float(p.params["tension"][0]) == W
    np.testing.assert_allclose(np.asarray(p(v)), np.asarray(sj.plan(f, "kobbelt", levels, **options)(v)), atol=1e-13)
    for w in (W, 0.0, 0.1, 0.03, 2.0):
        fixed = sj.plan(f, "kobbelt", levels, tension=w, **options)
        ref = np.asarray(fixed(v))
        np.testing.assert_allclose(np.asarray(p(v, tension=jnp.array([w]))), ref, atol=1e-12 * (1 + np.abs(ref).max()))
        np.testing.assert_allclose(p.matrix(tension=[w]).toarray(), fixed.matrix().toarray(), atol=1e-12)
    m0, m1, m = (p.matrix(tension=[w]) for w in (0.0, 1.0, 0.1))
    assert abs(m - m0 - 0.1 * (m1 - m0)).max() > 1e-3


def test_learnable_tension_terms():
    """One term per basis function of ``w``, on the child rows only; the split is symbolic (at
    ``w = 0`` the map is the bilinear split, held by the level map alone)."""
    v, f, _ = LEARN["disk3"]
    p = sj.plan(f, "kobbelt", 1, learnable_tension=True)
    (level,) = p.level_maps
    assert [(t.name, t.basis) for t in level.terms] == [("tension", b) for b in ("x", "x^2", "x^2/(1+4x)")]
    assert (p.matrix(tension=[0.0]) != sj.plan(f, "kobbelt", 1, tension=0.0).matrix()).nnz == 0
    for t in level.terms:
        assert t.stencil.to_scipy()[: len(v)].nnz == 0  # old vertices are kept


def test_learnable_tension_float32(x64_off):
    v, f, options = LEARN["creased_disk5"]
    v = v.astype(np.float32)
    p = sj.plan(f, "kobbelt", 2, learnable_tension=True, **options)
    assert p.params["tension"].dtype == jnp.float32
    for w in (W, 0.1):
        ref = np.asarray(sj.plan(f, "kobbelt", 2, tension=w, **options)(v))
        got = np.asarray(p(v, tension=jnp.array([w], jnp.float32)))
        np.testing.assert_allclose(got, ref, atol=2e-6 * (1 + np.abs(ref).max()))


@pytest.mark.parametrize("name", ["cube", "creased_disk5"])
def test_gradient_with_respect_to_tension_matches_central_differences(name):
    v, f, options = LEARN[name]
    p = sj.plan(f, "kobbelt", 2, learnable_tension=True, **options)
    target = np.random.default_rng(4).standard_normal((p.n_out, 3))

    def loss(t):
        return jnp.sum(jnp.sin(p(jnp.asarray(v), tension=t)) * target)

    for w in (W, 0.1, 0.0):
        h = 1e-5
        fd = (float(loss(jnp.array([w + h]))) - float(loss(jnp.array([w - h])))) / (2 * h)
        g = float(jax.grad(loss)(jnp.array([w]))[0])
        assert abs(fd) > 1e-2
        assert g == pytest.approx(fd, rel=1e-7, abs=1e-9)
    # second derivatives through the rational basis once (the central differences check the first)
    check_grads(loss, (jnp.array([0.07]),), order=2 if name == "creased_disk5" else 1, modes=["rev"])


def test_learnable_tension_through_files_pickles_and_stacks(tmp_path):
    import pickle

    v, f, options = LEARN["creased_disk5"]
    p = sj.plan(f, "kobbelt", 2, learnable_tension=True, **options)
    sj.save_plan(tmp_path / "k.npz", p)
    with np.load(tmp_path / "k.npz", allow_pickle=False) as data:
        assert '"x^2/(1+4x)"' in str(data["structure"])  # the basis is plain data
    t = jnp.array([0.1])
    for q in (sj.load_plan(tmp_path / "k.npz"), pickle.loads(pickle.dumps(p))):
        assert jax.tree_util.tree_structure(q) == jax.tree_util.tree_structure(p)
        np.testing.assert_array_equal(np.asarray(q(v, tension=t)), np.asarray(p(v, tension=t)))
        assert (q.matrix(tension=[0.1]) != p.matrix(tension=[0.1])).nnz == 0
    cv, cf = quad_cube()
    plans = [p, sj.plan(cf, "kobbelt", 2, learnable_tension=True)]
    stack = sj.stack_plans(plans)
    cages = np.zeros((2, stack.n_in, 3))
    cages[0, : len(v)], cages[1, : len(cv)] = v, cv
    tensions = jnp.array([[0.1], [0.02]])
    out = np.asarray(stack(cages, tension=tensions))
    target = np.random.default_rng(5).standard_normal(out.shape)
    grad = np.asarray(jax.grad(lambda t: jnp.sum(jnp.sin(stack(cages, tension=t)) * target))(tensions))
    for i, (q, c) in enumerate(zip(plans, (v, cv))):
        np.testing.assert_allclose(out[i, : q.n_out], np.asarray(q(c, tension=tensions[i])), atol=1e-13)
        assert not out[i, q.n_out:].any()
        g = jax.grad(lambda t: jnp.sum(jnp.sin(q(c, tension=t)) * target[i, : q.n_out]))(tensions[i])
        assert abs(float(g[0])) > 1e-2
        np.testing.assert_allclose(grad[i], np.asarray(g), rtol=1e-10)


def test_learnable_tension_errors(tmp_path):
    _, f = quad_grid(4)
    with pytest.raises(sj.errors.OptionError, match="learnable_tension must be True or False, got 'yes'"):
        sj.plan(f, "kobbelt", 1, learnable_tension="yes")
    with pytest.raises(sj.errors.OptionError, match=r"\['tension'\] need evaluation='levels'"):
        sj.plan(f, "kobbelt", 1, learnable_tension=True, evaluation="factorised")
    p = sj.plan(f, "kobbelt", 1, learnable_tension=True)
    with pytest.raises(sj.errors.OptionError, match=r"tension must have shape \(1,\)"):
        p(np.zeros((16, 3)), tension=jnp.array([0.1, 0.2]))
    with pytest.raises(sj.errors.OptionError, match="build the plan with learnable_tension=True"):
        sj.plan(f, "kobbelt", 1)(np.zeros((16, 3)), tension=jnp.array([0.1]))
    # a plan file naming a basis this version does not know
    from subdiv_jax.level_maps import ParameterMap

    with pytest.raises(ValueError, match=r"unknown parameter basis 'x\^3'"):
        ParameterMap(stencil=p.level_maps[0].terms[0].stencil, index=None, name="tension", basis="x^3")
    sj.save_plan(tmp_path / "k.npz", p)
    with np.load(tmp_path / "k.npz") as data:
        members = {k: data[k] for k in data.files}
    members["structure"] = np.asarray(str(members["structure"]).replace('"x^2"', '"x^3"'))
    np.savez(tmp_path / "future.npz", **members)
    with pytest.raises(sj.errors.MeshFileError, match=r"not a plan this version reads \(unknown parameter basis 'x\^3'"):
        sj.load_plan(tmp_path / "future.npz")
