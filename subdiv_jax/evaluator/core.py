"""The evaluator object (:class:`Evaluator`, built by :func:`evaluator`): the options checked, the
isolation levels refined and their faces classified once, and the public calls (positions,
derivatives, normals, device stencils), which use the patch table or the host path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float

from ..errors import OptionError, ParameterError, VertexCountError
from ..patches import PatchSource, QuadPatches, TrianglePatches
from ..prepared import Prepared, prepare
from ..ptex import SCHEMES as PATCH_SCHEMES
from ..ptex import ptex_offsets, quad_ptex
from ..schemes import SCHEMES, Scheme, named
from ..stencil import frozen
from . import host, queries
from .device import EvalStencil, query_bucket

DEFAULT_MAX_DEPTH = 32  # adaptive refinement levels before the (bi)linear fallback


class Evaluator:
    """Limit-surface evaluation at ``(ptex face, u, v)`` for one mesh topology.

    Build with :func:`evaluator`. ``ev(cage, face_ids, uv)`` gives positions, ``ev.derivatives``
    positions and the two parametric derivatives, ``ev.normals`` unit normals,
    ``ev.stencil(face_ids, uv)`` the device stencil of a set of queries (for ``jax.jit`` and
    ``vmap``: ``stencil(cage, uv)``).

    Attributes:
        scheme: ``"catmull_clark"`` or ``"loop"``.
        n_vertices: number of control vertices.
        n_ptex: number of ptex faces (valid ``face_ids`` are ``0 .. n_ptex - 1``).
        ptex_offsets: ``[F + 1]`` first ptex face of each face.
        isolation_levels: uniform levels before patches are read off (1 or 2).
        max_depth: adaptive levels below that before the (bi)linear fallback.
    """

    def __init__(self, prep: Prepared, *, max_depth: int):
        scheme, base = prep.scheme, prep.faces
        self.scheme = scheme
        self.max_depth = int(max_depth)
        self.dtype = prep.dtype
        self._scheme_options = prep.scheme_options
        self._rules = prep.rules
        self._patches = QuadPatches if quad_ptex(scheme) else TrianglePatches
        self.faces = base
        self.n_vertices = base.n_vertices
        self.report = prep.report
        topo, sharp = prep.topo, prep.sharp
        self.isolation_levels = 1 if not quad_ptex(scheme) or np.all(base.sizes == 4) else 2
        self.ptex_offsets = ptex_offsets(base, scheme)
        self.n_ptex = int(self.ptex_offsets[-1])
        self._level_faces = [base]
        cage_map = sp.identity(base.n_vertices, format="csr")
        for level in range(self.isolation_levels):
            step = self._rules.refine(topo, sharp, level)
            m = step.level_matrix(topo.n_vertices)
            cage_map = (m @ cage_map).tocsr()
            child = step.child_topology()
            sharp = step.child_sharpness(child, sharp.method)
            topo = child
            self._level_faces.append(step.faces)
        self._source = PatchSource(topo, sharp, cage_map)
        all_faces = np.arange(topo.n_faces)
        self._kind, self._rot, self._valence, self._sides = self._patches.classify(self._source, all_faces)
        self._ev_key = (scheme, tuple(sorted((k, _frozen(v)) for k, v in prep.scheme_options.items())))
        self._table = None

    @property
    def patch_table(self):
        """The device patch table of this topology (:class:`subdiv_jax.patch_table.PatchTable`),
        built on first use.

        Raises:
            OptionError: adaptive refinement would need more sub-faces than a table holds
                (semi-sharp creases of high sharpness); ``ev(...)`` then keeps the host path.
        """
        if self._table is None:
            from ..patch_build import build_patch_table

            try:
                self._table = build_patch_table(self)
            except OptionError as e:
                self._table = e
        if isinstance(self._table, Exception):
            raise self._table
        return self._table

    def _table_or_none(self):
        try:
            return self.patch_table
        except OptionError:
            return None

    def __repr__(self):
        return (
            f"Evaluator(scheme={self.scheme!r}, {self.n_vertices} vertices, {self.n_ptex} ptex faces, "
            f"isolation_levels={self.isolation_levels}, max_depth={self.max_depth})"
        )

    def __call__(self, cage, face_ids, uv) -> Float[Array, "*batch queries channels"]:
        """Limit positions ``[*batch, M, C]`` at ptex faces ``face_ids [M]`` and ``uv [M, 2]``."""
        table = self._table_or_none()
        if table is None:  # the host path: a table would be too large (see patch_table)
            return self.stencil(face_ids, _concrete(uv))(self._cage(cage), uv)
        fid, _ = queries.validate(self, face_ids, _concrete(uv))
        return table.evaluate(self._cage(cage), fid, _as_dtype(uv, self.dtype), order=0)

    def derivatives(self, cage, face_ids, uv):
        """``(positions, d/du, d/dv)`` at the queries, each ``[*batch, M, C]``."""
        table = self._table_or_none()
        if table is None:
            return self.stencil(face_ids, _concrete(uv)).derivatives(self._cage(cage), uv)
        fid, _ = queries.validate(self, face_ids, _concrete(uv))
        pos, (du, dv) = table.evaluate(self._cage(cage), fid, _as_dtype(uv, self.dtype), order=1)
        return pos, du, dv

    def _cage(self, cage) -> Array:
        if not isinstance(cage, jax.core.Tracer):
            from ..plan import check_finite

            check_finite(cage)
        cage = jnp.asarray(cage)
        if cage.ndim < 2 or cage.shape[-2] != self.n_vertices:
            raise VertexCountError(
                f"this evaluator takes cages of shape [..., {self.n_vertices}, C], got {tuple(cage.shape)}"
            )
        return cage

    def normals(self, cage, face_ids, uv) -> Float[Array, "*batch queries 3"]:
        """Unit normals ``d/du x d/dv / |.|`` (zero where the derivatives are parallel or zero:
        at extraordinary vertices)."""
        _, du, dv = self.derivatives(cage, face_ids, uv)
        n = jnp.cross(du, dv)
        norm = jnp.linalg.norm(n, axis=-1, keepdims=True)
        return jnp.where(norm > 0, n / jnp.where(norm > 0, norm, 1), 0.0)

    def level_parameters(self, levels: int) -> tuple[np.ndarray, np.ndarray]:
        """``(face_ids [V_k], uv [V_k, 2])``: a ptex location of every vertex of
        ``sj.plan(faces, scheme, levels)`` (its vertex order; a vertex shared by several faces
        gets one of them). The limit surface there is the limit point of that vertex."""
        return queries.level_parameters(self, levels)

    def ptex_face(self, face, sub=0) -> np.ndarray:
        """The ptex face index of sub-face ``sub`` of mesh face ``face``."""
        face, sub = np.asarray(face), np.asarray(sub)
        return self.ptex_offsets[face] + sub

    def stencil(self, face_ids, uv) -> EvalStencil:
        """The device stencil of the queries (host work: find each query's patch).

        Raises:
            ParameterError: a face id that is not a ptex face, a ``uv`` outside its domain (more
                than 1e-9 outside; closer values are clamped), or mismatched shapes.
        """
        fid, uv = queries.validate(self, face_ids, uv)
        index, weight, patch, affine = host.query_patches(self, fid, uv)
        # Sizes padded to buckets (patches and queries to powers of two, support to multiples of
        # 8), so that calls with other queries of similar sizes reuse the compiled program.
        (p, s), m = index.shape, len(patch)
        pb, sb, mb = query_bucket(p), -(-s // 8) * 8, query_bucket(m)
        index = np.pad(index, ((0, pb - p), (0, sb - s)))
        weight = np.pad(weight, ((0, pb - p), (0, 0), (0, sb - s)))
        patch = np.pad(patch, (0, mb - m))
        affine = np.pad(affine, ((0, mb - m), (0, 0), (0, 0)))
        return EvalStencil(
            index=jnp.asarray(index, dtype=jnp.int32),
            weight_bits=frozen(weight, self.dtype),
            patch=jnp.asarray(patch, dtype=jnp.int32),
            affine=jnp.asarray(affine, dtype=self.dtype),
            basis=self._patches.basis,
            n_queries=m,
        )


def _frozen(value):
    if isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
        arr = np.asarray(value)
        return (str(arr.dtype), arr.shape, arr.tobytes())
    return value


def _as_dtype(uv, dtype):
    """``uv`` as an array (a Python list or numpy array at the evaluator's float dtype)."""
    return uv if isinstance(uv, jax.Array) else jnp.asarray(uv, dtype=dtype)


def _concrete(x):
    """The value of ``x`` on the host, looking through ``jax.grad``/``jax.jvp`` tracers."""
    while isinstance(x, jax.core.Tracer):
        primal = getattr(x, "primal", None)
        if primal is None:
            raise ParameterError(
                "the evaluator picks each query's patch from the value of uv, which is traced here "
                "(jax.jit or vmap): use ev.patch_table.evaluate(cage, face_ids, uv), which takes traced "
                "parameters, or build ev.stencil(face_ids, uv) outside and call stencil(cage, uv)"
            )
        x = primal
    return np.asarray(x)


def evaluator(
    faces,
    scheme: str | Scheme = "catmull_clark",
    *,
    max_depth: int = DEFAULT_MAX_DEPTH,
    dtype=None,
    n_vertices: int | None = None,
    boundary: str = "edge_only",
    creases=None,
    crease_sharpness=None,
    corners=None,
    corner_sharpness=None,
    crease_method: str = "uniform",
    evaluation: str | None = None,
    **scheme_options,
) -> Evaluator:
    """Compile limit-surface evaluation at parameters for a mesh topology.

    Args:
        faces: as :func:`subdiv_jax.plan` (Catmull-Clark: any polygons; Loop: triangles).
        scheme: ``"catmull_clark"`` or ``"loop"`` (the schemes with a limit patch), or a scheme
            object (``sj.Loop(beta="warren")``; as :func:`subdiv_jax.plan`).
        max_depth: adaptive refinement levels for faces that are neither regular nor next to one
            smooth extraordinary vertex (see :mod:`subdiv_jax.evaluator`), before the (bi)linear
            interpolation of corner limit points.
        dtype: weight dtype of the stencils (default float32, float64 with ``jax_enable_x64``).
        n_vertices, boundary, creases, crease_sharpness, corners, corner_sharpness, crease_method: as
            :func:`subdiv_jax.plan`; ``evaluation`` is accepted and ignored.
        **scheme_options: the scheme's options (Loop's ``beta``; it must give ``1/16`` at
            valence 6, as Loop's and Warren's do).

    Raises:
        SubdivError: as :func:`subdiv_jax.plan` for the mesh and options.
    """
    scheme, scheme_options = named(scheme, scheme_options)
    if not isinstance(scheme, str) or scheme not in PATCH_SCHEMES:  # the schemes with a PATCH
        raise OptionError(
            f"evaluation at parameters is implemented for {' and '.join(map(repr, PATCH_SCHEMES))}, "
            f"not {scheme!r}"
        )
    if not isinstance(max_depth, (int, np.integer)) or isinstance(max_depth, bool) or max_depth < 0:
        raise OptionError(f"max_depth must be a non-negative integer, got {max_depth!r}")
    for name in SCHEMES[scheme].LEARNABLE:
        if scheme_options.get(f"learnable_{name}"):
            raise OptionError(
                f"the evaluator bakes the weights into its stencils: learnable_{name} is not supported"
            )
    del evaluation
    prep = prepare(
        faces, scheme, scheme_options, n_vertices=n_vertices, boundary=boundary, creases=creases,
        crease_sharpness=crease_sharpness, corners=corners, corner_sharpness=corner_sharpness,
        crease_method=crease_method, dtype=dtype,
    )
    patch_error = prep.rules.patch_error()
    if patch_error is not None:
        raise OptionError(patch_error)
    return Evaluator(prep, max_depth=max_depth)
