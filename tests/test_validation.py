"""Bad input gets a specific SubdivError that names the offending face, edge or vertex."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import bowtie, grid, perturbed

import subdiv_jax as sj
from subdiv_jax import errors


def test_every_error_is_a_value_error():
    for name in dir(errors):
        cls = getattr(errors, name)
        if isinstance(cls, type) and issubclass(cls, Exception) and not issubclass(cls, Warning):
            assert issubclass(cls, errors.SubdivError) and issubclass(cls, ValueError)


@pytest.mark.parametrize(
    "faces, error, pattern",
    [
        ([[0, 1, 7]], errors.FaceIndexError, r"face 0 refers to vertex 7, but there are only 4"),
        ([[0, 1, 2], [0, -3, 1]], errors.FaceIndexError, r"face 1 has a negative vertex index"),
        ([[0, 1, 2], [2, 1, 1]], errors.DegenerateFaceError, r"face 1 uses vertex 1 more than once"),
        (np.zeros((0, 3), int), errors.EmptyMeshError, r"no faces"),
        ([[0, 1]], errors.DegenerateFaceError, r"face 0 has 2 corners"),
        ([[0, 1, 2, 3]], errors.FaceArityError, r"'loop' takes faces with 3 corners, but face 0 has 4"),
        ([[0, 1, 2], [0, 1, 3]], errors.OrientationError, r"faces 0 and 1 both traverse edge \(0 -> 1\)"),
        ([[0, 1, 2], [1, 0, 3], [0, 1, 4]], errors.NonManifoldEdgeError, r"edge \(0, 1\) is shared by 3 faces \[0, 1, 2\]"),
        ([[0.5, 1, 2]], errors.FaceIndexError, r"integers"),
        ([[0.0, 1, 2], [0, -1e30, 1]], errors.FaceIndexError, r"face 1 has a negative vertex index: -1e\+30"),
    ],
)
@pytest.mark.filterwarnings("error")  # one clear error, no numpy warning on the way
def test_bad_faces(faces, error, pattern):
    n = 5 if "7" not in str(faces) else 4
    with pytest.raises(error, match=pattern):
        sj.plan(faces, "loop", 1, n_vertices=n)


def test_padded_faces_and_lists_are_read():
    f = sj.as_faces([[0, 1, 2, 3], [3, 2, 4]])
    assert f.sizes.tolist() == [4, 3]
    np.testing.assert_array_equal(f.as_array(), [[0, 1, 2, 3], [3, 2, 4, -1]])
    g = sj.as_faces(np.array([[0, 1, 2, 3], [3, 2, 4, -1]]))
    np.testing.assert_array_equal(g.corners, f.corners)
    with pytest.raises(errors.FaceIndexError, match="padding"):
        sj.as_faces(np.array([[0, -1, 2, 3]]))


def test_nan_and_inf_coordinates_are_refused():
    v, f = perturbed("cube")
    bad = v.copy()
    bad[5, 1] = np.nan
    with pytest.raises(errors.NonFiniteError, match="vertex 5"):
        sj.subdivide(bad, f, "loop", 1)
    bad[5, 1] = np.inf
    with pytest.raises(errors.NonFiniteError, match="vertex 5"):
        sj.subdivide(jnp.asarray(bad), f, "loop", 1)


def test_wrong_vertex_count_at_apply_time():
    v, f = perturbed("cube")
    p = sj.plan(f, "loop", 1)
    with pytest.raises(errors.VertexCountError, match=r"\[\.\.\., 8, C\].*got shape \(7, 3\)"):
        p(v[:7])
    with pytest.raises(errors.VertexCountError):
        p(v[:, 0])


@pytest.mark.parametrize(
    "kwargs, error, pattern",
    [
        (dict(creases=[[0, 24]]), errors.SharpnessError, r"crease 0 \[0, 24\] is not an edge"),
        (dict(creases=[[0, 99]]), errors.SharpnessError, r"outside"),
        (dict(creases=[[0, 1]], crease_sharpness=[-1.0]), errors.SharpnessError, r"must be >= 0"),
        (dict(creases=[[0, 1]], crease_sharpness=[np.nan]), errors.SharpnessError, r"NaN"),
        (dict(creases=[[0, 1], [1, 2]], crease_sharpness=[1.0]), errors.SharpnessError, r"1 values for 2 creases"),
        (dict(corners=[30]), errors.SharpnessError, r"corner 0 is vertex 30"),
        (dict(boundary="none"), errors.OptionError, r"boundary must be one of"),
        (dict(beta="stam"), errors.OptionError, r"beta must be"),
        (dict(beta=[0.1, 0.2]), errors.OptionError, r"every valence up to 6"),
        (dict(evaluation="lazy"), errors.OptionError, r"evaluation"),
        (dict(learnable_beta=True, evaluation="factorised"), errors.OptionError, r"learnable"),
    ],
)
def test_bad_options(kwargs, error, pattern):
    _, f = grid(5)
    with pytest.raises(error, match=pattern):
        sj.plan(f, "loop", 1, **kwargs)


def test_non_manifold_warning_points_at_the_call():
    """sj.plan and sj.evaluator share the warning (subdiv_jax.prepared): it names the caller's line."""
    _, f = bowtie()
    for build in (lambda: sj.plan(f, "loop", 1), lambda: sj.evaluator(f, "loop")):
        with pytest.warns(errors.NonManifoldVertexWarning, match=r"several fans of faces meet there\) .*\[0\]") as record:
            build()
        assert record[0].filename == __file__


