"""Limit positions, tangents and normals (subdiv_jax.limit, ``sj.plan(..., limit=True)``).

References: OpenSubdiv 3.6's ``PrimvarRefiner::Limit`` of the level-3 vertices (``limit`` in
tests/refs, Loop and Catmull-Clark, both boundary modes, creases); repeated refinement (the
old vertices converge to their limit points at the rate of the centre's eigenvalue); exact mask
rows from OpenSubdiv's ``loopScheme.h`` / ``catmarkScheme.h`` (docs/formulas.md §2); finite-difference
normals of a deeply refined mesh.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, ZOO, grid, perturbed, quad_grid
from jax.test_util import check_grads
from opensubdiv_refs import load, match, ref_faces, ref_files

import subdiv_jax as sj
from subdiv_jax.errors import OptionError, PerformanceWarning
from subdiv_jax.limit import plan_masks as limit_masks
from subdiv_jax.limit_stencils import unit_normals
from subdiv_jax.schemes import SCHEMES

CC = "catmull_clark"
# A closed shape gives the same in both boundary modes: take one of them.
REFS = [p for p in ref_files("loop") + ref_files("catmark")
        if p.name.endswith("edgecorner.npz") or any(k in p.name for k in ("grid", "half_icosphere", "saddle", "catmark_edgecorner__"))]


def _diag(v):
    return float(np.linalg.norm(np.ptp(np.asarray(v), axis=0)))


def cube(seed=0):
    return CUBE_V + 0.05 * np.random.default_rng(seed).standard_normal(CUBE_V.shape), CUBE_F


def mixed_polygons():
    """A closed mesh of a pentagon, triangles and quads (a pentagonal prism with one quad split
    into two triangles): Catmull-Clark at level 0 has n-gons next to every vertex."""
    k = 5
    t = 2 * np.pi * np.arange(k) / k
    v = np.concatenate([np.stack([np.cos(t), np.sin(t), np.zeros(k)], 1), np.stack([np.cos(t), np.sin(t), np.ones(k)], 1)])
    v = v + 0.03 * np.random.default_rng(3).standard_normal(v.shape)
    faces = [list(range(k))[::-1], list(range(k, 2 * k))]
    for i in range(k):
        j = (i + 1) % k
        if i == 0:
            faces += [[i, j, k + j], [i, k + j, k + i]]
        else:
            faces.append([i, j, k + j, k + i])
    return v, faces


def tangent_matrices(faces, scheme, **options):
    """``(L, T1, T2)``: the level-0 limit position and tangent masks as dense ``[V, V]`` rows."""
    m = limit_masks(sj.plan(faces, scheme, 0, **options))
    return m.position.toarray(), m.tangent1.toarray(), m.tangent2.toarray()


def ring(faces, v):
    topo = sj.build_topology(sj.as_faces(faces))
    off, nbr, face = topo.rings
    return nbr[off[v] : off[v + 1]], face[off[v] : off[v + 1]], topo


def opposite(faces, f, v, a, b):
    """The corner of quad ``f`` that is not ``v``, ``a`` or ``b``."""
    (d,) = set(faces[f]) - {v, a, b}
    return d


# ------------------------------------------------------------------------------ OpenSubdiv refs
@pytest.mark.parametrize("path", REFS, ids=lambda p: p.stem)
def test_limit_matches_opensubdiv(path):
    """``limit`` in the refs is OpenSubdiv's limit of the level-3 vertices; ours, of our level-3
    vertices, matched to theirs through the level-3 positions."""
    d = load(path)
    tags = {k: d[k] for k in ("creases", "crease_sharpness", "corners", "corner_sharpness") if k in d}
    scheme = "loop" if "__loop_" in path.name else CC
    faces = ref_faces(d["F0"])
    refined = sj.plan(faces, scheme, 3, boundary=d["boundary"], **tags)
    limit = sj.plan(faces, scheme, 3, boundary=d["boundary"], limit=True, **tags)
    diag = _diag(d["V0"])
    _, perm = match(refined.matrix() @ d["V0"], refined.faces, d["V3"], d["F3"], diag)
    ours = limit.matrix() @ d["V0"]
    # OpenSubdiv keeps sharpness in float32 (2.8 - 2 = 0.79999995): 1e-9 where there are tags.
    tol = 1e-8 if tags else 1e-12
    assert np.abs(ours - d["limit"][perm]).max() / diag < tol


# ------------------------------------------------------------------------ repeated refinement
CONVERGENCE = [
    # (mesh, scheme, options, rate): the rate is the largest eigenvalue with a non-zero centre
    # value at the mesh's valences: Loop 5/8 - n beta (= lambda_1^2 for Loop's beta, 1/4 for
    # Warren's), Catmull-Clark at valence 3: 1/6, a B-spline crease or boundary: 1/4.
    ("tetrahedron", "loop", {}, 1 / 16),
    ("valence_3_and_8", "loop", {}, (3 / 8 + np.cos(2 * np.pi / 9) / 4) ** 2),  # the apex has 9
    ("valence_3_and_8", "loop", {"beta": "warren"}, 1 / 4),
    ("bumpy_grid", "loop", {}, 1 / 4),
    ("cube_quads", CC, {}, 1 / 6),
    ("tetrahedron", CC, {}, 1 / 6),
]


def _mesh(name):
    if name == "cube_quads":
        return cube()
    return perturbed(name) if name in ("tetrahedron", "valence_3_and_8") else ZOO[name]()


@pytest.mark.parametrize("name, scheme, options, rate", CONVERGENCE, ids=lambda x: str(x) if not isinstance(x, float) else "")
def test_refined_vertices_converge_to_their_limit(name, scheme, options, rate):
    """After k levels an old vertex sits at ``limit + O(rate^k)``: the error shrinks by the rate
    each level and becomes small (a wrong mask leaves a constant error)."""
    v, f = _mesh(name)
    target = sj.plan(f, scheme, 0, limit=True, **options).matrix() @ v
    errors = []
    for k in (4, 5, 6):
        refined = (sj.plan(f, scheme, k, **options).matrix() @ v)[: len(v)]
        errors.append(np.abs(refined - target).max() / _diag(v))
    assert errors[-1] < 2e-4
    for a, b in zip(errors, errors[1:]):
        assert b / a == pytest.approx(rate, rel=0.02)


# ------------------------------------------------------------- the limit point does not move
LEVEL_MESHES = {
    "icosahedron": (lambda: perturbed("icosahedron"), "loop", {}),
    "valence_3_and_8": (lambda: perturbed("valence_3_and_8"), "loop", {}),
    "bumpy_grid": (lambda: ZOO["bumpy_grid"](), "loop", {}),
    "bumpy_grid_corners": (lambda: ZOO["bumpy_grid"](), "loop", {"boundary": "edge_and_corner"}),
    "icosahedron_crease": (lambda: perturbed("icosahedron"), "loop", {"creases": [[0, 11], [11, 5], [5, 0]]}),
    "cube": (cube, CC, {}),
    "quad_grid": (lambda: quad_grid(height="sine"), CC, {}),
    "quad_grid_corners": (lambda: quad_grid(height="sine"), CC, {"boundary": "edge_and_corner"}),
    # A closed crease loop (no darts: a dart takes the smooth masks, as in OpenSubdiv, which are
    # not exact there because its crease edge is split at the midpoint) and a corner.
    "cube_crease_corner": (cube, CC, {"creases": [[0, 1], [1, 3], [3, 2], [2, 0]], "corners": [6]}),
    "triangles_cc": (lambda: perturbed("icosahedron"), CC, {}),
    "mixed_polygons_cc": (mixed_polygons, CC, {}),
}


@pytest.mark.parametrize("key", sorted(LEVEL_MESHES))
def test_limit_of_old_vertices_is_the_same_at_every_level(key):
    """The limit point of a vertex is that of its child, so ``plan(levels=k, limit=True)`` gives
    the same points for the old vertices at every ``k``. At level 0, Catmull-Clark next to
    triangles and n-gons composes its child's masks with one step (exact as well)."""
    make, scheme, options = LEVEL_MESHES[key]
    v, f = make()
    base = sj.plan(f, scheme, 0, limit=True, **options).matrix() @ v
    for k in (1, 2):
        later = sj.plan(f, scheme, k, limit=True, **options).matrix() @ v
        np.testing.assert_allclose(later[: len(v)], base, atol=1e-13 * _diag(v))


