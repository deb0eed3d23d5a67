"""The limit surface at any parameter: positions and derivatives at ``(face, u, v)``.

``ev = evaluator(faces, scheme="catmull_clark", **plan_options)`` compiles the topology once;
``ev(cage, face_ids, uv)`` gives limit positions ``[M, C]`` and ``ev.derivatives(cage, face_ids,
uv)`` gives ``(positions, d/du, d/dv)``. Every query lies in a patch of the limit surface: a
polynomial in local coordinates, an affine function of ``(u, v)``, whose control points are
fixed combinations of the cage. Positions are therefore differentiable with respect to the
cage and to ``uv`` (the patch, picked from the value of ``uv``, is constant in a neighbourhood
of almost every point).

Two ways to find the patches, with the same answers:

* :attr:`Evaluator.patch_table` (:mod:`subdiv_jax.patch_table`), built once: every patch of the
  steps below as device arrays, found per query by one jitted gather program (face ids and
  ``uv`` may be traced; first and second derivatives). ``ev(...)`` and ``ev.derivatives`` use
  it, after checking the queries on the host.
* :meth:`Evaluator.stencil`, the host path: per query, the host finds the patch and writes its
  control points as a stencil on the cage. Calls keep it where a table would be too large
  (adaptive refinement along semi-sharp creases of high sharpness doubles per level).

Under ``jax.grad`` and ``jax.jacfwd`` ``ev(cage, face_ids, uv)`` reads the values of ``uv``
itself; under ``jax.jit`` and ``vmap`` use the table (or a stencil built outside).

Parameters (ptex faces, as OpenSubdiv's)
---------------------------------------
``face_ids`` index *ptex faces*, numbered in face order: one per quad (Catmull-Clark) or
triangle (Loop), and ``n`` per face of any other size ``n`` (Catmull-Clark: triangles, pentagons,
...), sub-face ``k`` of face ``f`` being ptex face ``ptex_offsets[f] + k``
(:attr:`Evaluator.ptex_offsets`).

* Quad ``(c0, c1, c2, c3)``: ``(u, v) = (0, 0), (1, 0), (1, 1), (0, 1)`` at its four corners in
  order (``u`` runs along edge ``c0 -> c1``, ``v`` along ``c0 -> c3``).
* Sub-face ``k`` of an ``n``-gon: the quad with ``(0, 0)`` at corner ``k``, ``(1, 0)`` at the
  midpoint of edge ``k -> k+1``, ``(1, 1)`` at the face centre and ``(0, 1)`` at the midpoint of
  edge ``k-1 -> k``: exactly the Catmull-Clark child quad of corner ``k``
  (:mod:`subdiv_jax.schemes.catmull_clark`).
* Triangle ``(c0, c1, c2)`` (Loop): ``(u, v) = (0, 0), (1, 0), (0, 1)`` at its corners; the point
  is ``(1 - u - v) c0 + u c1 + v c2`` in the parameter triangle, ``u, v >= 0, u + v <= 1``.

How a query is evaluated (``L`` isolation levels: Catmull-Clark 1 on all-quad meshes, else 2;
Loop 1, after which every face is a quad or triangle with at most one extraordinary vertex):

1. The query descends ``L`` levels of uniform refinement (every level halves the parameter
   domain: the child of corner ``i`` of a quad holds the quadrant at corner ``i``, the four Loop
   children the corner triangles and the middle one) to a face of level ``L``.
2. **Regular** face (Catmull-Clark: four smooth corners of valence 4; Loop: three of valence 6):
   the limit surface over it is the uniform bicubic B-spline of its 16 control points (Loop: the
   quartic box spline of its 12 control points, Stam 1999), **exact**. Infinitely sharp
   features along it count as regular too, with phantom points: a face along an infinitely
   sharp edge or boundary whose end vertices follow the crease rule with two faces on the face's
   side (Catmull-Clark) gets the reflected row ``2 p_edge - p_inner``, a face whose corner is an
   infinitely sharp corner with both of the face's edges there infinitely sharp gets the
   reflection in both directions (``4 p_c - 2 p_a - 2 p_b + p_d`` on the diagonal). These
   reproduce the crease and corner rules exactly (the reflected grid subdivides into the
   reflected grid), so those patches are exact too. Loop: a triangle with one infinitely sharp
   edge (a boundary or an interior crease, whose two sides subdivide apart) whose ends have
   three faces on the triangle's side and no other sharp edge, and whose third corner is
   regular, gets the phantom points ``p_a + p_b - p_mirror`` across it (the mirror image in
   the lattice); infinitely sharp corners go to 4. for Loop.
3. One smooth **extraordinary vertex** of valence ``n`` at a corner, the other corners regular:
   Stam's method (SIGGRAPH 1998; Loop: Stam 1999). The face is turned so that the vertex is at
   ``(0, 0)``; with ``k = floor(-log2 max(u, v))`` (Loop: ``-log2(u + v)``) the point lies in one
   of the three regular children of the level-``k`` sub-face at the vertex, whose control points
   are ``Pick_j A^k`` times the ``2n + 8`` (Loop: ``n + 6``) control points of the face. ``A``
   (the extended subdivision matrix) and ``Pick_j`` are read off ``sj.plan(...).matrix()`` of a
   canonical neighbourhood of the vertex, so they are this library's own stencils, not a copy of
   the weights; powers are products on the host (``k <= 60``; for ``max(u, v) < 2^-60`` and at
   the vertex itself the limit point, ``lim A^k``). **Exact**.
4. **Anything else** (boundary or crease vertices of other valences, darts, semi-sharp features,
   creases that turn, corners with a smooth edge, non-manifold vertices): adaptive refinement.
   The face's two-ring is refined one more level (all such faces at once, as one small mesh,
   with the scheme's own rules and sharpness), the query moves to the child that holds it, and
   that child is classified again (regular, phantom, extraordinary or not); after
   ``max_depth`` such levels (default 32) the remaining face is evaluated as the bilinear
   (Loop: linear) interpolation of the **limit points** of its corners (:mod:`subdiv_jax.limit`: smooth
   ``n/(n+5), 4/(n(n+5)), 1/(n(n+5))``, Loop ``1/(n + 3/(8 beta))``; crease ``2/3, 1/6, 1/6``;
   corner fixed; exact wherever the rules around the corner no longer change; at a dart, or a
   semi-sharp feature not decayed by then, they are OpenSubdiv's approximations, applied that
   many levels down, where their error has shrunk with the subdominant eigenvalue: the masks
   of ``sj.plan(..., limit=True)`` converge to this evaluation as their level grows). Away from
   the irregular vertex this is exact (the children become
   regular patches); in the last face, ``2^-(L+max_depth)`` of the ptex face wide, it is an
   interpolation, exact at its corners. Near an irregular vertex the surface is not affine in
   ``(u, v)`` at any scale, so the error is a fraction of that face's size, which shrinks by
   the vertex's subdominant eigenvalue per level: measured at a boundary vertex of valence 4,
   ``1e-4, 1e-5, 1e-6, 2e-8, 5e-11`` of the mesh size at depths 8, 12, 16, 24, 32 (each level
   costs a few milliseconds for all such queries together; tests/test_evaluator.py).

Derivatives are with respect to the ptex ``(u, v)``. At an extraordinary vertex itself (and
within ``2^-60`` of it) they are zero: the parametrisation is singular there (the limit tangent
plane exists, the parametric derivatives do not). Normals (:meth:`Evaluator.normals`) are
``d/du x d/dv`` normalised, so they are undefined (zero) exactly at extraordinary vertices.

The modules: :mod:`~subdiv_jax.evaluator.core` (:class:`Evaluator` and :func:`evaluator`),
:mod:`~subdiv_jax.evaluator.queries` (ptex queries checked and taken to the isolation level),
:mod:`~subdiv_jax.evaluator.host` (the host path: each query's patch, adaptive refinement),
:mod:`~subdiv_jax.evaluator.stam` (Stam's tables), :mod:`~subdiv_jax.evaluator.device`
(:class:`EvalStencil`); the patch table is :mod:`subdiv_jax.patch_table`.
"""

# The patch bases (subdiv_jax.patch_bases) stay importable from here, as before the split.
from ..patch_bases import LOOP_MONOMIALS, bicubic_basis, loop_box_basis
from .core import DEFAULT_MAX_DEPTH, Evaluator, evaluator
from .device import EvalStencil
from .stam import MAX_POWER

__all__ = [
    "DEFAULT_MAX_DEPTH",
    "LOOP_MONOMIALS",
    "MAX_POWER",
    "EvalStencil",
    "Evaluator",
    "bicubic_basis",
    "evaluator",
    "loop_box_basis",
]
