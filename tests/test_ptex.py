"""Ptex atlas (subdiv_jax.ptex): adjacency across ptex edges, walking footpoints, the ptex
location of refined faces.

References: the evaluator (the limit surface must be the same point, with the same derivatives
carried by the edge maps, on both sides of every shared edge); the limit masks of
``sj.plan(..., limit=True)`` at the dyadic corners of refined faces; plane geometry on flat
regular grids, where the limit surface is an affine image of the lattice.
"""

from __future__ import annotations

from functools import cache, partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from conftest import CUBE_F, CUBE_V, grid, padded_queries, valence_3_and_8

import subdiv_jax as sj
from subdiv_jax.errors import FaceArityError, OptionError, ParameterError
from subdiv_jax.ptex import QUAD_CORNERS, TRI_CORNERS, level_to_ptex, ptex_adjacency, to_ptex, walk

CC, LOOP = "catmull_clark", "loop"
RNG = np.random.default_rng(7)


def quad_grid(n=5, flat=False, turn_seed=None):
    """An open ``n x n`` vertex grid of quads in the unit square; ``turn_seed`` starts each face
    at a random corner (so the ptex frames turn from face to face)."""
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    z = np.zeros_like(xs) if flat else 0.1 * np.sin(3 * xs) * np.cos(2 * ys)
    v = np.stack([xs, ys, z], -1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    f = np.stack([i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]], -1).reshape(-1, 4)
    return v, _turned(f, turn_seed)


def tri_grid(n=7, turn_seed=None):
    """A flat regular triangle grid (valence 6 inside) in the unit square."""
    v, f = grid(n)
    return v, _turned(f, turn_seed)


def _turned(f, seed):
    if seed is None:
        return f
    shift = np.random.default_rng(seed).integers(0, f.shape[1], len(f))
    k = f.shape[1]
    return f[np.arange(len(f))[:, None], (np.arange(k) + shift[:, None]) % k]


def prism(open_side=False):
    """A pentagonal prism, one side split into two triangles: quads, triangles and pentagons
    meet (n-gon sub-faces next to quads, half edges). ``open_side`` drops another side quad,
    so the boundary runs along a pentagon, quads and a triangle."""
    t = 2 * np.pi * np.arange(5) / 5
    ring = np.stack([np.cos(t), np.sin(t)], 1)
    v = np.concatenate([np.c_[ring, -0.6 * np.ones(5)], np.c_[0.8 * ring, 0.7 * np.ones(5)]])
    v = v + 0.05 * np.random.default_rng(2).standard_normal(v.shape)
    f = [[4, 3, 2, 1, 0], [5, 6, 7, 8, 9], [0, 1, 6], [0, 6, 5]]
    f += [[i, i + 1, i + 6, i + 5] for i in range(1, 4)]
    if not open_side:
        f.append([4, 0, 5, 9])
    return v, f


def _icosahedron():
    m = trimesh.creation.icosahedron()
    return np.asarray(m.vertices), np.asarray(m.faces)


def _bumpy(v, scale=0.04, seed=3):
    return v + scale * np.random.default_rng(seed).standard_normal(np.shape(v))


MESHES = {
    (LOOP, "icosahedron"): _icosahedron,
    (LOOP, "valence_3_and_8"): valence_3_and_8,
    (LOOP, "grid"): lambda: grid(5, bumpy=True),
    (CC, "cube"): lambda: (CUBE_V, CUBE_F),
    (CC, "prism"): prism,
    (CC, "open_prism"): lambda: prism(open_side=True),
    (CC, "triangles"): valence_3_and_8,  # every face a 3-gon: three sub-faces each
    (CC, "grid"): quad_grid,
}
CLOSED = [(LOOP, "icosahedron"), (LOOP, "valence_3_and_8"), (CC, "cube"), (CC, "prism"), (CC, "triangles")]
ALL = sorted(MESHES)


def _id(x):
    return "-".join(x)


@cache
def _evaluator(key, dtype=None):
    """The evaluator of ``MESHES[key]``, built once for the file (its patch table, and the
    programs compiled for it, are shared by the tests of that mesh)."""
    scheme, _ = key
    return sj.evaluator(MESHES[key]()[1], scheme, dtype=dtype)


@cache
def _adjacency(key):
    scheme, _ = key
    return ptex_adjacency(MESHES[key]()[1], scheme)