# ---------------------------------------------------------------------------- exact masks
def test_loop_smooth_masks_valence_5_and_6():
    """Loop: ``1/(n + 3/(8 beta))`` per neighbour (``1/12`` at valence 6, with ``1/2`` on the
    centre); tangents ``cos(2 pi i/n)``, ``sin(2 pi i/n)`` over the ring in order."""
    v, f = ZOO["icosahedron"]()
    pos, t1, t2 = tangent_matrices(f, "loop")
    nbr, _, _ = ring(f, 0)
    n = len(nbr)
    assert n == 5
    beta = (5 / 8 - (3 / 8 + np.cos(2 * np.pi / n) / 4) ** 2) / n
    c = 1 / (n + 3 / (8 * beta))
    np.testing.assert_allclose(pos[0, nbr], c, rtol=1e-14)
    assert pos[0, 0] == pytest.approx(1 - n * c, rel=1e-14)
    assert np.count_nonzero(pos[0]) == n + 1
    i = np.arange(n)
    np.testing.assert_allclose(t1[0, nbr], np.cos(2 * np.pi * i / n), atol=1e-15)
    np.testing.assert_allclose(t2[0, nbr], np.sin(2 * np.pi * i / n), atol=1e-15)
    assert t1[0, 0] == t2[0, 0] == 0
    # Valence 6 (an interior grid vertex): OpenSubdiv's table.
    gv, gf = grid(5)
    pos, t1, t2 = tangent_matrices(gf, "loop")
    nbr, _, _ = ring(gf, 12)
    assert len(nbr) == 6
    np.testing.assert_allclose(pos[12, nbr], 1 / 12, rtol=1e-14)
    assert pos[12, 12] == pytest.approx(0.5, rel=1e-14)
    np.testing.assert_allclose(t1[12, nbr], [1, 0.5, -0.5, -1, -0.5, 0.5], atol=1e-15)
    h = np.sqrt(3) / 2
    np.testing.assert_allclose(t2[12, nbr], [0, h, h, 0, -h, -h], atol=1e-15)


