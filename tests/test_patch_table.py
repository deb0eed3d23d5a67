"""The device patch table (subdiv_jax.patch_table): equal to the evaluator's host path on every
kind of patch, derivatives against finite differences, cage rows against autodiff, float32,
one compiled program per query count.

References: the host path of the evaluator (``ev.stencil``: per query, the patch found on the
host, tests/test_evaluator.py checks it against OpenSubdiv and the limit masks); central finite
differences; ``jax.jacfwd``.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, bumpy_quad_grid, grid, valence_3_and_8

import subdiv_jax as sj
from subdiv_jax import patch_build
from subdiv_jax.errors import OptionError, ParameterError
from subdiv_jax.evaluator.queries import to_level
from subdiv_jax.io import load_mesh

CC = "catmull_clark"
DATA = Path(sj.__file__).parent / "data"


def quad_grid(n=6, seed=0):
    return bumpy_quad_grid(n, seed)


def _mixed():
    v, f = valence_3_and_8()
    return v + 0.03 * np.random.default_rng(3).standard_normal(v.shape), f


def _cc_creased():
    """Boundaries (phantom rows and corners), an infinitely sharp crease, a semi-sharp one, and
    an L-shaped hole's inner corner (a boundary vertex of valence 4: adaptive refinement)."""
    v, f, i = quad_grid(6)
    keep = ~np.isin(np.arange(len(f)), [24])  # the face at the top-right corner region
    f = f[keep]
    creases = [[i[2, x], i[2, x + 1]] for x in range(5)] + [[i[0, 3], i[1, 3]]]
    return v, f, dict(creases=creases, crease_sharpness=[np.inf] * 5 + [1.5], n_vertices=len(v))


def _loop_creased():
    """An interior infinitely sharp crease from boundary to boundary (phantom patches on both
    sides), a semi-sharp row and a dart."""
    v, f = grid(6, bumpy=True)
    creases = [[6 * 2 + x, 6 * 2 + x + 1] for x in range(5)] + [[6 * 4 + x, 6 * 4 + x + 1] for x in range(5)]
    creases += [[6 * 3 + 1, 6 * 3 + 2]]
    return v, f, dict(creases=creases, crease_sharpness=[np.inf] * 5 + [1.5] * 5 + [np.inf])


def mesh(name):
    if name == "spot_cc":
        v, f = load_mesh(DATA / "spot_control_mesh.obj")
        return v, f, CC, {}
    if name == "spot_loop":
        v, f = load_mesh(DATA / "spot_triangulated.obj")
        return v, f, "loop", {}
    if name == "cube":
        return CUBE_V, CUBE_F, CC, {}
    if name == "mixed_cc":
        return (*_mixed(), CC, {})
    if name == "mixed_loop":
        return (*_mixed(), "loop", {})
    if name == "creased_cc":
        v, f, o = _cc_creased()
        return v, f, CC, o
    v, f, o = _loop_creased()
    return v, f, "loop", o


MESHES = ["spot_cc", "spot_loop", "cube", "mixed_cc", "mixed_loop", "creased_cc", "creased_loop"]
# One query count for the whole file: XLA compiles a table program per query count (and order,
# dtype), and a table program takes seconds to compile; with one count the tests of a mesh share
# them. (3000: the count the host-path comparison needs to reach every patch kind.)
N = 3000


@cache
def _evaluator(name, max_depth=None):
    """The evaluator of a mesh of :func:`mesh`, built once for the file (building its patch table
    is seconds of host work on the creased meshes)."""
    v, f, scheme, opts = mesh(name)
    if max_depth is not None:
        opts = dict(opts, max_depth=max_depth)
    return sj.evaluator(f, scheme, **opts)


@pytest.fixture(autouse=True, scope="module")
def _evaluators_freed():
    yield
    _evaluator.cache_clear()


def queries(ev, n=N, seed=0, near=0.25):
    """Random queries, a fraction ``near`` of them close to a corner (Stam's deep levels, the
    adaptive chains at irregular vertices)."""
    rng = np.random.default_rng(seed)
    fid = rng.integers(0, ev.n_ptex, n)
    uv = 0.02 + 0.96 * rng.random((n, 2))
    k = rng.random(n) < near
    uv[k] = uv[k] * 2.0 ** -rng.integers(1, 20, (k.sum(), 1))
    if ev.scheme == "loop":
        uv = np.where(uv.sum(1, keepdims=True) > 0.99, 0.99 - uv, uv).clip(0.0)
    return fid, uv