@pytest.fixture(autouse=True, scope="module")
def _builders_freed():
    yield
    for builder in (_evaluator, _adjacency, _flat):
        builder.cache_clear()


# The evaluator is the reference here, not the code under test: every evaluation in this file
# is one program per evaluator, ``ev.derivatives`` at one query count (conftest's
# padded_queries) with float64 parameters (float32 ones are exact in float64, and a float64
# cage is evaluated in float64 either way), positions taken from it.
PADDED = (4096,)


def _derivatives_at(ev, cage, fid, uv):
    """``ev.derivatives(cage, fid, uv)`` through ``padded_queries``, as numpy arrays."""
    m, fid, uv = padded_queries(np.asarray(fid), np.asarray(uv, dtype=np.float64), PADDED)
    return tuple(np.asarray(z)[:m] for z in ev.derivatives(cage, fid, uv))


def _at(ev, cage, fid, uv):
    """The limit positions ``ev(cage, fid, uv)`` (from :func:`_derivatives_at`'s program)."""
    return _derivatives_at(ev, cage, fid, uv)[0]


def _domain(scheme):
    return QUAD_CORNERS if scheme == CC else TRI_CORNERS


def _edge_points(scheme, edge, t):
    c = _domain(scheme)
    a, b = c[edge], c[(edge + 1) % len(c)]
    return a + t[:, None] * (b - a)


def _position_on_edge(scheme, edge, uv):
    """Position ``t`` along ``edge`` of a point ``uv`` on it, and its distance from the edge line."""
    u, v = uv[:, 0], uv[:, 1]
    if scheme == CC:
        t = np.choose(edge, [u, v, 1 - u, 1 - v])
        off = np.choose(edge, [v, 1 - u, 1 - v, u])
    else:
        t = np.choose(edge, [u, v, 1 - v])
        off = np.choose(edge, [v, 1 - u - v, u])
    return t, off


def _apply(a, uv):
    return np.einsum("nij,nj->ni", a[:, :, :2], uv) + a[:, :, 2]


def _shared_halves(adj):
    nb = np.asarray(adj.neighbor)
    p, e, k = np.nonzero(nb >= 0)
    return p, e, k, nb[p, e, k], np.asarray(adj.neighbor_edge)[p, e, k], np.asarray(adj.affine)[p, e, k]


def _uniform_in_domain(scheme, m, rng):
    uv = rng.random((m, 2))
    if scheme == LOOP:
        flip = uv.sum(1) > 1
        uv[flip] = 1 - uv[flip]
    return uv


# --- adjacency -----------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ALL, ids=_id)
def test_adjacency_is_symmetric_and_maps_edges_onto_edges(key):
    scheme, _ = key
    v, f = MESHES[key]()
    adj = _adjacency(key)
    ev = _evaluator(key)
    n_e = 4 if scheme == CC else 3
    assert adj.neighbor.shape == (ev.n_ptex, n_e, 2) and adj.affine.shape == (ev.n_ptex, n_e, 2, 2, 3)
    p, e, k, q, qe, a = _shared_halves(adj)
    for t in (k / 2, k / 2 + 0.2, (k + 1) / 2):  # ends and an inner point of each half
        x = _edge_points(scheme, e, t)
        y = _apply(a, x)
        t2, off = _position_on_edge(scheme, qe, y)
        np.testing.assert_allclose(off, 0, atol=1e-14)
        assert np.all((t2 > -1e-14) & (t2 < 1 + 1e-14))
    # The neighbour's half that holds this half's middle points back here, by the inverse map.
    mid, _ = _position_on_edge(scheme, qe, _apply(a, _edge_points(scheme, e, k / 2 + 0.25)))
    back = (mid >= 0.5).astype(int)
    nb, nbe = np.asarray(adj.neighbor), np.asarray(adj.neighbor_edge)
    np.testing.assert_array_equal(nb[q, qe, back], p)
    np.testing.assert_array_equal(nbe[q, qe, back], e)
    b = np.asarray(adj.affine)[q, qe, back]
    lin = b[:, :, :2] @ a[:, :, :2]
    np.testing.assert_allclose(lin, np.broadcast_to(np.eye(2), lin.shape), atol=1e-14)
    np.testing.assert_allclose(_apply(b, a[:, :, 2]), 0, atol=1e-14)
    # The map unfolds: this face's inside goes outside the neighbour.
    inside = _apply(a, np.full((len(p), 2), 0.25))
    _, off = _position_on_edge(scheme, qe, inside)
    assert np.all(off < 0)
    # Boundary halves: exactly the halves on boundary half-edges.
    topo = sj.build_topology(sj.as_faces(f))
    n_boundary = 2 * int(topo.boundary_edge.sum())  # two halves of each (quad ptex) edge side
    if scheme == CC:
        n_boundary = 2 * int(np.sum(np.where(topo.faces.sizes[topo.he_face] == 4, 1, 2)[topo.he_twin < 0]))
    assert int(np.sum(np.asarray(adj.neighbor) < 0)) == n_boundary