def test_loop_limit_mask_follows_beta():
    """The same left-eigenvector formula with the scheme's beta: Warren's ``3/(8n)`` gives
    ``1/(n + n)`` per neighbour."""
    v, f = ZOO["icosahedron"]()
    pos, _, _ = tangent_matrices(f, "loop", beta="warren")
    nbr, _, _ = ring(f, 0)
    np.testing.assert_allclose(pos[0, nbr], 1 / 10, rtol=1e-14)
    pos0, _, _ = tangent_matrices(f, "loop", beta=0.0)
    assert pos0[0, 0] == 1.0 and np.count_nonzero(pos0[0]) == 1  # beta = 0: the vertex never moves


def test_loop_boundary_and_corner_masks():
    """Boundary (crease) vertex: ``2/3 v + 1/6 (e_a + e_b)``, ``t1 = 3/2 (e_a - e_b)`` from the
    leading boundary edge; ``t2`` by the number of interior edges ``m``: the regular boundary
    ``m = 2`` (sqrt(3) weights), ``m = 1`` (``3 (e_1 - v)``); corner ``3 (e_0 - v), 3 (e_1 - v)``."""
    v, f = grid(5)
    pos, t1, t2 = tangent_matrices(f, "loop")
    topo = sj.build_topology(sj.as_faces(f))
    r3 = np.sqrt(3)
    seen = set()
    for vid in np.nonzero(topo.boundary_vertex)[0]:
        nbr, _, _ = ring(f, vid)
        m = len(nbr) - 2
        a, b = nbr[0], nbr[-1]
        np.testing.assert_allclose(pos[vid, [vid, a, b]], [2 / 3, 1 / 6, 1 / 6], rtol=1e-14)
        assert np.count_nonzero(pos[vid]) == 3
        assert t1[vid, a] == 1.5 and t1[vid, b] == -1.5 and np.count_nonzero(t1[vid]) == 2
        if m == 2:
            np.testing.assert_allclose(t2[vid, [vid, a, b, nbr[1], nbr[2]]], [-r3, -r3 / 2, -r3 / 2, r3, r3], rtol=1e-14)
        elif m == 1:
            np.testing.assert_allclose(t2[vid, [vid, nbr[1]]], [-3, 3], rtol=1e-14)
            assert np.count_nonzero(t2[vid]) == 2
        elif m == 0:
            np.testing.assert_allclose(t2[vid, [vid, a, b]], [-6, 3, 3], rtol=1e-14)
        seen.add(m)
    assert seen == {0, 1, 2}
    # A boundary vertex with m = 3 interior edges: theta = pi/4.
    fan = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]
    _, _, t2 = tangent_matrices(fan, "loop")
    nbr, _, _ = ring(fan, 0)
    th = np.pi / 4
    want = [-3 * np.sin(th)] + [6 * (1 - np.cos(th)) * np.sin(i * th) for i in (1, 2, 3)] + [-3 * np.sin(th)]
    np.testing.assert_allclose(t2[0, nbr], want, rtol=1e-14)
    assert t2[0, 0] == 0
    # Corners (edge_and_corner pins the grid's one-face corners).
    pos, t1, t2 = tangent_matrices(f, "loop", boundary="edge_and_corner")
    corner = [c for c in (0, 4, 20, 24) if topo.vertex_n_faces[c] == 1]
    for c in corner:
        nbr, _, _ = ring(f, c)
        assert pos[c, c] == 1 and np.count_nonzero(pos[c]) == 1
        np.testing.assert_allclose(t1[c, [c, nbr[0]]], [-3, 3])
        np.testing.assert_allclose(t2[c, [c, nbr[1]]], [-3, 3])