def _kinds(ev, fid, uv):
    """Per query, the host's patch kind at the isolation level: 0 regular, 1 Stam, 2 adaptive,
    and whether the regular patch has phantom points."""
    face, _ = to_level(ev, fid, uv)
    return ev._kind[face], ev._sides[face].any(axis=1)


def _size(v):
    return float(np.linalg.norm(np.ptp(np.asarray(v), axis=0)))


@pytest.mark.parametrize("name", MESHES)
def test_equals_the_host_path_on_every_patch_kind(name):
    v, _, _, _ = mesh(name)
    ev = _evaluator(name)
    fid, uv = queries(ev)
    kind, phantom = _kinds(ev, fid, uv)
    if name.startswith("creased"):
        assert {0, 2} <= set(kind.tolist()) and phantom.any()
    else:  # the cube at level 1: every face has an extraordinary corner
        assert {0, 1} <= set(kind.tolist()) | ({0} if name == "cube" else set())
    st = ev.stencil(fid, uv)
    ref = [np.asarray(x) for x in st.derivatives(v, uv)]
    pos, (du, dv) = (jax.tree_util.tree_map(np.asarray, x) for x in ev.patch_table.evaluate(v, fid, uv))
    size = _size(v)
    np.testing.assert_allclose(pos, ref[0], rtol=0, atol=1e-12 * size)
    # The parametric derivatives are differences of control points times the local scale
    # 2^(level) of the patch: rounding (1e-16 of the cage) grows with it in both paths.
    scale = np.abs(np.asarray(st.affine)[: len(fid), :, :2]).max(axis=(1, 2))[:, None]
    dmax = max(np.abs(ref[1]).max(), np.abs(ref[2]).max())
    for got, want in ((du, ref[1]), (dv, ref[2])):
        assert np.all(np.abs(got - want) <= 1e-12 * dmax + 2e-15 * scale * size)


@pytest.mark.parametrize("name", ["mixed_cc", "creased_cc", "mixed_loop", "creased_loop"])
def test_evaluator_calls_use_the_table(name):
    """``ev(...)``, ``ev.derivatives`` and ``ev.normals`` (now on the table) against the stencil."""
    v, _, _, _ = mesh(name)
    ev = _evaluator(name)
    fid, uv = queries(ev, seed=1)
    st = ev.stencil(fid, uv)
    np.testing.assert_allclose(np.asarray(ev(v, fid, uv)), np.asarray(st(v, uv)), atol=1e-12 * _size(v))
    p, du, dv = ev.derivatives(v, fid, uv)
    _, du0, dv0 = st.derivatives(v, uv)
    scale = np.abs(np.asarray(st.affine)[: len(fid), :, :2]).max(axis=(1, 2))[:, None]
    assert np.all(np.abs(np.asarray(du) - np.asarray(du0)) <= 1e-12 + 2e-15 * scale * _size(v))
    assert np.all(np.abs(np.asarray(dv) - np.asarray(dv0)) <= 1e-12 + 2e-15 * scale * _size(v))


@pytest.mark.parametrize("max_depth", [0, 3])
def test_fallback_leaves_at_max_depth_equal_the_host_path(max_depth):
    """At ``max_depth`` the host interpolates corner limit points; the table's leaves there do
    the same (queries close to the irregular boundary vertex reach them)."""
    v, _, _ = _cc_creased()
    ev = _evaluator("creased_cc", max_depth)
    fid, uv = queries(ev, seed=2, near=0.5)
    st = ev.stencil(fid, uv)
    for a, b in zip(ev.patch_table.evaluate(v, fid, uv), [st.derivatives(v, uv)[0], st.derivatives(v, uv)[1:]]):
        jax.tree_util.tree_map(lambda x, y: np.testing.assert_allclose(x, y, atol=1e-11), a, b)


@pytest.mark.parametrize("name", ["mixed_cc", "creased_cc", "mixed_loop", "creased_loop"])
def test_first_and_second_derivatives_match_finite_differences(name):
    v, _, _, _ = mesh(name)
    table = _evaluator(name).patch_table
    rng = np.random.default_rng(4)
    fid = rng.integers(0, table.n_ptex, N)
    uv = 0.1 + 0.3 * rng.random((N, 2))
    pos, d1, d2 = table.evaluate(v, fid, uv, order=2)
    h = 1e-5
    ev_ = lambda x, order: table.evaluate(v, fid, x, order=order)  # noqa: E731
    for axis, d in ((0, d1[0]), (1, d1[1])):
        e = np.zeros(2)
        e[axis] = h
        fd = (np.asarray(ev_(uv + e, 0)) - np.asarray(ev_(uv - e, 0))) / (2 * h)
        np.testing.assert_allclose(np.asarray(d), fd, atol=1e-6 * np.abs(fd).max())
    e_u, e_v = np.array([h, 0.0]), np.array([0.0, h])
    du_p, du_m = ev_(uv + e_u, 1)[1], ev_(uv - e_u, 1)[1]
    dv_p, dv_m = ev_(uv + e_v, 1)[1], ev_(uv - e_v, 1)[1]
    for got, fd in (
        (d2[0], (du_p[0] - du_m[0]) / (2 * h)),
        (d2[1], (dv_p[0] - dv_m[0]) / (2 * h)),  # d/dv of d/du
        (d2[1], (du_p[1] - du_m[1]) / (2 * h)),  # d/du of d/dv
        (d2[2], (dv_p[1] - dv_m[1]) / (2 * h)),
    ):
        np.testing.assert_allclose(np.asarray(got), np.asarray(fd), atol=1e-5 * np.abs(np.asarray(fd)).max())