def test_bad_scheme_and_levels():
    _, f = grid(3)
    with pytest.raises(errors.OptionError, match="unknown scheme"):
        sj.plan(f, "bogus", 1)
    for levels in (-1, 1.5, True):
        with pytest.raises(errors.OptionError, match="levels"):
            sj.plan(f, "loop", levels)


def test_beta_argument_checks():
    v, f = perturbed("cube")
    with pytest.raises(errors.OptionError, match="learnable_beta"):
        sj.plan(f, "loop", 1)(v, beta=jnp.zeros(7))
    p = sj.plan(f, "loop", 1, learnable_beta=True)
    with pytest.raises(errors.OptionError, match="shape"):
        p(v, beta=jnp.zeros(3))


def test_trimesh_input():
    import trimesh

    m = trimesh.creation.icosahedron()
    p = sj.plan(m, "loop", 1)
    assert p.n_in == 12 and p.faces.shape == (80, 3)


# --- values that used to be truncated or crash (reliability) ---------------------------------

@pytest.mark.parametrize(
    "faces, match",
    [
        ([[0, 1, 2], [1, 2, 3, 4.7]], "must be integers, got 4.7"),
        ([[0, 1, 2], [1, 2, "3", 4]], "must be integers"),
        ([[0, 1, 2], None], "face 1 is not a list"),
        ([[0, 1, 2], [1, 2, 2**62]], "int32 index range"),
        ([[0, 1, 2**40]], "int32 index range"),
        (np.array([["0", "1", "2"]]), "must be integers"),
        ([[0, 1.5, 2]], "must be integers, got 1.5"),
    ],
)
def test_face_values_are_checked_not_truncated(faces, match):
    with pytest.raises(sj.errors.FaceIndexError, match=match):
        sj.plan(faces, "loop", 1)


@pytest.mark.parametrize("n", [6.5, True, 0, 2**40])
def test_vertex_count_is_checked(n):
    with pytest.raises(sj.errors.VertexCountError, match="n_vertices must be an integer"):
        sj.plan([[0, 1, 2]], "loop", 1, n_vertices=n)


def test_scheme_must_be_a_name():
    with pytest.raises(sj.errors.OptionError, match="unknown scheme"):
        sj.plan([[0, 1, 2]], ["loop"], 1)


def test_size_is_refused_before_any_work():
    import time

    t = time.perf_counter()
    with pytest.raises(sj.errors.OptionError, match="20 levels would make more than 100,000,000 faces"):
        sj.plan([[0, 1, 2]], "loop", 20)
    assert time.perf_counter() - t < 5.0  # refused, not attempted


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e300])
def test_cages_that_cannot_be_computed_are_refused(bad):
    import jax

    p = sj.plan([[0, 1, 2], [0, 2, 3]], "loop", 1)
    cage = np.zeros((4, 3))
    cage[2, 1] = bad
    with jax.enable_x64(False):
        q = sj.plan([[0, 1, 2], [0, 2, 3]], "loop", 1)
        with pytest.raises(sj.errors.NonFiniteError, match="first at vertex 2"):
            q(cage)
    if np.isfinite(bad):  # float64 holds 1e300 when x64 is on
        assert np.isfinite(np.asarray(p(cage))).all()
    else:
        with pytest.raises(sj.errors.NonFiniteError, match="first at vertex 2"):
            p(cage)


@pytest.mark.parametrize(
    "tags, match",
    [
        (dict(creases=[[0, 1.5]]), "integer vertex indices"),
        (dict(creases=[0, 1, 2]), "vertex pairs"),
        (dict(creases=[["a", "b"]]), "integer vertex indices"),
        (dict(corners=[0.5]), "integer vertex indices"),
    ],
)
def test_tags_are_checked_not_truncated(tags, match):
    with pytest.raises(sj.errors.SharpnessError, match=match):
        sj.plan([[0, 1, 2], [0, 2, 3]], "loop", 1, **tags)


@pytest.mark.parametrize("beta", [-0.1, 0.5, [0, 0.1, 0.1, 0.5, 0.1, 0.1, 0.1]])
def test_loop_beta_range(beta):
    with pytest.raises(sj.errors.OptionError, match="must be a convex combination"):
        sj.plan([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]], "loop", 1, beta=beta)