def test_catmull_clark_smooth_masks():
    """``n/(n+5)``, ``4/(n(n+5))`` on edge neighbours, ``1/(n(n+5))`` on the opposite corners
    (cube: 3/8, 1/6, 1/24; grid: 4/9, 1/9, 1/36); tangents ``4 cos(i t)`` and
    ``(cos(i t) + cos((i+1) t))/(4 lambda - 1)``, ``t2`` shifted by one neighbour."""
    pos, t1, t2 = tangent_matrices(CUBE_F, CC)
    nbr, fr, _ = ring(CUBE_F, 0)
    n = 3
    diag = [opposite(CUBE_F, fr[i], 0, nbr[i], nbr[(i + 1) % n]) for i in range(n)]
    np.testing.assert_allclose(pos[0, [0, *nbr, *diag]], [3 / 8, 1 / 6, 1 / 6, 1 / 6, 1 / 24, 1 / 24, 1 / 24], rtol=1e-14)
    t = 2 * np.pi / n
    lam = 5 / 16 + (np.cos(t) + np.cos(t / 2) * np.sqrt(2 * (9 + np.cos(t)))) / 16
    i = np.arange(n)
    np.testing.assert_allclose(t1[0, nbr], 4 * np.cos(i * t), atol=1e-14)
    np.testing.assert_allclose(t1[0, diag], (np.cos(i * t) + np.cos((i + 1) * t)) / (4 * lam - 1), atol=1e-14)
    np.testing.assert_allclose(t2[0, nbr], 4 * np.cos((i - 1) * t), atol=1e-14)
    np.testing.assert_allclose(t2[0, diag], (np.cos((i - 1) * t) + np.cos(i * t)) / (4 * lam - 1), atol=1e-14)
    # Valence 4: OpenSubdiv's table.
    gv, gf = quad_grid(height="sine")
    gf = gf.tolist()
    pos, t1, t2 = tangent_matrices(gf, CC)
    nbr, fr, _ = ring(gf, 12)
    diag = [opposite(gf, fr[i], 12, nbr[i], nbr[(i + 1) % 4]) for i in range(4)]
    np.testing.assert_allclose(pos[12, [12, *nbr, *diag]], [4 / 9] + [1 / 9] * 4 + [1 / 36] * 4, rtol=1e-14)
    np.testing.assert_allclose(t1[12, nbr], [4, 0, -4, 0], atol=1e-14)
    np.testing.assert_allclose(t1[12, diag], [1, -1, -1, 1], atol=1e-14)
    np.testing.assert_allclose(t2[12, nbr], [0, 4, 0, -4], atol=1e-14)
    np.testing.assert_allclose(t2[12, diag], [1, 1, -1, -1], atol=1e-14)
    assert np.count_nonzero(t1[12]) == 6 and np.count_nonzero(t2[12]) == 6