@pytest.mark.parametrize("name", ["mixed_cc", "creased_cc", "mixed_loop", "creased_loop"])
def test_cage_weights_are_the_gradient_rows(name):
    """``pos = sum w cage[index]`` and the Jacobians of pos, d/du, d/dv with respect to the cage
    (jax.jacfwd) are the rows w, w_u, w_v."""
    v, _, _, _ = mesh(name)
    ev = _evaluator(name)
    table = ev.patch_table
    fid, uv = queries(ev, seed=5)
    index, w, w_u, w_v = (np.asarray(x) for x in table.cage_weights(fid, uv))
    assert index.dtype == np.int32 and index.shape == w.shape == w_u.shape == w_v.shape
    cage1 = jnp.asarray(v[:, :1])  # one channel: d out[m] / d cage[j] is a [M, V] matrix

    def dense(rows):
        out = np.zeros((len(fid), len(v)))
        np.add.at(out, (np.repeat(np.arange(len(fid)), index.shape[1]), index.reshape(-1)), rows.reshape(-1))
        return out

    def rows_of(c):
        pos, (du, dv) = table.evaluate(c, fid, uv)
        return jnp.stack([pos[:, 0], du[:, 0], dv[:, 0]])

    jac = jax.jacfwd(rows_of)(cage1)
    jac = np.asarray(jac)[..., 0]  # [3, M, V]
    for rows, j in zip((w, w_u, w_v), jac):
        np.testing.assert_allclose(dense(rows), j, atol=1e-12 * max(1.0, np.abs(j).max()))
    pos = (w[:, :, None] * v[index]).sum(1)
    np.testing.assert_allclose(pos, np.asarray(table.evaluate(v, fid, uv, order=0)), atol=1e-13 * _size(v))


def test_gradient_with_respect_to_uv_is_the_derivative():
    v, _ = _mixed()
    table = _evaluator("mixed_cc").patch_table
    rng = np.random.default_rng(6)
    fid = rng.integers(0, table.n_ptex, N)
    uv = jnp.asarray(0.1 + 0.8 * rng.random((N, 2)))
    w = jnp.asarray(rng.standard_normal((N, 3)))
    g = jax.grad(lambda x: (table.evaluate(v, fid, x, order=0) * w).sum())(uv)
    _, (du, dv) = table.evaluate(v, fid, uv)
    np.testing.assert_allclose(g, np.stack([(du * w).sum(1), (dv * w).sum(1)], 1), atol=1e-12)


@pytest.mark.parametrize("name", ["spot_cc", "creased_loop"])
def test_float32(name):
    v, _, _, _ = mesh(name)
    ev = _evaluator(name)
    table = ev.patch_table
    fid, uv = queries(ev, seed=7, near=0.1)
    p64, (du64, _) = table.evaluate(v, fid, uv)
    p32, (du32, _) = table.evaluate(jnp.asarray(v, jnp.float32), fid, jnp.asarray(uv, jnp.float32))
    assert p32.dtype == jnp.float32 and du32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(p32), np.asarray(p64), atol=1e-5 * _size(v))
    np.testing.assert_allclose(np.asarray(du32), np.asarray(du64), atol=1e-3 * np.abs(np.asarray(du64)).max())