@pytest.mark.parametrize("key", ALL, ids=_id)
def test_limit_surface_agrees_across_every_shared_edge(key):
    """Same 3D point on both sides, and the derivative along any direction ``w`` here equals
    the neighbour's along ``A_lin w`` (the maps are the surface's own charts where it is C1)."""
    scheme, _ = key
    v, f = MESHES[key]()
    cage = _bumpy(v)
    adj = _adjacency(key)
    ev = _evaluator(key)
    p, e, k, q, qe, a = _shared_halves(adj)
    t = k / 2 + RNG.uniform(0.02, 0.48, len(k))
    x = _edge_points(scheme, e, t)
    y = np.clip(_apply(a, x), 0, 1)
    if scheme == LOOP:
        y = y / np.maximum(y.sum(1, keepdims=True), 1)
    here, du, dv = _derivatives_at(ev, cage, p, x)
    there, du2, dv2 = _derivatives_at(ev, cage, q, y)
    size = np.ptp(cage, axis=0).max()
    np.testing.assert_allclose(here, there, atol=1e-10 * size)
    w = RNG.standard_normal((len(p), 2))
    w2 = np.einsum("nij,nj->ni", a[:, :, :2], w)
    d_here = du * w[:, :1] + dv * w[:, 1:]
    d_there = du2 * w2[:, :1] + dv2 * w2[:, 1:]
    np.testing.assert_allclose(d_here, d_there, atol=1e-8 * size)


def test_quad_next_to_an_n_gon_meets_two_sub_faces():
    adj = _adjacency((CC, "prism"))
    ev = _evaluator((CC, "prism"))
    side = 4  # face [1, 2, 7, 6]: edge 0 runs 1 -> 2 along the bottom pentagon (face 0)
    p = int(ev.ptex_offsets[side])
    halves = np.asarray(adj.neighbor)[p, 0]
    # Pentagon [4, 3, 2, 1, 0]: half-edge 2 -> 1 is corner 2; near 1 is sub-face 3, near 2 sub-face 2.
    np.testing.assert_array_equal(halves, [int(ev.ptex_offsets[0]) + 3, int(ev.ptex_offsets[0]) + 2])
    np.testing.assert_array_equal(np.asarray(adj.neighbor_edge)[p, 0], [3, 0])
    scale = np.abs(np.linalg.det(np.asarray(adj.affine)[p, 0, :, :, :2]))
    np.testing.assert_allclose(scale, 4.0)  # a quarter of the quad is one sub-face: lengths double


def test_adjacency_rejects_bad_input():
    with pytest.raises(OptionError, match="not 'butterfly'"):
        ptex_adjacency(CUBE_F, "butterfly")
    with pytest.raises(FaceArityError, match="face 0 has 4"):
        ptex_adjacency(CUBE_F, LOOP)


# --- walking -------------------------------------------------------------------------------------

walk_jit = jax.jit(partial(walk, return_step=True))
walk_64 = jax.jit(partial(walk, max_crossings=64))


def _starts(scheme, ev, m, rng, dtype=np.float64):
    fid = rng.integers(0, ev.n_ptex, m)
    return fid, _uniform_in_domain(scheme, m, rng).astype(dtype)