def test_catmull_clark_boundary_masks():
    """Regular boundary (``m = 1``): ``t2 = -4/6 v - 1/6 (e_a + e_b) + 4/6 e_1 + 1/6 (d_0 + d_1)``;
    ``m = 2`` (Biermann et al.): ``k = 3``, ``theta = pi/3``; single face: ``-6 v + 3 (e_a + e_b)``;
    ``t1 = (e_a - e_b)/2``; corners ``e_0 - v``, ``e_1 - v``."""
    v, f = quad_grid(height="sine")
    f = f.tolist()
    pos, t1, t2 = tangent_matrices(f, CC)
    nbr, fr, _ = ring(f, 2)  # the middle of the bottom edge: two faces, m = 1
    assert len(nbr) == 3
    d0 = opposite(f, fr[0], 2, nbr[0], nbr[1])
    d1 = opposite(f, fr[1], 2, nbr[1], nbr[2])
    np.testing.assert_allclose(t2[2, [2, nbr[0], nbr[2], nbr[1], d0, d1]], [-4 / 6, -1 / 6, -1 / 6, 4 / 6, 1 / 6, 1 / 6], rtol=1e-14)
    assert np.count_nonzero(t2[2]) == 6
    np.testing.assert_allclose(t1[2, [nbr[0], nbr[2]]], [0.5, -0.5])
    np.testing.assert_allclose(pos[2, [2, nbr[0], nbr[2]]], [2 / 3, 1 / 6, 1 / 6], rtol=1e-14)
    nbr, _, _ = ring(f, 0)  # a corner with one face, edge_only: a crease with m = 0
    np.testing.assert_allclose(t2[0, [0, nbr[0], nbr[1]]], [-6, 3, 3])
    # m = 2: a boundary vertex with three quads.
    fan = [[0, 1, 2, 3], [0, 3, 4, 5], [0, 5, 6, 7]]
    _, _, t2 = tangent_matrices(fan, CC)
    k, th = 3, np.pi / 3
    s, r = 1 / (k * (3 + np.cos(th))), (np.cos(th) + 1) / np.sin(th)
    want = {0: 4 * r * (np.cos(th) - 1) * s, 1: -r * (1 + 2 * np.cos(th)) * s, 7: -r * (1 + 2 * np.cos(th)) * s,
            3: 4 * np.sin(th) * s, 5: 4 * np.sin(2 * th) * s,
            2: np.sin(th) * s, 4: (np.sin(th) + np.sin(2 * th)) * s, 6: (np.sin(2 * th) + np.sin(3 * th)) * s}
    for col, w in want.items():
        assert t2[0, col] == pytest.approx(w, abs=1e-15), col
    pos, t1, t2 = tangent_matrices(f, CC, boundary="edge_and_corner")
    nbr, _, _ = ring(f, 0)
    assert pos[0, 0] == 1 and np.count_nonzero(pos[0]) == 1
    np.testing.assert_allclose(t1[0, [0, nbr[0]]], [-1, 1])
    np.testing.assert_allclose(t2[0, [0, nbr[1]]], [-1, 1])


def test_semi_sharp_crease_counts_as_sharp_until_it_decays():
    """As OpenSubdiv's Limit: the rule of the last level. A crease of sharpness 2 gives the crease
    mask at levels 0 and 1; from level 2 on it is smooth."""
    v, f = perturbed("icosahedron")
    chain = [[0, 11], [11, 5]]
    pos, _, _ = tangent_matrices(f, "loop", creases=chain, crease_sharpness=[2.0, 2.0])
    np.testing.assert_allclose(pos[11, [11, 0, 5]], [2 / 3, 1 / 6, 1 / 6])
    assert np.count_nonzero(pos[11]) == 3
    smooth = sj.plan(f, "loop", 2, limit=True)
    decayed = sj.plan(f, "loop", 2, limit=True, creases=chain, crease_sharpness=[2.0, 2.0])
    row = decayed.matrix().getrow(11)
    assert row.nnz > 3  # smooth again
    assert not np.allclose((decayed.matrix() @ v)[11], (smooth.matrix() @ v)[11])  # the crease shaped it


# ------------------------------------------------------------------------------------ normals
def _face_normals(v, faces):
    n = np.zeros((len(faces), 3))
    for a in range(faces.shape[1]):
        n += np.cross(v[faces[:, a]], v[faces[:, (a + 1) % faces.shape[1]]])
    return n


def _fd_normals(v, f, scheme, levels, **options):
    """Area-weighted normals of the old vertices after ``levels`` steps: finite differences of
    the refined surface."""
    p = sj.plan(f, scheme, levels, **options)
    fine = p.matrix() @ v
    faces = p.faces
    acc = np.zeros_like(fine)
    fn = _face_normals(fine, faces)
    for a in range(faces.shape[1]):
        np.add.at(acc, faces[:, a], fn)
    acc = acc[: len(v)]
    return acc / np.linalg.norm(acc, axis=1, keepdims=True)


NORMAL_MESHES = {
    "valence_3_and_8": (lambda: perturbed("valence_3_and_8"), "loop", {}),
    "bumpy_grid": (lambda: grid(5, bumpy=True), "loop", {}),
    "cube": (cube, CC, {}),
    "quad_grid_corners": (lambda: quad_grid(4, height="sine"), CC, {"boundary": "edge_and_corner"}),
    "mixed_polygons_cc": (mixed_polygons, CC, {}),
}