def test_evaluator_and_traced_cages_refuse_non_finite_values():
    import jax
    import jax.numpy as jnp

    faces = [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]
    cage = np.eye(4, 3)
    cage[1, 2] = np.nan
    ev = sj.evaluator(faces, "loop")
    with pytest.raises(sj.errors.NonFiniteError, match="first at vertex 1"):
        ev(cage, np.zeros(1, int), np.full((1, 2), 0.25))
    p = sj.plan(faces, "loop", 1)
    f = jax.jit(lambda c: p(sj.finite_checked(c)))
    assert np.isfinite(np.asarray(f(jnp.asarray(np.eye(4, 3))))).all()
    with pytest.raises(Exception, match="NaN or infinite"):
        f(jnp.asarray(cage)).block_until_ready()


# --------------------------------------------------------------------------- scheme objects
def _quad_grid(n=4):
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="xy")
    v = np.stack([xs, ys, 0.1 * np.sin(3 * xs) * np.cos(2 * ys)], -1).reshape(-1, 3)
    f = [[j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i] for j in range(n - 1) for i in range(n - 1)]
    return v, np.array(f)


@pytest.mark.parametrize(
    "make, name, options, mesh",
    [
        (lambda: sj.Loop(beta="warren"), "loop", dict(beta="warren"), "tri"),
        (lambda: sj.CatmullClark(), "catmull_clark", {}, "quad"),
        (lambda: sj.Butterfly(tension=0.02), "butterfly", dict(tension=0.02), "tri"),
    ],
)
def test_a_scheme_object_gives_the_plan_of_its_name_and_options(make, name, options, mesh):
    v, f = perturbed("bumpy_grid") if mesh == "tri" else _quad_grid()
    creases = [[7, 8], [8, 9]] if mesh == "tri" else [[5, 6], [6, 10]]  # interior edges
    tags = dict(creases=creases, crease_sharpness=[1.5, 2.5], corners=[0])
    by_name = sj.plan(f, name, 2, **tags, **options)
    by_object = sj.plan(f, make(), 2, **tags)
    assert by_object.scheme == name and by_object.info.options == by_name.info.options
    assert (by_object.matrix() != by_name.matrix()).nnz == 0
    np.testing.assert_array_equal(np.asarray(by_object(v)), np.asarray(by_name(v)))
    if name != "butterfly":
        lim = dict(limit=True, **tags)
        np.testing.assert_array_equal(np.asarray(sj.plan(f, make(), 1, **lim)(v)), np.asarray(sj.plan(f, name, 1, **lim, **options)(v)))


def test_a_scheme_object_takes_the_options_it_was_not_given():
    v, f = perturbed("bumpy_grid")
    a = sj.plan(f, sj.Loop(beta="warren"), 1, learnable_beta=True)
    b = sj.plan(f, "loop", 1, beta="warren", learnable_beta=True)
    np.testing.assert_array_equal(np.asarray(a.params["beta"]), np.asarray(b.params["beta"]))
    np.testing.assert_array_equal(np.asarray(a(v)), np.asarray(b(v)))


def test_a_scheme_object_and_the_same_keyword_option_is_an_option_error():
    _, f = perturbed("bumpy_grid")
    with pytest.raises(errors.OptionError, match="'beta'"):
        sj.plan(f, sj.Loop(beta="warren"), 1, beta="loop")
    with pytest.raises(errors.OptionError, match="'beta'"):
        sj.evaluator(f, sj.Loop(beta="warren"), beta="warren")
    with pytest.raises(errors.OptionError, match="takes no arguments"):
        sj.plan(f, "catmull_clark", 1, beta="loop")


def test_a_scheme_object_gives_the_evaluator_of_its_name():
    v, f = perturbed("bumpy_grid")
    rng = np.random.default_rng(0)
    uv = rng.random((20, 2)) / 2
    a = sj.evaluator(f, sj.Loop(beta="warren"))
    b = sj.evaluator(f, "loop", beta="warren")
    fid = rng.integers(0, a.n_ptex, 20)
    np.testing.assert_array_equal(np.asarray(a(v, fid, uv)), np.asarray(b(v, fid, uv)))


def test_the_scheme_constants_come_from_the_traits():
    import sys

    from subdiv_jax.schemes import SCHEMES

    plan_module = sys.modules["subdiv_jax.plan"]
    assert set(plan_module.SHARPNESS_SCHEMES) == {"loop", "catmull_clark"}
    assert sj.analysis.DUAL_SCHEMES == {"doo_sabin", "midedge", "biquartic"}
    assert set(sj.limit.INTERPOLATING) == {"butterfly", "kobbelt", "midpoint"}
    assert set(sj.ptex.SCHEMES) == {"loop", "catmull_clark"}
    for name, cls in SCHEMES.items():
        assert cls.NAME == name and cls.has_limit_masks() == (name in {"loop", "catmull_clark"} or cls.INTERPOLATING is not None)
        assert getattr(sj, cls.__name__) is cls