@pytest.mark.parametrize("key", CLOSED, ids=_id)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_long_step_lands_where_small_steps_land(key, dtype):
    scheme, _ = key
    v, f = MESHES[key]()
    cage = _bumpy(v)
    adj = _adjacency(key)
    ev = _evaluator(key, None if dtype == np.float64 else dtype)  # float64: the default
    rng = np.random.default_rng(11)
    fid, uv = _starts(scheme, ev, 200, rng, dtype)
    fid = fid.astype(np.int32)  # the ids the walk returns: one walk program for all the calls below
    delta = (rng.standard_normal((200, 2)) * 1.2).astype(dtype)
    f_long, uv_long, step_long = walk_jit(adj, fid, uv, delta)
    f_cur, uv_cur, piece = jnp.asarray(fid), jnp.asarray(uv), jnp.asarray(delta / 7)
    for _ in range(7):
        f_cur, uv_cur, piece = walk_jit(adj, f_cur, uv_cur, piece)
    assert uv_long.dtype == dtype and np.all(np.isfinite(np.asarray(uv_long)))
    moved = np.mean(np.asarray(f_long) != fid)
    assert moved > 0.8  # the steps cross faces (several, for most)
    far = _at(ev, cage, np.asarray(f_long), np.asarray(uv_long))
    near = _at(ev, cage, np.asarray(f_cur), np.asarray(uv_cur))
    tol = 1e-9 if dtype == np.float64 else 2e-4
    np.testing.assert_allclose(far, near, atol=tol)
    np.testing.assert_allclose(np.asarray(step_long), 7 * np.asarray(piece), atol=tol, rtol=tol)
    # Walking the step back returns to the start.
    f_back, uv_back, _ = walk_jit(adj, f_long, uv_long, -step_long)
    start = _at(ev, cage, fid, uv)
    np.testing.assert_allclose(_at(ev, cage, np.asarray(f_back), np.asarray(uv_back)), start, atol=tol)


FLAT = [
    (CC, lambda: quad_grid(7, flat=True, turn_seed=5)),
    (LOOP, lambda: tri_grid(8, turn_seed=6)),
]
FLAT_QUERIES = 400  # one count for the three flat-grid tests (they share compiled programs)


@cache
def _flat(scheme):
    """``(vertices, adjacency, evaluator)`` of the flat grid of ``scheme``, built once for the file."""
    v, f = dict(FLAT)[scheme]()
    adj = ptex_adjacency(f, scheme)
    # The square's corners as sharp corners: every level stays the lattice, the limit its image.
    square = np.nonzero(np.all((v[:, :2] == 0) | (v[:, :2] == 1), axis=1))[0]
    ev = sj.evaluator(f, scheme, corners=square, corner_sharpness=np.full(4, np.inf))
    return v, adj, ev


def _flat_setup(scheme, m, dtype, rng):
    v, adj, ev = _flat(scheme)
    fid, uv = _starts(scheme, ev, m, rng, dtype)
    p, du, dv = (z[:, :2] for z in _derivatives_at(ev, v, fid, uv))
    return v, adj, ev, fid, uv, p, np.stack([du, dv], -1)  # jac [M, 2 (x, y), 2 (u, v)]


@pytest.mark.parametrize("scheme", [CC, LOOP])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_walking_on_a_flat_regular_grid_is_translation(scheme, dtype):
    """On a flat regular grid the limit surface is the affine image of the lattice: a step
    ``delta`` in the start face moves the 3D point by ``J delta`` however many faces (with
    however turned frames) it crosses."""
    rng = np.random.default_rng(3)
    v, adj, ev, fid, uv, p, jac = _flat_setup(scheme, FLAT_QUERIES, dtype, rng)
    delta = rng.standard_normal((FLAT_QUERIES, 2)) * 2.0
    want = p + np.einsum("mij,mj->mi", jac, delta)
    keep = np.all((want > 0.02) & (want < 0.98), axis=1)  # the square is convex: the path stays in
    assert keep.sum() > 100
    # Every step is walked (one query count for the file's programs); the kept ones are checked.
    f_new, uv_new, _ = walk_jit(adj, fid, uv, delta.astype(dtype))
    f_new = np.asarray(f_new)
    assert np.mean(f_new[keep] != fid[keep]) > 0.8
    got = _at(ev, v, f_new, np.asarray(uv_new))[:, :2]
    np.testing.assert_allclose(got[keep], want[keep], atol=1e-12 if dtype == np.float64 else 1e-5)