@pytest.mark.parametrize("key", sorted(NORMAL_MESHES))
def test_normals_agree_with_finite_differences(key):
    """The finite-difference normal of a refined mesh converges to the limit normal (its error
    at least halves per level here, smooth, boundary, crease and corner vertices alike)."""
    make, scheme, options = NORMAL_MESHES[key]
    v, f = make()
    m = limit_masks(sj.plan(f, scheme, 0, **options))
    n = np.cross(m.tangent1 @ v, m.tangent2 @ v)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    angles = []
    for k in (3, 4):
        fd = _fd_normals(v, f, scheme, k, **options)
        angles.append(np.degrees(np.arccos(np.clip((fd * n).sum(axis=1), -1, 1))).max())
    assert angles[1] < 0.5
    assert angles[1] < 0.6 * angles[0]


def test_normals_are_unit_outward_and_the_same_for_children():
    """On a closed convex-ish mesh the normals point outwards (counter-clockwise faces); a smooth
    vertex's limit normal is its child's: level 0 and level 1 agree for the old vertices."""
    for scheme, (v, f) in (("loop", perturbed("icosahedron")), (CC, cube())):
        p0 = sj.plan(f, scheme, 0, limit=True)
        n0 = np.asarray(p0.normals(v))
        np.testing.assert_allclose(np.linalg.norm(n0, axis=1), 1, atol=1e-14)
        assert np.all((n0 * (v - v.mean(0))).sum(1) > 0.5 * np.linalg.norm(v - v.mean(0), axis=1))
        n1 = np.asarray(sj.plan(f, scheme, 1, tangents=True).normals(v))[: len(v)]
        np.testing.assert_allclose(n1, n0, atol=1e-12)


def test_device_maps_equal_the_host_masks():
    """``plan(cage)``, ``plan.tangents(cage)`` with ``limit=True`` at level 0 apply exactly the
    host masks (``subdiv_jax.limit.plan_masks``)."""
    v, f = perturbed("valence_3_and_8")
    p = sj.plan(f, "loop", 0, limit=True)
    m = limit_masks(p)
    t1, t2 = p.tangents(v)
    np.testing.assert_allclose(np.asarray(p(v)), m.position @ v, atol=1e-14)
    np.testing.assert_allclose(np.asarray(t1), m.tangent1 @ v, atol=1e-14)
    np.testing.assert_allclose(np.asarray(t2), m.tangent2 @ v, atol=1e-14)


@pytest.mark.parametrize("scheme,mesh", [("loop", "valence_3_and_8"), (CC, "cube"), ("loop", "open")])
def test_tangents_of_plans_with_and_without_limit_agree(scheme, mesh):
    """``plan.tangents`` applies the tangent masks to the refined vertices: the same bits from
    ``limit=True``, ``tangents=True`` and ``with_tangent_masks()`` (and close in the factorised
    evaluation)."""
    v, f = cube() if mesh == "cube" else (grid(5, bumpy=True) if mesh == "open" else perturbed(mesh))
    options = {"creases": [[0, 1]], "crease_sharpness": [1.5]}
    ref = sj.plan(f, scheme, 2, limit=True, **options).tangents(v)
    for got in (sj.plan(f, scheme, 2, tangents=True, **options), sj.plan(f, scheme, 2, **options).with_tangent_masks()):
        for a, b in zip(got.tangents(v), ref):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(got(v)), np.asarray(sj.plan(f, scheme, 2, **options)(v)))
    got = sj.plan(f, scheme, 2, limit=True, evaluation="factorised", **options).tangents(v)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-13)


