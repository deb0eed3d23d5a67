"""What every surface scheme must satisfy, on a zoo of meshes (triangles, quads, mixed polygons,
open, closed, creased), checked the same way for all of them: the counts, rows that sum to 1,
the device apply equal to the plan's matrix, affine invariance, the factorised evaluation equal to
the level-by-level one, the gradient equal to the transposed map, and one compiled program per
mesh size. A scheme's own weights and conventions are tested in its own file."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CUBE_F, CUBE_V, bumpy_quad_grid, mixed_polygons, perturbed

import subdiv_jax as sj
from subdiv_jax.errors import OptionError
from subdiv_jax.schemes import SCHEMES

LEVELS = 2


def _creased(v, f, sharpness):
    """The mesh with the edges of its first face tagged ``sharpness``."""
    first = list(f[0])
    edges = np.array([[first[i], first[(i + 1) % len(first)]] for i in range(len(first))])
    return v, f, dict(creases=edges, crease_sharpness=[sharpness] * len(edges))


MESHES = {
    "icosahedron": lambda: (*perturbed("icosahedron"), {}),
    "valence_3_and_8": lambda: (*perturbed("valence_3_and_8"), {}),
    "open_triangles": lambda: (*perturbed("bumpy_grid"), {}),
    "creased_triangles": lambda: _creased(*perturbed("valence_3_and_8"), 2.5),
    "cube_quads": lambda: (CUBE_V + 0.03 * np.random.default_rng(2).standard_normal(CUBE_V.shape), CUBE_F, {}),
    "open_quads": lambda: (*bumpy_quad_grid(5)[:2], {}),
    "creased_quads": lambda: _creased(CUBE_V, CUBE_F, 2.5),
    "mixed_polygons": lambda: (*mixed_polygons(), {}),
}


def _takes(scheme: str, faces) -> bool:
    arity = SCHEMES[scheme].ARITY
    return arity is None or all(len(face) in arity for face in faces)


CASES = [(s, m) for s in sorted(SCHEMES) for m in MESHES if _takes(s, MESHES[m]()[1])]


@jax.jit
def _everything(levels_plan, factorised_plan, cage, weights, a, b):
    out = levels_plan(cage)
    grad = jax.vjp(levels_plan, cage)[1](weights)[0]
    return out, factorised_plan(cage), levels_plan(cage @ a.T + b), grad


def _plans(scheme, faces, options):
    """``(levels plan, factorised plan, options used)``; a scheme without semi-sharp creases must
    say so and gets infinitely sharp ones, one without crease rules must say so and gets none."""
    try:
        return sj.plan(faces, scheme, LEVELS, **options), sj.plan(faces, scheme, LEVELS, evaluation="factorised", **options), options
    except OptionError as e:
        if "only infinitely sharp" in str(e):
            return _plans(scheme, faces, dict(options, crease_sharpness=[10.0] * len(options["crease_sharpness"])))
        assert options and "crease rule" in str(e), e
        return _plans(scheme, faces, {})


@pytest.mark.parametrize("scheme, mesh", CASES)
def test_every_scheme_keeps_the_contract(scheme, mesh):
    v, f, options = MESHES[mesh]()
    p, q, used = _plans(scheme, f, options)
    m = p.matrix()
    n_out = m.shape[0]
    # counts
    assert m.shape[1] == len(v) == p.n_in and p.n_out == n_out
    last = np.asarray(p.faces_at(LEVELS))
    assert last.max() < n_out and np.setdiff1d(np.arange(n_out), last[last >= 0]).size == 0
    # rows sum to 1 (affine combinations)
    np.testing.assert_allclose(np.asarray(m.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((3, 3)), rng.standard_normal(3)
    w = rng.standard_normal((n_out, 3))
    out, factorised, moved, grad = (np.asarray(x) for x in _everything(p, q, jnp.asarray(v), jnp.asarray(w), jnp.asarray(a), jnp.asarray(b)))
    scale = 1.0 + np.abs(out).max()
    np.testing.assert_allclose(out, m @ v, atol=1e-12 * scale)  # the device apply is the matrix
    np.testing.assert_allclose(moved, out @ a.T + b, atol=1e-11 * scale)  # affine invariance
    np.testing.assert_allclose(factorised, out, atol=1e-12 * scale)  # factorised == levels
    np.testing.assert_allclose(grad, m.T @ w, atol=1e-11 * (1 + np.abs(w).max()))  # gradient = transpose
    # one program per size: a plan rebuilt from the same faces and another cage reuse it
    compiled = _everything._cache_size()
    again = sj.plan(f, scheme, LEVELS, **used)
    _everything(again, q, jnp.asarray(v + 1.0), jnp.asarray(w), jnp.asarray(a), jnp.asarray(b))
    assert _everything._cache_size() == compiled
