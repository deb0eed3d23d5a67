"""The limit surface as the lifted fit uses it: jitted device programs in fixed shapes.

:class:`LimitSurface` wraps the device pieces of :mod:`subdiv_jax` for one cage topology:

* ``sj.evaluator(...).patch_table`` (:mod:`subdiv_jax.patch_table`): the weights of the limit
  surface on the cage at ptex ``(face, u, v)`` with their parametric derivatives (the Jacobian
  rows of the lifted fit), and positions with first and second derivatives;
* ``sj.ptex.walk`` on ``sj.ptex.ptex_adjacency``: footpoints moved by a parameter step across
  ptex edges (per edge half: a Catmull-Clark quad next to an ``n``-gon meets two sub-faces);
* ``sj.ptex.level_to_ptex`` / ``sj.ptex.to_ptex``: closest points on the triangulated refined
  mesh (a triangle and its barycentric coordinates) as ptex footpoints.

Every query batch is padded to a size bucket (:func:`bucket`: at most 1/8 more, padding at
``(face 0, uv 0)``) so the programs compile once per bucket, not per call or per point count; the
results come back as float64 numpy arrays with the padding cut off. The fit calls them inside
``fitting.solve.float64()`` (the table is built there too, so its weights are float64).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import subdiv_jax as sj

_walk = jax.jit(sj.ptex.walk)
_to_ptex = jax.jit(sj.ptex.to_ptex)
#: Local ``(u, v)`` of the corners of the two triangles of a refined quad (``fitting.targets``
#: triangulates ``(0, 1, 2, 3)`` into ``(0, 1, 2), (0, 2, 3)``), in the frame of ``LevelPtex``.
_QUAD_HALVES = np.array([[[0, 0], [1, 0], [1, 1.0]], [[0, 0], [1, 1], [0, 1.0]]])


def bucket(n: int) -> int:
    """The padded size of ``n`` queries: ``n`` rounded up to a multiple of ``2^(bits(n) - 4)``
    (at least 16; at most 1/8 more than ``n``)."""
    step = 1 << max(int(n).bit_length() - 4, 0)
    return max(16, -(-int(n) // step) * step)


def _padded(face, uv, *more):
    face = np.asarray(face, dtype=np.int32)
    m = len(face)
    pad = bucket(m) - m
    out = [np.pad(face, (0, pad))] + [np.pad(np.asarray(a, dtype=np.float64), ((0, pad), (0, 0))) for a in (uv, *more)]
    return m, out


# The face ids come from ``sj.ptex`` (``level_to_ptex``, ``walk``): in range by construction, so
# the programs go without the run-time check, whose host callback would keep them out of the
# persistent compilation cache.
@jax.jit
def _weights(table, face, uv):
    return table.cage_weights(face, uv, check=False)


@jax.jit
def _positions(table, cage, face, uv):
    return table.evaluate(cage, face, uv, order=0, check=False)


@jax.jit
def _second(table, cage, face, uv):
    pos, (du, dv), (duu, duv, dvv) = table.evaluate(cage, face, uv, order=2, check=False)
    return pos, jnp.stack([du, dv], axis=2), jnp.stack([duu, duv, dvv], axis=1)


class LimitSurface:
    """The limit surface of a cage topology on the device (module docstring).

    Args:
        cage_faces: the cage faces (as ``sj.plan`` takes them); ``scheme``: ``"loop"`` or
            ``"catmull_clark"``; ``levels``: the written refinement, whose triangles
            :meth:`from_triangles` maps; ``plan_options``: ``n_vertices``, ``boundary``.
    """

    def __init__(self, cage_faces, scheme: str, levels: int, **plan_options):
        self.table = sj.evaluator(cage_faces, scheme, **plan_options).patch_table
        self.adjacency = sj.ptex.ptex_adjacency(cage_faces, scheme)
        self.level = sj.ptex.level_to_ptex(cage_faces, scheme, levels)
        self.quads = sj.ptex.quad_ptex(scheme)

    def weights(self, face, uv):
        """The rows of the limit surface over the cage at ``face [M]``, ``uv [M, 2]``:
        ``(index [M, S] int, w, w_u, w_v [M, S])`` (``pos = sum_s w[:, s] x[index[:, s]]``)."""
        m, (face, uv) = _padded(face, uv)
        return tuple(np.asarray(a)[:m] for a in _weights(self.table, face, uv))

    def positions(self, x, face, uv):
        """``[M, 3]`` the limit surface of the cage ``x [N, 3]`` at ``face [M]``, ``uv [M, 2]``."""
        m, (face, uv) = _padded(face, uv)
        return np.asarray(_positions(self.table, jnp.asarray(x, dtype=jnp.float64), face, uv))[:m]

    def second_derivatives(self, x, face, uv):
        """At the cage ``x [N, 3]``: ``(pos [M, 3], tangents [M, 3, 2] (d/du, d/dv), second
        [M, 3, 3] (rows d2/du2, d2/dudv, d2/dv2))``."""
        m, (face, uv) = _padded(face, uv)
        return tuple(np.asarray(a)[:m] for a in _second(self.table, jnp.asarray(x, dtype=jnp.float64), face, uv))

    def walk_footpoints(self, face, uv, delta):
        """``(face [M], uv [M, 2])`` moved by the parameter steps ``delta [M, 2]`` (in the frames
        of ``face``) across ptex edges (``sj.ptex.walk``)."""
        m, (face, uv, delta) = _padded(face, uv, delta)
        new_face, new_uv = _walk(self.adjacency, face, uv, delta)
        return np.asarray(new_face)[:m].astype(np.int64), np.asarray(new_uv)[:m]

    def from_triangles(self, triangle, bary):
        """Ptex footpoints ``(face [M], uv [M, 2])`` of points on triangles ``triangle [M]`` of the
        triangulated refined mesh at barycentric coordinates ``bary [M, 3]``."""
        triangle, bary = np.asarray(triangle), np.asarray(bary, dtype=np.float64)
        if self.quads:
            refined, local = triangle // 2, np.einsum("mc,mci->mi", bary, _QUAD_HALVES[triangle % 2])
        else:
            refined, local = triangle, bary[:, 1:]
        m, (refined, local) = _padded(refined, local)
        face, uv = _to_ptex(self.level, refined, local)
        return np.asarray(face)[:m].astype(np.int64), np.asarray(uv)[:m]