def test_tangent_masks_are_built_once(monkeypatch):
    """The masks are built once (at plan time with ``tangents=True``, by ``with_tangent_masks()``),
    never per ``tangents``/``normals`` call of such plans; a plan without them rebuilds them at
    every call and says so (a PerformanceWarning naming the fix)."""
    import subdiv_jax.limit as limit_module
    import subdiv_jax.limit_stencils as stencils_module

    built, packed = [], []
    # Masks of a level, or of the child level of a step (the plan's last level); packed now or on threads.
    for name in ("limit_masks", "child_limit_masks"):
        real = getattr(limit_module, name)
        monkeypatch.setattr(limit_module, name, lambda *a, real=real, **k: built.append(1) or real(*a, **k))
    for name in ("from_masks", "from_masks_async"):
        real = getattr(stencils_module.LimitStencils, name).__func__
        monkeypatch.setattr(stencils_module.LimitStencils, name,
                            classmethod(lambda cls, *a, real=real, **k: packed.append(1) or real(cls, *a, **k)))
    v, f = perturbed("tetrahedron")
    p = sj.plan(f, "loop", 2, tangents=True)
    assert (len(built), len(packed)) == (1, 1)
    for _ in range(3):
        p.tangents(v), p.normals(v), jax.jit(lambda q, c: q.normals(c))(p, v)
    plain = sj.plan(f, "loop", 2)
    assert (len(built), len(packed)) == (1, 1)
    # A plan built without them still answers (outside scripts call plan.normals), but says each
    # time that it rebuilds the masks and what builds them once.
    with pytest.warns(PerformanceWarning, match=r"every call.*tangents=True.*with_tangent_masks") as warned:
        np.testing.assert_array_equal(np.asarray(plain.normals(v)), np.asarray(p.normals(v)))
        plain.tangents(v)
    assert [w.filename for w in warned] == [__file__] * 2  # the caller's lines
    with pytest.warns(PerformanceWarning, match="with_tangent_masks"):
        jax.jit(lambda c: plain.normals(c))(v)
    assert (len(built), len(packed)) == (4, 4)
    q = plain.with_tangent_masks()
    assert (len(built), len(packed)) == (5, 5) and q.with_tangent_masks() is q
    for _ in range(3):
        q.tangents(v), q.normals(v)
    assert (len(built), len(packed)) == (5, 5)
    np.testing.assert_array_equal(np.asarray(q.normals(v)), np.asarray(p.normals(v)))


def test_plan_info_is_frozen_data():
    """A plan's static info is frozen and holds no functions (nothing fills it in later); it
    compares equal across meshes of the same sizes, whatever masks it holds."""
    import dataclasses

    v, f = perturbed("tetrahedron")
    p, t = sj.plan(f, "loop", 1), sj.plan(f, "loop", 1, tangents=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.info.limit = t.info.limit
    for info in (p.info, t.info, p.with_tangent_masks().info):
        assert not any(callable(getattr(info, fl.name)) for fl in dataclasses.fields(info))
    assert p.info == t.info == p.with_tangent_masks().info and p.info.limit is None and t.info.limit is not None
    assert hash(p.info) == hash(t.info)


def test_tangents_option_errors():
    v, f = perturbed("icosahedron")
    with pytest.raises(OptionError, match="tangents must be"):
        sj.plan(f, "loop", 1, tangents="yes")
    with pytest.raises(OptionError, match="butterfly"):
        sj.plan(f, "butterfly", 1, tangents=True)
    with pytest.raises(OptionError, match="no limit masks"):
        sj.plan(f, "sqrt3", 1, tangents=True)


# ------------------------------------------------------------------------- plans and jax
def test_limit_plan_evaluations_matrix_batch_and_dtypes():
    v, f = perturbed("tetrahedron")
    a = sj.plan(f, "loop", 2, limit=True)
    b = sj.plan(f, "loop", 2, limit=True, evaluation="factorised")
    np.testing.assert_allclose(np.asarray(a(v)), np.asarray(b(v)), atol=1e-13)
    np.testing.assert_allclose(np.asarray(a(v)), a.matrix() @ v, atol=1e-13)
    assert a.matrix().shape == (a.n_out, a.n_in)
    np.testing.assert_allclose(a.matrix().sum(axis=1), 1, atol=1e-13)  # affine
    batch = np.stack([v, 2 * v + 1])
    out = np.asarray(a(batch))
    np.testing.assert_allclose(out[1], 2 * out[0] + 1, atol=1e-12)
    assert np.asarray(a.normals(batch)).shape == (2, a.n_out, 3)
    lo = sj.plan(f, "loop", 1, limit=True, dtype=jnp.float32)
    assert lo(v.astype(np.float32)).dtype == jnp.float32
    assert lo.normals(v.astype(np.float32)).dtype == jnp.float32


def test_jit_vmap_and_traced_plans():
    v, f = perturbed("tetrahedron")
    p = sj.plan(f, "loop", 1, limit=True)
    jitted = jax.jit(lambda plan, c: plan.normals(c))
    np.testing.assert_allclose(np.asarray(jitted(p, v)), np.asarray(p.normals(v)), atol=1e-14)
    np.testing.assert_allclose(np.asarray(jax.vmap(p.normals)(jnp.stack([v, v]))[1]), np.asarray(p.normals(v)), atol=1e-14)
    plain = sj.plan(f, "loop", 1)
    with pytest.raises(OptionError, match="with_tangent_masks"):
        jitted(plain, v)
    np.testing.assert_allclose(np.asarray(jitted(plain.with_tangent_masks(), v)), np.asarray(p.normals(v)), atol=1e-14)
    t = sj.plan(f, "loop", 1, tangents=True)
    np.testing.assert_array_equal(np.asarray(jitted(t, v)), np.asarray(jitted(plain.with_tangent_masks(), v)))
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda c: t.normals(c))(v)), np.asarray(t.normals(v)))
    # with_tangent_masks and tangents=True keep the plan's outputs.
    np.testing.assert_allclose(np.asarray(plain.with_tangent_masks()(v)), np.asarray(plain(v)), atol=0)
    np.testing.assert_allclose(np.asarray(t(v)), np.asarray(plain(v)), atol=0)


