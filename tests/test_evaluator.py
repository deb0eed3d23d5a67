"""Limit-surface evaluation at parameters (subdiv_jax.evaluator): exact patches, ptex conventions,
derivatives, gradients.

References: OpenSubdiv 3.6's limit positions of the level-3 vertices (``tests/refs``,
``PrimvarRefiner::Limit``), evaluated here at the ptex parameters of those vertices; the limit
masks of ``sj.plan(..., limit=True)`` (subdiv_jax.limit) at deeper levels; the textbook bicubic
B-spline on regular grids; and finite differences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, bumpy_quad_grid, grid, padded_queries, valence_3_and_8
from jax.test_util import check_grads
from opensubdiv_refs import load, ref_faces, ref_files
from scipy.spatial import cKDTree

import subdiv_jax as sj
from subdiv_jax.errors import ParameterError
from subdiv_jax.evaluator import bicubic_basis, evaluator
from subdiv_jax.evaluator.stam import stam_tables

CC = "catmull_clark"


def quad_grid(n=7, seed=0):
    return bumpy_quad_grid(n, seed)


def mixed_mesh():
    """A closed triangle mesh with vertices of valence 3, 4 and 8: under Catmull-Clark every face
    is a 3-gon (three ptex sub-faces, face points of valence 3 after one level)."""
    v, f = valence_3_and_8()
    return v + 0.03 * np.random.default_rng(3).standard_normal(v.shape), f


def _diag(v):
    return float(np.linalg.norm(np.ptp(np.asarray(v), axis=0)))


def _limit_matrix(faces, scheme, levels, **options):
    return sj.plan(faces, scheme, levels, limit=True, **options).matrix()


REFS = [(CC, p) for p in ref_files("catmark")] + [("loop", p) for p in ref_files("loop")]

# The evaluator's programs are compiled per patch table, query count and order: evaluations
# whose count is not the point are padded to one count (conftest's padded_queries), so that the
# tests of a mesh (the cube, the mixed mesh, the fallback meshes) share them.
PADDED = (2048,)


def _at(ev, cage, fid, uv):
    """``ev(cage, fid, uv)`` through ``padded_queries``, as a numpy array."""
    m, fid, uv = padded_queries(np.asarray(fid), np.asarray(uv, dtype=np.float64), PADDED)
    return np.asarray(ev(cage, fid, uv))[:m]


def _derivatives_at(ev, cage, fid, uv):
    """``ev.derivatives(cage, fid, uv)`` through ``padded_queries``, as numpy arrays."""
    m, fid, uv = padded_queries(np.asarray(fid), np.asarray(uv, dtype=np.float64), PADDED)
    return tuple(np.asarray(x)[:m] for x in ev.derivatives(cage, fid, uv))


# --- exactness ---------------------------------------------------------------------------------


@pytest.mark.parametrize("scheme,path", REFS, ids=lambda x: getattr(x, "stem", x))
def test_matches_opensubdiv_limit_at_level_3_vertices(scheme, path):
    """Every level-3 vertex sits at a dyadic ptex parameter; the surface there is its limit
    point. Regular, extraordinary, boundary, crease, corner and semi-sharp shapes alike."""
    d = load(path)
    tags = {k: d[k] for k in ("creases", "crease_sharpness", "corners", "corner_sharpness") if k in d}
    # OpenSubdiv stores sharpness as float32 (2.8 - 2 = 0.79999995): ~1e-9 where a crease fades.
    tol = 1e-8 if "crease_sharpness" in tags and np.any(tags["crease_sharpness"] % 1) else 1e-13
    f0 = ref_faces(d["F0"])
    # The level-3 vertices are corners of faces two levels below the isolation level: exact at
    # any depth >= 2 (the fallback interpolates exact limit points at its corners).
    ev = evaluator(f0, scheme, boundary=d["boundary"], max_depth=3, **tags)
    fid, uv = ev.level_parameters(3)
    ours = sj.plan(f0, scheme, 3, boundary=d["boundary"], **tags).matrix() @ d["V0"]
    dist, perm = cKDTree(d["V3"]).query(ours)
    assert dist.max() < max(tol, 1e-9) * _diag(d["V0"])
    # A cage with unused vertices after the mesh's own: one compiled program for every shape.
    cage = np.zeros((512, 3))
    cage[: len(d["V0"])] = d["V0"]
    got = np.asarray(ev.stencil(fid, uv)(cage, uv))
    err = np.abs(got - d["limit"][perm]).max() / _diag(d["V0"])
    assert err < tol, err


def test_regular_face_is_the_bicubic_bspline_of_its_grid():
    v, f, i = quad_grid()
    ev = evaluator(f, CC)
    face = 2 * 6 + 3  # corners i[2,3], i[2,4], i[3,4], i[3,3]: a fully interior face
    uv = np.random.default_rng(1).random((40, 2))
    ctrl = np.stack([v[i[1 + y, 2 + x]] for y in range(4) for x in range(4)])
    want = np.asarray(bicubic_basis(jnp.asarray(uv))) @ ctrl
    np.testing.assert_allclose(np.asarray(ev(v, np.full(40, face), uv)), want, atol=1e-14)


def test_bicubic_basis_is_the_limit_of_catmull_clark_on_a_grid():
    """The basis itself against our stencils: limit masks of a regular grid at level 2."""
    v, f, i = quad_grid(8)
    lim = _limit_matrix(f, CC, 2)
    ev = evaluator(f, CC)
    fid, uv = ev.level_parameters(2)
    inner = np.isin(fid, [3 * 7 + 3])  # the level-2 vertices of one interior face
    ctrl = np.array([i[2 + y, 2 + x] for y in range(4) for x in range(4)])
    basis = np.asarray(bicubic_basis(jnp.asarray(uv[inner])))
    np.testing.assert_allclose(basis, lim[np.nonzero(inner)[0]][:, ctrl].toarray(), atol=1e-14)


@pytest.mark.parametrize("mesh", ["cube", "mixed"])
def test_extraordinary_patches_are_exact_at_level_5_vertices(mesh):
    """Stam's sub-patches at levels k = 0..3 (and the EV corners) against the limit masks of the
    level-5 vertices; Catmull-Clark valences 3, 4, 5, 8 (and face points of triangles)."""
    v, f = (CUBE_V, CUBE_F) if mesh == "cube" else mixed_mesh()
    lim = _limit_matrix(f, CC, 5)
    ev = evaluator(f, CC)
    fid, uv = ev.level_parameters(5)
    pick = np.random.default_rng(0).choice(len(fid), 1500, replace=False)
    got = _at(ev, v, fid[pick], uv[pick])
    np.testing.assert_allclose(got, lim[pick] @ v, atol=1e-13 * _diag(v))


def test_extended_subdivision_matrix_has_catmull_clark_spectrum():
    """A (2n + 8 square, read off our own plan on a canonical neighbourhood) has the eigenvalue
    1, then the subdominant pair lambda = (5 + cos(2pi/n) + cos(pi/n) sqrt(18 + 2 cos(2pi/n)))/16
    (Stam 1998); its limit row is the mask n/(n+5), 4/(n(n+5)), 1/(n(n+5))."""
    ev = evaluator(CUBE_F, CC)
    for n in (3, 4, 5, 6, 8, 11):
        tables = stam_tables(ev, n)
        w = 1.0 / (n * (n + 5))
        want = np.zeros(2 * n + 8)
        want[0] = n / (n + 5)
        want[1 : 2 * n + 1 : 2] = 4 * w
        want[2 : 2 * n + 1 : 2] = w
        np.testing.assert_allclose(tables.limit, want, atol=1e-13)
        mags = np.sort(np.abs(np.linalg.eigvals(tables.matrix)))[::-1]
        c = np.cos(2 * np.pi / n)
        lam = (5 + c + np.cos(np.pi / n) * np.sqrt(18 + 2 * c)) / 16
        np.testing.assert_allclose(mags[:3], [1, lam, lam], atol=1e-7)
        assert mags[3] < lam - 1e-3


def test_extraordinary_patch_is_continuous_across_sub_patch_boundaries():
    """Cube corner (valence 3) at (0, 0) of face 0: across the level boundary u = 2^-k and the
    boundaries v = 2^-k/2, u = 2^-k/2 between the three regular sub-patches of level k, the
    polynomials on both sides agree on the boundary, with their derivatives."""
    v, f = CUBE_V, CUBE_F
    ev = evaluator(f, CC)
    eps = 1e-9
    ids = np.zeros(5, dtype=np.int64)
    for k in (1, 3, 5):
        x = 2.0**-k
        r = np.linspace(0.1, 0.9, 5)
        lines = [
            (np.stack([np.full(5, x), r * x], 1), np.array([1.0, 0.0])),
            (np.stack([x / 2 + r * x / 2, np.full(5, x / 2)], 1), np.array([0.0, 1.0])),
            (np.stack([np.full(5, x / 2), x / 2 + r * x / 2], 1), np.array([1.0, 0.0])),
        ]
        for on, normal in lines:
            lo, hi = ev.stencil(ids, on - eps * normal), ev.stencil(ids, on + eps * normal)
            assert not np.array_equal(lo.affine, hi.affine)
            for p, q in zip(lo.derivatives(v, on), hi.derivatives(v, on)):
                np.testing.assert_allclose(np.asarray(p), np.asarray(q), atol=1e-11 * 2**k)


def test_extraordinary_vertex_is_its_limit_point_and_the_surface_converges_to_it():
    ev = evaluator(CUBE_F, CC)
    corner = CUBE_V[0]
    # Cube corner: valence 3, limit 3/8 v + 1/6 sum(edges) + 1/24 sum(diagonals) = 1/2 v.
    p0 = _at(ev, CUBE_V, [0], [[0.0, 0.0]])[0]
    np.testing.assert_allclose(p0, 0.5 * corner, atol=1e-15)
    r = 2.0 ** -np.arange(1, 40, 3)
    p = _at(ev, CUBE_V, np.zeros(len(r), int), np.stack([r, 0.5 * r], 1))
    d = np.linalg.norm(p - p0, axis=1)
    assert np.all(np.diff(d) < 0) and d[-1] < 1e-10


# --- boundaries, creases, the adaptive fallback -------------------------------------------


@pytest.mark.parametrize("boundary", ["edge_only", "edge_and_corner"])
def test_open_and_creased_meshes_are_exact_at_level_4_vertices(boundary):
    """Phantom-point patches (boundaries, an infinitely sharp crease, corners), irregular boundary
    vertices and a semi-sharp crease (adaptive refinement) against the level-4 limit masks."""
    v, f, i = quad_grid(6)
    creases = np.array([[i[2, x], i[2, x + 1]] for x in range(5)] + [[i[0, 3], i[1, 3]]])
    sharp = np.array([np.inf] * 5 + [1.5])
    opts = dict(boundary=boundary, creases=creases, crease_sharpness=sharp)
    lim = _limit_matrix(f, CC, 4, **opts)
    ev = evaluator(f, CC, max_depth=4, **opts)
    assert set(np.unique(ev._kind)) == {0, 2}
    fid, uv = ev.level_parameters(4)
    np.testing.assert_allclose(np.asarray(ev(v, fid, uv)), lim @ v, atol=1e-13)


def test_fallback_converges_with_depth_near_an_irregular_boundary_vertex():
    """A boundary vertex of valence 4 (an L-shaped grid's inner corner) is neither regular nor
    Stam's case: its faces are refined adaptively. The (bi)linear end face shrinks with the
    depth and the error against a deeper evaluation falls with it (measured: 1e-4, 1e-5, 1e-6
    of the mesh size at depths 8, 12, 16; below 1e-9 at the default depth 32)."""
    v, f, i = quad_grid(5)
    keep = ~((np.arange(16) // 4 >= 2) & (np.arange(16) % 4 >= 2))  # remove one quadrant
    f = f[keep]
    face = int(np.nonzero((f == i[2, 2]).any(axis=1))[0][0])
    rng = np.random.default_rng(2)
    uv = rng.random((300, 2)) * 2.0 ** -rng.integers(0, 30, (300, 1))
    ids = np.full(300, face)
    corner = int(np.nonzero(f[face] == i[2, 2])[0][0])  # turn uv so that (0, 0) is that vertex
    uv = [uv, np.stack([1 - uv[:, 1], uv[:, 0]], 1), 1 - uv, np.stack([uv[:, 1], 1 - uv[:, 0]], 1)][corner]
    n = len(v)  # the removed quadrant leaves unreferenced vertices
    ref = np.asarray(evaluator(f, CC, max_depth=50, n_vertices=n)(v, ids, uv))
    errs = [np.abs(np.asarray(evaluator(f, CC, max_depth=d, n_vertices=n)(v, ids, uv)) - ref).max() for d in (8, 12, 16)]
    assert errs[0] > 3 * errs[1] > 9 * errs[2]
    assert errs[0] < 1e-3 * _diag(v), errs
    assert np.abs(np.asarray(evaluator(f, CC, n_vertices=n)(v, ids, uv)) - ref).max() < 1e-9 * _diag(v)


# --- ptex conventions ----------------------------------------------------------------------


def test_catmull_clark_fallback_is_exact_at_the_isolation_level_vertices():
    """With ``max_depth=0`` the faces next to creases, darts, a semi-sharp edge, corners and
    irregular boundary vertices take the fallback: the bilinear blend of their corners' limit
    points. At the vertices of the isolation level every face, fallback or patch, gives the
    limit masks of ``sj.plan(..., limit=True)`` there (corner, crease and smooth rows)."""
    v, f, _ = quad_grid()
    chain = dict(creases=[[8, 9], [9, 10], [10, 11]], crease_sharpness=[np.inf, 1.5, np.inf])
    tags = dict(creases=[[1, 2], [2, 3], [3, 4]], crease_sharpness=[np.inf] * 3, corners=[9], corner_sharpness=[np.inf])
    for v, f, opts in ((v, f, dict(boundary="edge_and_corner", **chain)), (*mixed_mesh(), tags)):
        ev = evaluator(f, CC, max_depth=0, **opts)
        level = ev.isolation_levels
        fid, uv = ev.level_parameters(level)
        lim = _limit_matrix(f, CC, level, **opts) @ v
        np.testing.assert_allclose(np.asarray(ev(v, fid, uv)), lim, atol=1e-13 * _diag(v))


def test_ptex_corners_midpoints_and_centres():
    """Quads: (0,0), (1,0), (1,1), (0,1) are the limit points of corners 0..3. Sub-face k of an
    n-gon: (0,0) corner k, (1,0) the edge point of edge k -> k+1, (1,1) the face point, (0,1)
    the edge point of edge k-1 -> k (level-1 vertices V + e and V + E + f)."""
    v = np.array([[0, 0, 0], [1, 0, 0.1], [1.3, 0.9, 0], [0.5, 1.4, 0.2], [-0.3, 0.8, 0.1], [2, 0.2, 0.3], [2.2, 1.2, 0]])
    f = [[0, 1, 2, 3, 4], [1, 5, 6, 2]]
    ev = evaluator(f, CC, boundary="edge_and_corner")
    assert ev.n_ptex == 6 and ev.ptex_offsets.tolist() == [0, 5, 6]
    lim = _limit_matrix(f, CC, 1, boundary="edge_and_corner") @ v
    topo = sj.build_topology(sj.as_faces(f))
    n_v, n_e = 7, topo.n_edges
    from subdiv_jax.creases import find_edges

    edge = lambda a, b: n_v + int(find_edges(topo, np.array([[a, b]]))[0])  # noqa: E731
    corners = [0, 1, 2, 3, 4]
    for k in range(5):
        a, b, c = corners[k], corners[(k + 1) % 5], corners[k - 1]
        got = np.asarray(ev(v, [k] * 4, [[0, 0], [1, 0], [1, 1], [0, 1]]))
        want = lim[[a, edge(a, b), n_v + n_e + 0, edge(c, a)]]
        np.testing.assert_allclose(got, want, atol=1e-13)
    got = np.asarray(ev(v, [5] * 4, [[0, 0], [1, 0], [1, 1], [0, 1]]))
    np.testing.assert_allclose(got, lim[[1, 5, 6, 2]], atol=1e-13)


# --- derivatives and gradients ---------------------------------------------------------


def _queries(ev, n=24, seed=0):
    rng = np.random.default_rng(seed)
    fid = rng.integers(0, ev.n_ptex, n)
    uv = 0.05 + 0.9 * rng.random((n, 2))
    uv[:4] = [[1e-3, 2e-3], [0.3, 1e-4], [0.49, 0.51], [0.97, 0.2]]
    return fid, uv


@pytest.mark.parametrize("mesh", ["mixed", "open"])
def test_derivatives_match_finite_differences(mesh):
    if mesh == "mixed":
        v, f = mixed_mesh()
        ev = evaluator(f, CC)
    else:
        v, f, i = quad_grid(5)
        ev = evaluator(f, CC, creases=[[i[2, 1], i[2, 2]]], crease_sharpness=[0.7])
    fid, uv = _queries(ev)
    st = ev.stencil(fid, uv)
    p, du, dv = (np.asarray(x) for x in st.derivatives(v, uv))
    np.testing.assert_allclose(p, _at(ev, v, fid, uv), atol=1e-15)
    h = 1e-6
    for d, e in ((du, [h, 0]), (dv, [0, h])):
        fd = (np.asarray(st(v, uv + e)) - np.asarray(st(v, uv - e))) / (2 * h)
        np.testing.assert_allclose(d, fd, atol=1e-7 * max(1, np.abs(d).max()))


def test_normals_are_unit_and_orthogonal_to_the_derivatives():
    v, f = mixed_mesh()
    ev = evaluator(f, CC)
    fid, uv = _queries(ev)
    m, fid_p, uv_p = padded_queries(fid, uv, PADDED)
    nrm = np.asarray(ev.normals(v, fid_p, uv_p))[:m]
    _, du, dv = _derivatives_at(ev, v, fid, uv)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-12)
    assert np.abs((nrm * du).sum(1)).max() < 1e-12 and np.abs((nrm * dv).sum(1)).max() < 1e-12
    # Outward on a closed, counter-clockwise mesh.
    assert np.all((nrm * (_at(ev, v, fid, uv) - v.mean(0))).sum(1) > 0)


def test_gradients_with_respect_to_cage_and_uv():
    v, f = mixed_mesh()
    ev = evaluator(f, CC)
    fid, uv = _queries(ev, 10)
    st = ev.stencil(fid, uv)
    w = jnp.asarray(np.random.default_rng(4).standard_normal((10, 3)))
    check_grads(lambda c: (st(c, uv) * w).sum(), (jnp.asarray(v),), order=1, modes=["rev"])
    # Near extraordinary vertices the local coordinates are 2^k (u, v): small steps.
    check_grads(lambda x: (st(v, x) * w).sum(), (jnp.asarray(uv),), order=1, modes=["fwd", "rev"], eps=1e-6)
    # ev(...) itself under jax.grad reads the values of uv through the tracer.
    g = jax.grad(lambda x: (ev(v, fid, x) * w).sum())(jnp.asarray(uv))
    _, du, dv = _derivatives_at(ev, v, fid, uv)
    np.testing.assert_allclose(g, np.stack([(du * w).sum(1), (dv * w).sum(1)], 1), atol=1e-12)
    gc = jax.grad(lambda c: (ev(c, fid, uv) * w).sum())(jnp.asarray(v))
    np.testing.assert_allclose(gc, np.asarray(jax.grad(lambda c: (st(c, uv) * w).sum())(jnp.asarray(v))))


def test_stencil_under_jit_vmap_and_batched_cages():
    v, f = mixed_mesh()
    ev = evaluator(f, CC)
    fid, uv = _queries(ev, 8)
    st = ev.stencil(fid, uv)
    batch = jnp.stack([jnp.asarray(v), 2 * jnp.asarray(v) + 1])
    out = jax.jit(lambda s, c, x: s(c, x))(st, batch, uv)
    assert out.shape == (2, 8, 3)
    np.testing.assert_allclose(out[1], 2 * out[0] + 1, atol=1e-13)
    np.testing.assert_allclose(jax.vmap(lambda c: st(c, uv))(batch), out, atol=1e-15)
    with pytest.raises(ParameterError, match="traced"):
        jax.jit(lambda x: ev(v, fid, x))(uv)


# --- errors --------------------------------------------------------------------------------


def test_bad_queries_and_options_raise_clear_errors():
    ev = evaluator(CUBE_F, CC)
    with pytest.raises(ParameterError, match=r"face_ids\[1\] = 6"):
        ev(CUBE_V, [0, 6], [[0, 0], [0, 0]])
    with pytest.raises(ParameterError, match=r"uv\[0\]"):
        ev(CUBE_V, [0], [[1.5, 0]])
    with pytest.raises(ParameterError, match="shape"):
        ev(CUBE_V, [0, 1], [[0.5, 0.5]])
    with pytest.raises(sj.errors.OptionError, match="catmull_clark"):
        evaluator(CUBE_F, "butterfly")
    with pytest.raises(sj.errors.OptionError, match="max_depth"):
        evaluator(CUBE_F, CC, max_depth=-1)
    with pytest.raises(sj.errors.FaceArityError):
        evaluator(CUBE_F, "loop")
    with pytest.raises(sj.errors.VertexCountError, match="8"):
        ev(CUBE_V[:7], [0], [[0.5, 0.5]])
    assert isinstance(ParameterError("x"), sj.SubdivError)


# --- Loop ----------------------------------------------------------------------------------


def _tri_lattice_mesh(k=4):
    """The canonical valence-6 neighbourhood with planar lattice positions (sector s point (a, b)
    at a e_s + b e_{s+1}, e_s at angle s pi / 3), and its face 0 = (0, e_0, e_1)."""
    from subdiv_jax.neighbourhood import ring_disk

    faces = ring_disk(6, k, quads=False)
    e = np.array([[np.cos(np.pi / 3 * s), np.sin(np.pi / 3 * s)] for s in range(6)])
    own = [(a, b) for a in range(1, k + 1) for b in range(k + 1 - a)]  # a sector's points, in order
    x = np.zeros((faces.n_vertices, 2))
    for s in range(6):
        x[1 + s * len(own) : 1 + (s + 1) * len(own)] = [a * e[s] + b * e[(s + 1) % 6] for a, b in own]
    return faces, 0, x, e


def test_loop_box_spline_table_is_the_limit_of_our_loop_stencils():
    """Derive the 12 quartics again: limit values (regular mask 1/2 v + 1/12 sum) of the level-2
    vertices inside a regular triangle are the basis functions there; 15 lattice points fix a
    quartic, and the level-3 points (45) check it. Compared with the module's exact table."""
    from subdiv_jax.patch_bases import _LOOP_BASIS_TABLE, LOOP_MONOMIALS
    from subdiv_jax.patches import TrianglePatches

    faces, f0, x, e = _tri_lattice_mesh()
    topo0 = sj.build_topology(sj.as_faces(faces))
    ctrl = TrianglePatches.ev_points(topo0, np.array([topo0.faces.offsets[f0]]), 6)[0]
    for level, n_points in ((2, 15), (3, 45)):
        p = sj.plan(faces, "loop", level)
        s = p.matrix()
        topo = sj.build_topology(sj.as_faces(p.faces))
        offsets, _, other = topo.vertex_edges
        rows = np.repeat(np.arange(topo.n_vertices), topo.valence)
        mask = 0.5 * np.eye(topo.n_vertices)
        np.add.at(mask, (rows, other), 1 / 12)
        xl = s @ x  # linear precision: the level-2 vertices of a planar lattice are lattice points
        uv = xl @ np.linalg.inv(np.stack([e[0], e[1]], 1)).T
        inside = (uv >= -1e-9).all(1) & (uv.sum(1) <= 1 + 1e-9) & (topo.valence == 6)
        assert inside.sum() == n_points
        values = (mask[inside] @ s.toarray())[:, ctrl]
        assert np.abs((mask[inside] @ s.toarray()).sum(1) - values.sum(1)).max() < 1e-14  # support: 12
        mono = np.stack([uv[inside, 0] ** a * uv[inside, 1] ** b for a, b in LOOP_MONOMIALS], 1)
        np.testing.assert_allclose(mono @ _LOOP_BASIS_TABLE.T / 24, values, atol=1e-13)


def test_loop_regular_triangle_is_the_box_spline_of_its_12_points():
    from subdiv_jax.evaluator import loop_box_basis

    faces, f0, x, e = _tri_lattice_mesh(4)
    rng = np.random.default_rng(5)
    v = np.concatenate([x, 0.1 * rng.standard_normal((len(x), 1))], 1)
    ev = evaluator(faces, "loop")
    uv = rng.random((30, 2))
    uv = np.where(uv.sum(1, keepdims=True) > 1, 1 - uv, uv)
    topo0 = sj.build_topology(sj.as_faces(faces))
    from subdiv_jax.patches import TrianglePatches

    ctrl = TrianglePatches.ev_points(topo0, np.array([topo0.faces.offsets[f0]]), 6)[0]
    want = np.asarray(loop_box_basis(jnp.asarray(uv))) @ v[ctrl]
    np.testing.assert_allclose(np.asarray(ev(v, np.full(30, f0), uv)), want, atol=1e-14)


def test_loop_extended_matrix_has_loop_spectrum():
    """Loop's subdominant eigenvalue 3/8 + cos(2 pi/n)/4 and limit row 1/(n + 3/(8 beta))."""
    ev = evaluator(CUBE_TRI_F, "loop")
    for n in (3, 4, 5, 6, 7, 9, 12):
        tables = stam_tables(ev, n)
        beta = (5 / 8 - (3 / 8 + np.cos(2 * np.pi / n) / 4) ** 2) / n
        chi = 1 / (n + 3 / (8 * beta))
        want = np.r_[1 - n * chi, np.full(n, chi), np.zeros(5)]
        np.testing.assert_allclose(tables.limit, want, atol=1e-13)
        mags = np.sort(np.abs(np.linalg.eigvals(tables.matrix)))[::-1]
        lam = 3 / 8 + np.cos(2 * np.pi / n) / 4
        np.testing.assert_allclose(mags[:3], [1, lam, lam], atol=1e-7)


CUBE_TRI_F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                       [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


@pytest.mark.parametrize("beta", ["loop", "warren"])
def test_loop_extraordinary_and_boundary_patches_are_exact_at_level_4_vertices(beta):
    """Valences 3, 4, 5, 8 (closed), and an open bumpy grid with creases (phantom boundary
    triangles, irregular boundary vertices, a semi-sharp crease) against the level-4 limit masks."""
    v1, f1 = mixed_mesh()
    v2, f2 = grid(6, bumpy=True)
    row = [[6 * y + x, 6 * y + x + 1] for y in (2, 4) for x in range(5)]  # boundary to boundary
    opts2 = dict(creases=row, crease_sharpness=[np.inf] * 5 + [1.5] * 5)
    for v, f, opts in ((v1, f1, {}), (CUBE_V, CUBE_TRI_F, {}), (v2, f2, opts2)):
        lim = _limit_matrix(f, "loop", 4, beta=beta, **opts)
        ev = evaluator(f, "loop", beta=beta, max_depth=4, **opts)
        fid, uv = ev.level_parameters(4)
        np.testing.assert_allclose(np.asarray(ev(v, fid, uv)), lim @ v, atol=1e-13 * _diag(v))


def test_darts_converge_to_the_adaptive_evaluation():
    """At a dart (one sharp edge ending inside) the smooth limit mask that OpenSubdiv and
    ``limit=True`` apply is not the exact limit (the sharp edge changes the neighbourhood's
    subdivision matrix); masks of deeper levels converge to the evaluator's value instead."""
    v, f = grid(6, bumpy=True)
    opts = dict(creases=[[7, 8], [8, 9], [9, 10]])  # darts at 7 and 10
    ev = evaluator(f, "loop", **opts)
    fid, uv = ev.level_parameters(0)
    ours = np.asarray(ev(v, fid[[7, 10]], uv[[7, 10]]))
    errs = [np.abs(_limit_matrix(f, "loop", k, **opts)[[7, 10]] @ v - ours).max() for k in (2, 4, 6)]
    assert errs[0] > 5 * errs[1] > 25 * errs[2] and errs[2] < 1e-5, errs


def _loop_fallback_meshes():
    """A closed mesh with an infinitely sharp crease chain (crease vertices 2, 3; dart ends 1, 4),
    a dart at the valence-9 apex 8 and a corner at the valence-8 apex 9; an open bumpy grid
    with pinned boundary corners."""
    v, f = valence_3_and_8()
    v = v + 0.03 * np.random.default_rng(3).standard_normal(v.shape)
    tags = dict(creases=[[1, 2], [2, 3], [3, 4], [8, 5]], crease_sharpness=[np.inf] * 4,
                corners=[9], corner_sharpness=[np.inf])
    yield v, f, tags
    v, f = grid(6, bumpy=True)
    yield v, f, dict(boundary="edge_and_corner")


def test_loop_fallback_is_exact_at_the_corners_of_its_faces():
    """With ``max_depth=0`` every face that is neither a regular nor an extraordinary patch at
    the isolation level (next to creases, darts, corners and irregular boundary vertices) takes
    the fallback: the linear interpolation of its corners' limit points. At the level-1
    vertices (the corners and edge midpoints of every ptex triangle) that is the level-1 limit
    mask of ``sj.plan(..., limit=True)`` (corner, crease and smooth rows, smooth at valences 4,
    5, 6 and 9); inside a fallback triangle it is the linear blend of its three corners."""
    uvs = np.array([[0, 0], [1, 0], [0, 1], [0.5, 0], [0.5, 0.5], [0, 0.5]])
    for v, f, opts in _loop_fallback_meshes():
        ev = evaluator(f, "loop", max_depth=0, **opts)
        topo = sj.build_topology(sj.as_faces(f))
        lim = _limit_matrix(f, "loop", 1, **opts) @ v
        # Level-1 vertex of each query: the old corners a, b, c, then the edge points of ab, bc, ca.
        h0 = topo.faces.offsets[:-1]
        ids = np.stack([f[:, 0], f[:, 1], f[:, 2], *(len(v) + topo.he_edge[h0 + i] for i in range(3))], 1)
        fid = np.repeat(np.arange(len(f)), len(uvs))
        got = _at(ev, v, fid, np.tile(uvs, (len(f), 1))).reshape(len(f), len(uvs), 3)
        np.testing.assert_allclose(got, lim[ids], atol=1e-13 * _diag(v))
        # Inside the corner child (a, ab, ca) of each face: the fallback's linear blend where it
        # applies, the exact patch elsewhere; the blend must hold on some faces and not all.
        uv = np.array([[0.1, 0.15]])
        inside = _at(ev, v, np.arange(len(f)), np.repeat(uv, len(f), 0))
        blend = 0.5 * lim[ids[:, 0]] + 0.2 * lim[ids[:, 3]] + 0.3 * lim[ids[:, 5]]
        linear = np.abs(inside - blend).max(axis=1) < 1e-13 * _diag(v)
        assert 0 < linear.sum() < len(f), linear.sum()


def test_loop_patch_is_continuous_across_sub_patch_boundaries():
    """In the frame of the valence-8 apex (corner 2 of face (1, 2, 8): s = 1 - u - v, t = u),
    across the level boundary s + t = 2^-k and the boundaries s = 2^-k/2, t = 2^-k/2 between
    the three regular sub-triangles: the polynomials on both sides agree there, with their
    derivatives."""
    v, f = mixed_mesh()
    ev = evaluator(f, "loop")
    face = int(np.nonzero((f == [1, 2, 8]).all(axis=1))[0][0])
    eps = 1e-9
    to_uv = lambda st: np.stack([st[:, 1], 1 - st[:, 0] - st[:, 1]], 1)  # noqa: E731
    for k in (1, 3, 6):
        x = 2.0**-k
        r = np.linspace(0.1, 0.9, 5)
        lines = [  # (points on the boundary, normal)
            (np.stack([r * x, (1 - r) * x], 1), np.array([1.0, 1.0])),
            (np.stack([np.full(5, x / 2), r * x / 2], 1), np.array([1.0, 0.0])),
            (np.stack([r * x / 2, np.full(5, x / 2)], 1), np.array([0.0, 1.0])),
        ]
        ids = np.full(5, face)
        for on, normal in lines:
            a = ev.stencil(ids, to_uv(on - eps * normal)).derivatives(v, to_uv(on))
            b = ev.stencil(ids, to_uv(on + eps * normal)).derivatives(v, to_uv(on))
            assert not np.array_equal(ev.stencil(ids, to_uv(on - eps * normal)).affine,
                                      ev.stencil(ids, to_uv(on + eps * normal)).affine)
            for p, q in zip(a, b):
                np.testing.assert_allclose(np.asarray(p), np.asarray(q), atol=1e-11 * 2**k)


def test_loop_ptex_corners_derivatives_and_gradients():
    v, f = mixed_mesh()
    ev = evaluator(f, "loop")
    assert ev.n_ptex == len(f)
    lim = _limit_matrix(f, "loop", 0) @ v
    got = np.asarray(ev(v, np.repeat(np.arange(len(f)), 3), np.tile([[0, 0], [1, 0], [0, 1]], (len(f), 1))))
    np.testing.assert_allclose(got, lim[f.reshape(-1)], atol=1e-13)
    rng = np.random.default_rng(7)
    fid = rng.integers(0, len(f), 20)
    uv = rng.random((20, 2)) * 0.5
    uv[:3] = [[1e-3, 1e-3], [0.998, 1e-3], [0.25, 0.5]]
    st = ev.stencil(fid, uv)
    p, du, dv = (np.asarray(x) for x in st.derivatives(v, uv))
    h = 1e-6
    for d, e in ((du, [h, 0]), (dv, [0, h])):
        fd = (np.asarray(st(v, uv + e)) - np.asarray(st(v, uv - e))) / (2 * h)
        np.testing.assert_allclose(d, fd, atol=1e-7 * max(1, np.abs(d).max()))
    w = jnp.asarray(rng.standard_normal((20, 3)))
    check_grads(lambda c: (st(c, uv) * w).sum(), (jnp.asarray(v),), order=1, modes=["rev"])
    check_grads(lambda x: (st(v, x) * w).sum(), (jnp.asarray(uv),), order=1, modes=["rev"], eps=1e-6)
    nrm = np.asarray(ev.normals(v, fid, uv))
    assert np.all((nrm * (p - v.mean(0))).sum(1) > 0)


def test_non_manifold_vertex_is_a_fixed_corner():
    """A bow-tie vertex is made an infinitely sharp corner (as sj.plan does, with its warning);
    the surface passes through it and stays finite around it."""
    from conftest import bowtie

    v, f = bowtie()
    with pytest.warns(sj.errors.NonManifoldVertexWarning):
        ev = evaluator(f, "loop")
    fid = np.arange(4)
    corner = np.asarray(ev(v, fid, np.zeros((4, 2))))  # vertex 0 is corner 0 of every face
    np.testing.assert_allclose(corner, np.broadcast_to(v[0], (4, 3)), atol=1e-15)
    near = np.asarray(ev(v, fid, np.full((4, 2), 1e-3)))
    assert np.isfinite(near).all() and np.linalg.norm(near - v[0], axis=1).max() < 0.01


def test_loop_errors():
    ev = evaluator(CUBE_TRI_F, "loop")
    with pytest.raises(ParameterError, match="triangle"):
        ev(CUBE_V, [0], [[0.7, 0.6]])
    with pytest.raises(sj.errors.OptionError, match="1/16"):
        evaluator(CUBE_TRI_F, "loop", beta=0.05)
    with pytest.raises(sj.errors.OptionError, match="learnable"):
        evaluator(CUBE_TRI_F, "loop", learnable_beta=True)
