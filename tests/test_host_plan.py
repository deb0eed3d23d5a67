"""subdiv_jax.host_plan: a plan's host half (faces, composed matrix) without device tables."""

import jax
import numpy as np
import pytest

import subdiv_jax as sj
from subdiv_jax.errors import OptionError
from subdiv_jax.host_plan import host_plan

TRIANGLES = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [5, 2, 1], [5, 3, 2], [5, 4, 3], [5, 1, 4]])
QUADS = np.array([[0, 1, 2, 3], [4, 7, 6, 5], [0, 4, 5, 1], [1, 5, 6, 2], [2, 6, 7, 3], [3, 7, 4, 0]])
OPEN = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4]])  # a fan with a boundary


def _same_bits(a, b) -> bool:
    return (a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a.indptr, b.indptr)
            and np.array_equal(a.indices, b.indices) and np.array_equal(a.data.view(np.uint8), b.data.view(np.uint8)))


@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize("faces, scheme, options", [
    (TRIANGLES, "loop", {}),
    (TRIANGLES, "loop", dict(creases=[[0, 1], [1, 2]], crease_sharpness=[1.5, np.inf])),
    (TRIANGLES, "loop", dict(learnable_beta=True)),
    (OPEN, "loop", dict(boundary="edge_and_corner")),
    (QUADS, "catmull_clark", dict(corners=[0], corner_sharpness=[2.0])),
    (TRIANGLES, "butterfly", {}),
    (QUADS, "doo_sabin", {}),
])
@pytest.mark.parametrize("levels", [0, 1, 3])
def test_host_plan_is_the_plans_host_half(faces, scheme, options, levels, x64):
    """The faces of every level, sizes, report and ``matrix()`` of ``sj.plan`` with the same
    arguments, to the bit and in its storage order, with no device array in sight."""
    with jax.enable_x64(x64):
        plan = sj.plan(faces, scheme, levels, **options)
        host = host_plan(faces, scheme, levels, **options)
    assert (host.n_in, host.n_out, host.levels, host.report) == (plan.n_in, plan.n_out, plan.levels, plan.report)
    for level in range(levels + 1):
        expected = np.asarray(plan.faces_at(level))
        assert host.faces_at(level).dtype == expected.dtype
        np.testing.assert_array_equal(host.faces_at(level), expected)
    np.testing.assert_array_equal(host.faces, np.asarray(plan.faces))
    assert _same_bits(host.matrix(), plan.matrix())
    assert host.info.host_levels is None
    assert not any(isinstance(v, jax.Array) for v in vars(host).values())


def test_host_plan_matrix_is_one_read_only_matrix():
    """``matrix()`` is composed once: the same matrix at every call, which cannot be changed in place."""
    host = host_plan(TRIANGLES, "loop", 2)
    m = host.matrix()
    assert host.matrix() is m
    with pytest.raises(ValueError, match="read-only"):
        m.data[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        m.indices.sort()
    assert _same_bits(m.sorted_indices(), sj.plan(TRIANGLES, "loop", 2).matrix().sorted_indices())


def test_host_plan_refuses_what_plan_refuses():
    with pytest.raises(OptionError, match="levels"):
        host_plan(TRIANGLES, "loop", -1)
    with pytest.raises(OptionError, match="unknown scheme"):
        host_plan(TRIANGLES, "nope", 1)
    with pytest.raises(OptionError, match="level must be in"):
        host_plan(TRIANGLES, "loop", 1).faces_at(2)