@pytest.mark.parametrize("scheme", [CC, LOOP])
def test_walking_along_edges_is_translation_too(scheme):
    """Steps along an edge, exactly or leaning a hair out of the face or into it: they run along
    the edges (through vertices) and land where the translation says."""
    v, adj, ev = _flat(scheme)
    n_ptex = adj.neighbor.shape[0]
    rng = np.random.default_rng(5)
    n = FLAT_QUERIES // 3  # 133 steps of three kinds, and a zero step: FLAT_QUERIES queries
    fid = np.r_[np.repeat(rng.integers(0, n_ptex, n), 3), 0]
    uv = np.tile([[0.5, 0.0]], (len(fid), 1))  # the middle of edge 0 (v = 0)
    delta = np.stack([np.repeat(rng.uniform(-3, 3, n), 3), np.tile([0.0, 1e-200, -1e-200], n)], 1)
    delta = np.concatenate([delta, np.zeros((1, 2))])
    p, du, dv = (z[:, :2] for z in _derivatives_at(ev, v, fid, uv))
    want = p + du * delta[:, :1] + dv * delta[:, 1:]
    keep = np.all((want > 1e-9) & (want < 1 - 1e-9), axis=1)
    assert keep.sum() > 60
    # Every step is walked (one query count for the file's programs); the kept ones are checked.
    f_new, uv_new, _ = walk_jit(adj, fid, uv, delta)
    got = _at(ev, v, np.asarray(f_new), np.asarray(uv_new))[:, :2]
    np.testing.assert_allclose(got[keep], want[keep], atol=1e-12)


@pytest.mark.parametrize("scheme", [CC, LOOP])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_walk_stops_on_the_boundary(scheme, dtype):
    """A step that leaves the square stops where its line meets the boundary, on a boundary edge."""
    rng = np.random.default_rng(4)
    v, adj, ev, fid, uv, p, jac = _flat_setup(scheme, FLAT_QUERIES, dtype, rng)
    delta = rng.standard_normal((FLAT_QUERIES, 2)) * 4.0
    d3 = np.einsum("mij,mj->mi", jac, delta)
    end = p + d3
    out = ~np.all((end > 0) & (end < 1), axis=1)
    assert out.sum() > 100
    # Where the segment p + s d3, 0 <= s <= 1, leaves [0, 1]^2.
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d3 > 0, (1 - p) / d3, np.where(d3 < 0, -p / d3, np.inf)).min(axis=1)
    want = p + np.minimum(s, 1)[:, None] * d3
    # Up to 11 cells of 2 triangles: more than the default 16 crossings for some.
    f_new, uv_new = walk_64(adj, fid, uv, delta.astype(dtype))
    f_new, uv_new = np.asarray(f_new), np.asarray(uv_new)
    got = _at(ev, v, f_new, uv_new)[:, :2]
    tol = 1e-12 if dtype == np.float64 else 1e-5
    np.testing.assert_allclose(got, want, atol=tol)
    # The stopped points lie on an edge of their face that has no neighbour.
    n_e = 4 if scheme == CC else 3
    nb = np.asarray(adj.neighbor)
    on_boundary = np.zeros(out.sum(), dtype=bool)
    for e in range(n_e):
        t, off = _position_on_edge(scheme, np.full(out.sum(), e), uv_new[out].astype(np.float64))
        half = (t >= 0.5).astype(int)
        on_boundary |= (np.abs(off) < 10 * tol) & (nb[f_new[out], e, half] < 0)
    assert on_boundary.all()


@pytest.mark.parametrize("key", [(CC, "prism"), (LOOP, "icosahedron")], ids=_id)
def test_walk_degenerate_steps_give_no_nan(key):
    """Zero steps stay put; steps from corners and along edges stay finite and in the domain."""
    scheme, _ = key
    v, f = MESHES[key]()
    adj = _adjacency(key)
    n_ptex = adj.neighbor.shape[0]
    corners = _domain(scheme)
    m = n_ptex * len(corners)
    fid = np.repeat(np.arange(n_ptex), len(corners))
    uv = np.tile(corners, (n_ptex, 1))
    along = np.tile(np.roll(corners, -1, axis=0) - corners, (n_ptex, 1)) * 0.7
    for delta in (np.zeros((m, 2)), along, -along, np.tile([[1e-300, -1e-300]], (m, 1))):
        f_new, uv_new, step = walk_jit(adj, fid, uv, delta)
        uv_new = np.asarray(uv_new)
        assert np.all(np.isfinite(uv_new)) and np.all(np.isfinite(np.asarray(step)))
        assert np.all(uv_new >= 0) and np.all(uv_new <= 1)
        if scheme == LOOP:
            assert np.all(uv_new.sum(1) <= 1 + 1e-15)
        if not delta.any():
            np.testing.assert_array_equal(np.asarray(f_new), fid)
            np.testing.assert_array_equal(uv_new, uv)
    assert np.all(np.isfinite(np.asarray(_at(_evaluator(key), v, np.asarray(f_new), uv_new))))  # valid footpoints