def test_jit_with_traced_queries_compiles_once_per_size():
    v, _ = _mixed()
    table = _evaluator("mixed_cc").patch_table
    traces = []

    @jax.jit
    def run(cage, fid, uv):
        traces.append(1)
        return table.evaluate(cage, fid, uv, order=2), table.cage_weights(fid, uv)

    for seed in range(3):
        rng = np.random.default_rng(seed)
        fid = jnp.asarray(rng.integers(0, table.n_ptex, N))
        uv = jnp.asarray(rng.random((N, 2)))
        (pos, _, _), _ = run(jnp.asarray(v), fid, uv)
        np.testing.assert_allclose(np.asarray(pos), np.asarray(table.evaluate(v, fid, uv, order=0)), atol=1e-14)
    assert len(traces) == 1
    # vmap over query batches and batched cages
    batch = jnp.stack([jnp.asarray(v), 2 * jnp.asarray(v)])
    out = table.evaluate(batch, fid, uv, order=0)
    np.testing.assert_allclose(np.asarray(out[1]), 2 * np.asarray(out[0]), atol=1e-13)


def test_bad_face_ids_raise_at_once_and_under_jit():
    table = sj.evaluator(CUBE_F, CC).patch_table
    with pytest.raises(ParameterError, match=r"ptex faces 0 .. 5: face_ids\[1\] is -1"):
        table.evaluate(CUBE_V, np.array([0, -1]), np.zeros((2, 2)), order=0)
    with pytest.raises(ParameterError, match="ptex faces 0 .. 5"):
        table.cage_weights(np.array([6]), np.zeros((1, 2)))
    with pytest.raises(Exception, match="ptex faces 0 .. 5"):
        jax.jit(lambda i: table.evaluate(CUBE_V, i, jnp.zeros((1, 2)), order=0))(jnp.array([6]))


def test_unchecked_programs_carry_no_host_callback():
    """``check=False`` (ids from the walk) lowers without a callback, so the persistent
    compilation cache can keep the program; the checked one has one."""
    table = sj.evaluator(CUBE_F, CC).patch_table

    def lowered(check):
        fn = jax.jit(lambda i: table.evaluate(CUBE_V, i, jnp.zeros((1, 2)), order=0, check=check))
        return fn.lower(jnp.array([0])).as_text()

    assert "callback" in lowered(True)
    assert "callback" not in lowered(False)
    # unchecked, an out-of-range traced id is NaN, never another face's value
    unchecked = jax.jit(lambda i: table.evaluate(CUBE_V, i, jnp.full((2, 2), 0.5), order=0, check=False))
    out = np.asarray(unchecked(jnp.array([0, 6])))
    assert np.all(np.isfinite(out[0])) and np.all(np.isnan(out[1]))
    w = jax.jit(lambda i: table.cage_weights(i, jnp.full((2, 2), 0.5), check=False)[1])(jnp.array([-1, 0]))
    assert np.all(np.isnan(np.asarray(w)[0])) and np.all(np.isfinite(np.asarray(w)[1]))


def test_too_large_a_tree_keeps_the_host_path(monkeypatch):
    """Semi-sharp creases double the adaptive sub-faces per level; past MAX_TREE_NODES the table
    says so and ``ev(...)`` answers with the host path."""
    v, f, opts = _cc_creased()
    monkeypatch.setattr(patch_build, "MAX_TREE_NODES", 10)
    ev = sj.evaluator(f, CC, **opts)
    with pytest.raises(OptionError, match="max_depth"):
        ev.patch_table
    fid, uv = queries(ev, 50)
    np.testing.assert_allclose(np.asarray(ev(v, fid, uv)), np.asarray(ev.stencil(fid, uv)(v, uv)), atol=0)


@pytest.mark.parametrize("scheme", [CC, "loop"])
def test_at_an_extraordinary_vertex_the_limit_point_and_zero_derivatives(scheme):
    """At the vertex (and within 2^-60 of it) both paths give the limit point and derivatives
    exactly zero (the constant patch at a constant point; the docstring's convention)."""
    v, f = _mixed()
    ev = _evaluator("mixed_cc" if scheme == CC else "mixed_loop")
    fid, uv = ev.level_parameters(0)
    fid, uv = fid[[8, 9]], uv[[8, 9]]  # the two valence-8 apexes
    # Asked together with N - 2 other queries, so that the programs of N queries compiled for
    # this mesh serve (each query is evaluated on its own: the other rows do not change these).
    more_fid, more_uv = queries(ev, N - 2, seed=8)
    fid, uv = np.concatenate([fid, more_fid]), np.concatenate([uv, more_uv])
    pos, d1, d2 = ev.patch_table.evaluate(v, fid, uv, order=2)
    for d in (*d1, *d2, *ev.stencil(fid, uv).derivatives(v, uv)[1:]):
        assert np.all(np.asarray(d)[:2] == 0)
    lim = sj.plan(f, scheme, 1, limit=True).matrix()[[8, 9]] @ v
    np.testing.assert_allclose(np.asarray(pos)[:2], lim, atol=1e-13)