def test_gradients():
    """Limit positions, tangents and normals are differentiable in the cage (reverse mode against
    finite differences, float64)."""
    v, f = perturbed("tetrahedron")
    p = sj.plan(f, "loop", 1, limit=True)
    c = jnp.asarray(v)
    check_grads(p, (c,), order=1, modes=["rev", "fwd"])
    check_grads(lambda x: p.tangents(x)[1] + p.normals(x), (c,), order=1, modes=["rev"])


def test_learnable_beta_tangents_and_the_limit_option():
    """Tangent masks do not depend on beta, so learnable-beta plans have normals; the limit
    mask does (nonlinearly), so ``limit=True`` with learnable parameters is refused."""
    v, f = perturbed("tetrahedron")
    learn = sj.plan(f, "loop", 1, learnable_beta=True, tangents=True)
    fixed = sj.plan(f, "loop", 1, tangents=True)
    np.testing.assert_allclose(np.asarray(learn.normals(v)), np.asarray(fixed.normals(v)), atol=1e-14)
    g = jax.grad(lambda b: jnp.sum(learn.normals(v, beta=b)[:, 2]))(learn.beta)
    assert np.all(np.isfinite(np.asarray(g)))
    with pytest.raises(OptionError, match="learnable"):
        sj.plan(f, "loop", 1, limit=True, learnable_beta=True)
    with pytest.raises(OptionError, match="limit must be"):
        sj.plan(f, "loop", 1, limit="yes")


def test_unreferenced_vertices():
    """A vertex with no faces is its own limit, with a zero normal."""
    v, f = perturbed("tetrahedron")
    v = np.concatenate([v, [[5.0, 5.0, 5.0]]])
    m = limit_masks(sj.plan(f, "loop", 0, limit=True, n_vertices=5))
    np.testing.assert_allclose((m.position @ v)[4], v[4])
    assert m.tangent1.getrow(4).nnz == 0 and m.tangent2.getrow(4).nnz == 0
    zero = jnp.zeros((1, 3))
    np.testing.assert_allclose(np.asarray(unit_normals(zero, zero)), 0)
    g = jax.grad(lambda t: jnp.sum(unit_normals(t, zero + jnp.array([0.0, 1.0, 0.0]))))(zero)
    assert np.all(np.isfinite(np.asarray(g)))  # no NaN through the zero-length branch


# ---------------------------------------------------------------------- other schemes
INTERPOLATING = [s for s in ("butterfly", "kobbelt", "midpoint") if s in SCHEMES]


@pytest.mark.parametrize("scheme", INTERPOLATING)
def test_interpolating_schemes_are_their_own_limit(scheme):
    """Their old vertices are kept at every level, so they are limit points: ``limit=True``
    changes nothing; tangents are refused with the reason."""
    v, f = (cube() if SCHEMES[scheme].ARITY == (4,) else perturbed("icosahedron"))
    p = sj.plan(f, scheme, 1)
    m = p.matrix().tocsr()[: len(v)]
    assert (m - sj_identity(len(v), m.shape[1])).count_nonzero() == 0
    lim = sj.plan(f, scheme, 1, limit=True)
    np.testing.assert_allclose(np.asarray(lim(v)), np.asarray(p(v)), atol=0)
    with pytest.raises(OptionError, match=scheme):
        lim.normals(v)


def sj_identity(n, cols):
    import scipy.sparse as sp

    return sp.eye(n, cols, format="csr")


@pytest.mark.parametrize("scheme", sorted(set(SCHEMES) - {"loop", CC, *INTERPOLATING}))
def test_other_schemes_have_no_limit_masks(scheme):
    v, f = (cube() if SCHEMES[scheme].ARITY in ((4,), None) else perturbed("icosahedron"))
    with pytest.raises(OptionError, match="no limit masks"):
        sj.plan(f, scheme, 1, limit=True)