def test_walk_under_vmap_and_with_few_crossings():
    v, f = quad_grid(7, flat=True)
    adj = ptex_adjacency(f, CC)
    fid = np.zeros((3, 5), dtype=np.int32)
    uv = np.full((3, 5, 2), 0.5)
    delta = np.tile([[4.0, 0.0]], (3, 5, 1))
    f_new, uv_new = jax.vmap(lambda a, b, c: walk(adj, a, b, c))(fid, uv, delta)
    np.testing.assert_array_equal(np.asarray(f_new), 4)  # faces 0 .. 5 along the bottom row
    np.testing.assert_allclose(np.asarray(uv_new), np.full((3, 5, 2), 0.5))
    f_two, uv_two = jax.jit(partial(walk, max_crossings=2))(adj, fid[0], uv[0], delta[0])
    np.testing.assert_array_equal(np.asarray(f_two), 2)  # two crossings, then up to the third edge
    np.testing.assert_allclose(np.asarray(uv_two), np.tile([[1.0, 0.5]], (5, 1)))


def test_walk_rejects_bad_input():
    adj = ptex_adjacency(CUBE_F, CC)
    with pytest.raises(ParameterError, match="face_ids"):
        walk(adj, np.zeros(3, int), np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ParameterError, match=r"face_ids\[1\] = 6 is not a ptex face"):
        walk(adj, np.array([0, 6]), np.zeros((2, 2)), np.zeros((2, 2)))


# --- refined faces -------------------------------------------------------------------------------

LEVELS = [
    (LOOP, "icosahedron", 2),
    (LOOP, "valence_3_and_8", 3),
    (LOOP, "grid", 2),
    (CC, "cube", 2),
    (CC, "prism", 1),
    (CC, "prism", 3),
    (CC, "open_prism", 2),
    (CC, "triangles", 2),
    (CC, "grid", 1),
]


@pytest.mark.parametrize("scheme,name,levels", LEVELS, ids=lambda x: str(x))
def test_refined_face_corners_are_their_vertices_limit_points(scheme, name, levels):
    v, f = MESHES[(scheme, name)]()
    cage = _bumpy(v)
    lv = level_to_ptex(f, scheme, levels)
    refined = sj.plan(f, scheme, levels).faces
    limit = np.asarray(sj.plan(f, scheme, levels, limit=True)(cage))
    n_c = refined.shape[1]
    assert lv.face_ids.shape == (len(refined),)
    corner_uv = _domain(scheme)
    faces = np.repeat(np.arange(len(refined)), n_c)
    fid, uv = jax.jit(to_ptex)(lv, faces, np.tile(corner_uv, (len(refined), 1)))
    got = _at(_evaluator((scheme, name)), cage, np.asarray(fid), np.asarray(uv))
    np.testing.assert_allclose(got, limit[refined.reshape(-1)], atol=1e-12)
    # A point inside a refined face lands inside its ptex face, at the matching place.
    inner = _uniform_in_domain(scheme, len(refined), RNG)
    fid, uv = to_ptex(lv, np.arange(len(refined)), inner)
    assert np.all(np.asarray(uv) > -1e-15) and np.all(np.asarray(uv) < 1 + 1e-15)
    # Each level quarters the area; a sub-face of an n-gon is a whole ptex face at level 1.
    depth = np.full(len(refined), levels)
    if scheme == CC:
        base = sj.as_faces(f)
        first = base.face_of_corner[np.arange(len(refined)) // 4 ** (levels - 1)]
        depth -= base.sizes[first] != 4
    area = np.abs(np.linalg.det(np.asarray(lv.affine)[:, :, :2]))
    np.testing.assert_allclose(area, 4.0**-depth)


def test_level_zero_and_bad_levels():
    lv = level_to_ptex(CUBE_F, CC, 0)
    np.testing.assert_array_equal(np.asarray(lv.face_ids), np.arange(6))
    with pytest.raises(OptionError, match="face 0 has 5 corners"):
        level_to_ptex(prism()[1], CC, 0)
    with pytest.raises(OptionError, match="levels must be"):
        level_to_ptex(CUBE_F, CC, -1)
