"""Ptex faces as an atlas of the limit surface: neighbours across edges, walking footpoints,
and the ptex location of refined faces.

The ptex faces and their ``(u, v)`` are those of :mod:`subdiv_jax.evaluator` (one per quad or
Loop triangle, ``n`` sub-faces per Catmull-Clark ``n``-gon). Here they get edges:

* **Edge** ``e`` of a ptex face runs from its corner ``e`` to corner ``e + 1``, counter-clockwise:
  corners ``(0, 0), (1, 0), (1, 1), (0, 1)`` of a quad ptex face (edges ``v = 0``, ``u = 1``,
  ``v = 1``, ``u = 0``), ``(0, 0), (1, 0), (0, 1)`` of a Loop triangle (edges ``v = 0``,
  ``u + v = 1``, ``u = 0``). A point on an edge has the position ``t`` in ``[0, 1]`` from the
  edge's first corner to its second.
* **Halves**: a Catmull-Clark quad that borders an ``n``-gon meets two of its sub-faces along one
  edge (each sub-face holds half of the ``n``-gon's edge). So every edge has two halves in the
  tables, ``t < 1/2`` and ``t >= 1/2``; where the neighbour is one face both halves are equal.
* **Edge maps**: the affine map of the parameter plane, ``[2, 3]`` acting on ``(u, v, 1)``, that
  takes the edge (half) onto the neighbour's (its points to the same points of the limit
  surface, along the opposite direction) and unfolds this face to the far side of it. For
  Catmull-Clark the map is a similarity (a quarter turn, and scale 2 from a quad into a
  sub-face, 1/2 back), for Loop the map of the regular triangle lattice (the opposite corner
  goes to the fourth corner of the parallelogram on the edge). On a regular region the maps
  are the lattice's own, so a straight line in one face continues straight in its neighbours.
  The map back is the inverse.

:func:`ptex_adjacency` builds these tables on the host, :func:`walk` moves footpoints across
them on the device (for a Levenberg-Marquardt update of footpoints that leaves its face, as in
lifted fitting: Cashman and Fitzgibbon, PAMI 2013; Taylor et al., CVPR 2014), and
:func:`level_to_ptex` gives the ptex location of every face of a uniform refinement (to turn
closest points on the refined mesh into footpoints; :func:`to_ptex` applies it).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .errors import OptionError, ParameterError
from .mesh import Faces, as_faces, require_arity
from .schemes import SCHEMES as _CLASSES
from .stencil import on_device
from .topology import build_topology

#: Schemes with ptex faces: those with a limit patch (the schemes' ``PATCH`` trait).
SCHEMES = tuple(name for name, cls in _CLASSES.items() if cls.PATCH is not None)


def quad_ptex(scheme: str) -> bool:
    """Whether ``scheme``'s ptex faces are quads (bicubic patches; else triangles, Loop's box spline)."""
    return _CLASSES[scheme].PATCH == "bicubic"
MAX_CROSSINGS = 16
QUAD_CORNERS = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
TRI_CORNERS = np.array([[0, 0], [1, 0], [0, 1]], dtype=np.float64)


class PtexAdjacency(NamedTuple):
    """Neighbours of every ptex face across its ``E`` edges (4 for Catmull-Clark, 3 for Loop),
    per half edge (see the module docstring).

    Attributes:
        neighbor: ``[P, E, 2] int32`` the ptex face across edge ``e``, half ``k``; ``-1`` on a
            boundary.
        neighbor_edge: ``[P, E, 2] int32`` which edge of the neighbour it is (``-1`` on a
            boundary).
        affine: ``[P, E, 2, 2, 3]`` the map ``affine[..., :2] @ uv + affine[..., 2]`` of this
            face's ``(u, v)`` to the neighbour's (zero on a boundary).
    """

    neighbor: Int[Array, "ptex edges 2"]
    neighbor_edge: Int[Array, "ptex edges 2"]
    affine: Float[Array, "ptex edges 2 2 3"]


class LevelPtex(NamedTuple):
    """Where the faces of a uniform refinement lie in the ptex faces.

    Attributes:
        face_ids: ``[F_L] int32`` the ptex face of every refined face.
        affine: ``[F_L, 2, 3]`` the map of the refined face's own ``(u, v)`` (Loop: barycentric,
            the point ``(1 - u - v) c0 + u c1 + v c2``; Catmull-Clark: bilinear, ``(0, 0)`` at
            corner 0, ``(1, 0)`` at corner 1, ``(0, 1)`` at corner 3) to the ptex ``(u, v)``.
    """

    face_ids: Int[Array, " faces"]
    affine: Float[Array, "faces 2 3"]


# ---------------------------------------------------------------------------------------------
# Host: the tables.


def ptex_offsets(faces: Faces, scheme: str) -> np.ndarray:
    """``[F + 1]`` int64: the first ptex face of each face (one per quad or Loop triangle, ``n``
    per Catmull-Clark ``n``-gon), then the number of ptex faces."""
    sizes = faces.sizes
    per_face = np.where(sizes == 4, 1, sizes) if quad_ptex(scheme) else np.ones_like(sizes)
    return np.concatenate([[0], np.cumsum(per_face)]).astype(np.int64)


def _mesh(faces, scheme: str):
    if scheme not in SCHEMES:
        raise OptionError(f"ptex faces are defined for {SCHEMES}, not {scheme!r}")
    base = as_faces(faces)
    require_arity(base, _CLASSES[scheme].ARITY, scheme)
    return base, ptex_offsets(base, scheme)


def _affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``[N, 2, 3]`` affine maps taking the three points ``src [N, 3, 2]`` to ``dst [N, 3, 2]``."""
    x = np.concatenate([src, np.ones(src.shape[:2] + (1,))], axis=2)
    return np.swapaxes(np.linalg.solve(x, dst), 1, 2)


def _turn(d: np.ndarray) -> np.ndarray:
    """``d`` turned a quarter counter-clockwise, ``[..., 2]``."""
    return np.stack([-d[..., 1], d[..., 0]], axis=-1)


def _edge_point(corners: np.ndarray, edge: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``[N, 2]`` the point at position ``t [N]`` along edge ``edge [N]`` of the domain."""
    a, b = corners[edge], corners[(edge + 1) % len(corners)]
    return a + t[:, None] * (b - a)


def _cc_sides(base, offsets):
    """For every ptex edge ``[P, 4]`` of a Catmull-Clark mesh: the mesh half-edge it lies on
    (``-1`` for the edges between sub-faces of an ``n``-gon) and the fractions ``s0, s1`` of that
    half-edge where the ptex edge starts and ends."""
    sizes = base.sizes
    n_ptex = int(offsets[-1])
    face = np.repeat(np.arange(base.n_faces), np.diff(offsets))
    sub = np.arange(n_ptex) - offsets[face]
    n = sizes[face]
    quad = (n == 4)[:, None]
    first = base.offsets[face]
    corner = first[:, None] + np.arange(4)
    # Sub-face k: edge 0 is the first half of half-edge k, edge 3 the second half of k - 1.
    h_sub = np.stack([first + sub, -np.ones_like(sub), -np.ones_like(sub), first + (sub - 1) % n], axis=1)
    he = np.where(quad, corner, h_sub)
    s0 = np.where(quad, 0.0, np.array([0.0, 0.0, 0.0, 0.5]))
    s1 = np.where(quad, 1.0, np.array([0.5, 1.0, 1.0, 1.0]))
    return face, sub, he, s0, s1


def ptex_adjacency(faces, scheme: str = "catmull_clark") -> PtexAdjacency:
    """Neighbours of the ptex faces across their edges, with the parameter maps.

    Args:
        faces: the control mesh's faces, as :func:`subdiv_jax.plan` takes them (Loop: triangles).
        scheme: ``"catmull_clark"`` or ``"loop"``.

    Returns:
        :class:`PtexAdjacency` of device arrays (``P`` ptex faces, as the evaluator numbers them).

    Raises:
        OptionError: another scheme. SubdivError: bad faces (as :func:`subdiv_jax.plan`).
    """
    base, offsets = _mesh(faces, scheme)
    topo = build_topology(base)
    n_ptex = int(offsets[-1])
    n_e = 4 if quad_ptex(scheme) else 3
    corners = QUAD_CORNERS if n_e == 4 else TRI_CORNERS
    half = np.broadcast_to(np.arange(2), (n_ptex, n_e, 2))
    edge = np.broadcast_to(np.arange(n_e)[:, None], (n_ptex, n_e, 2))
    t_a, t_b = half / 2.0, (half + 1) / 2.0  # this half of the edge
    nb = np.full((n_ptex, n_e, 2), -1, dtype=np.int64)
    nb_edge = np.full((n_ptex, n_e, 2), -1, dtype=np.int64)
    nt_a, nt_b = 1.0 - t_a, 1.0 - t_b  # positions on the neighbour's edge (one-to-one edges)
    if n_e == 3:
        he = np.arange(3 * n_ptex).reshape(n_ptex, 3, 1).repeat(2, axis=2)
        twin = topo.he_twin[he]
        nb = np.where(twin >= 0, twin // 3, -1)
        nb_edge = np.where(twin >= 0, twin % 3, -1)
    else:
        face, sub, he_p, s0_p, s1_p = _cc_sides(base, offsets)
        he = np.repeat(he_p[:, :, None], 2, axis=2)
        s0, s1 = s0_p[:, :, None], s1_p[:, :, None]
        on_mesh = he >= 0
        twin = np.where(on_mesh, topo.he_twin[np.maximum(he, 0)], -1)
        inside = twin >= 0
        # Fractions along the twin (which runs the other way) of this half's ends and middle.
        sig_a, sig_b = 1 - (s0 + (s1 - s0) * t_a), 1 - (s0 + (s1 - s0) * t_b)
        sig_mid = (sig_a + sig_b) / 2
        g = topo.he_face[np.maximum(twin, 0)]
        i = np.maximum(twin, 0) - base.offsets[g]
        n_g = base.sizes[g]
        g_quad = n_g == 4
        low = sig_mid < 0.5
        nb_mesh = offsets[g] + np.where(g_quad, 0, np.where(low, i, (i + 1) % n_g))
        e_mesh = np.where(g_quad, i, np.where(low, 0, 3))
        g0 = np.where(g_quad, 0.0, np.where(low, 0.0, 0.5))
        g1 = np.where(g_quad, 1.0, np.where(low, 0.5, 1.0))
        nb = np.where(inside, nb_mesh, -1)
        nb_edge = np.where(inside, e_mesh, -1)
        nt_a = np.where(inside, (sig_a - g0) / (g1 - g0), nt_a)
        nt_b = np.where(inside, (sig_b - g0) / (g1 - g0), nt_b)
        # Between sub-faces of an n-gon: edge 1 of sub-face k is edge 2 of sub-face k + 1.
        n = base.sizes[face][:, None]
        spoke = np.stack([offsets[face] + (sub + 1) % n[:, 0], offsets[face] + (sub - 1) % n[:, 0]], 1)
        nb[:, 1:3] = np.where(on_mesh[:, 1:3], nb[:, 1:3], spoke[:, :, None])
        nb_edge[:, 1:3] = np.where(on_mesh[:, 1:3], nb_edge[:, 1:3], np.array([2, 1])[:, None])
    has = nb >= 0
    e, ne = edge[has], nb_edge[has]
    a, b = _edge_point(corners, e, t_a[has]), _edge_point(corners, e, t_b[has])
    a2, b2 = _edge_point(corners, ne, nt_a[has]), _edge_point(corners, ne, nt_b[has])
    if n_e == 4:  # similarity: the quarter turn of the edge goes to the quarter turn of its image
        c, c2 = a + _turn(b - a), a2 + _turn(b2 - a2)
    else:  # lattice map: the opposite corner goes to the far corner of the parallelogram
        c = corners[(e + 2) % 3]
        c2 = corners[ne] + corners[(ne + 1) % 3] - corners[(ne + 2) % 3]
    maps = np.zeros((n_ptex, n_e, 2, 2, 3))
    maps[has] = _affine(np.stack([a, b, c], 1), np.stack([a2, b2, c2], 1))
    return PtexAdjacency(
        neighbor=on_device(nb, dtype=np.int32),
        neighbor_edge=on_device(nb_edge, dtype=np.int32),
        affine=on_device(maps, dtype=jnp.result_type(float)),
    )


def level_to_ptex(faces, scheme: str, levels: int) -> LevelPtex:
    """The ptex face of every face of ``sj.plan(faces, scheme, levels)`` (in ``plan.faces``
    order) and the map of its own ``(u, v)`` to the ptex ``(u, v)``.

    Child order (:mod:`subdiv_jax.schemes.loop`, :mod:`~subdiv_jax.schemes.catmull_clark`): Loop's
    children ``4f + i`` are the corner triangles ``i < 3`` and the middle one ``(ab, bc, ca)``,
    turned half a turn against its parent; Catmull-Clark's first level gives the child quad of
    corner ``i`` of face ``f`` at ``offsets[f] + i`` (for an ``n``-gon, ptex sub-face ``i``
    itself), later levels ``4q + i``.

    Raises:
        OptionError: another scheme, a negative ``levels``, or ``levels = 0`` on a
            Catmull-Clark mesh with non-quads (an ``n``-gon spans ``n`` ptex faces).
    """
    if not isinstance(levels, (int, np.integer)) or isinstance(levels, bool) or levels < 0:
        raise OptionError(f"levels must be a non-negative integer, got {levels!r}")
    base, offsets = _mesh(faces, scheme)
    quads = quad_ptex(scheme)
    corners = QUAD_CORNERS if quads else TRI_CORNERS
    sizes = base.sizes
    ident = np.array([[1.0, 0, 0], [0, 1, 0]])
    if levels == 0:
        if quads and np.any(sizes != 4):
            f = int(np.nonzero(sizes != 4)[0][0])
            raise OptionError(
                f"level 0 face {f} has {int(sizes[f])} corners and spans {int(sizes[f])} ptex faces; "
                "use levels >= 1"
            )
        return _level(offsets[:-1], np.broadcast_to(ident, (base.n_faces, 2, 3)))
    # The children in their parent's frame: corners K0, K1, K_last of child i.
    k = len(corners)
    mid = (corners + np.roll(corners, -1, axis=0)) / 2  # mid[j]: midpoint of edge j
    own = [np.stack([corners[i], mid[i], mid[i - 1]]) for i in range(k)]
    if not quads:
        own.append(np.stack([mid[0], mid[1], mid[2]]))
    child = _affine(np.repeat(TRI_CORNERS[None], len(own), 0), np.stack(own))  # [k(+1), 2, 3]
    n_total = (int(sizes.sum()) if quads else 4 * base.n_faces) * 4 ** (levels - 1)
    q = np.arange(n_total)
    t = np.broadcast_to(ident, (n_total, 2, 3))
    for _ in range(levels - 1):
        t = _compose(child[q % 4], t)
        q = q // 4
    if quads:  # q is a corner of the base mesh
        f = base.face_of_corner[q]
        i = q - base.offsets[f]
        quad = sizes[f] == 4
        t = np.where(quad[:, None, None], _compose(child[np.where(quad, i, 0)], t), t)
        fid = offsets[f] + np.where(quad, 0, i)
    else:
        t = _compose(child[q % 4], t)
        fid = offsets[q // 4]
    return _level(fid, t)


def _level(fid: np.ndarray, t: np.ndarray) -> LevelPtex:
    return LevelPtex(on_device(fid, dtype=np.int32), on_device(t, dtype=jnp.result_type(float)))


def _compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """``outer o inner`` for stacks of affine maps ``[N, 2, 3]``."""
    lin = outer[:, :, :2] @ inner[:, :, :2]
    off = np.einsum("nij,nj->ni", outer[:, :, :2], inner[:, :, 2]) + outer[:, :, 2]
    return np.concatenate([lin, off[:, :, None]], axis=2)


# ---------------------------------------------------------------------------------------------
# Device.


def _apply(affine: Array, uv: Array) -> Array:
    return jnp.einsum("mij,mj->mi", affine[:, :, :2], uv) + affine[:, :, 2]


def to_ptex(level: LevelPtex, faces: Int[Array, " m"], uv: Float[Array, "m 2"]):
    """``(face_ids [M], uv [M, 2])`` on the ptex faces of points given on refined faces
    ``faces [M]`` at their own ``uv [M, 2]`` (see :class:`LevelPtex`). Jittable."""
    uv = jnp.asarray(uv)
    return level.face_ids[faces], _apply(level.affine[faces].astype(uv.dtype), uv)


# The walk works on the coordinates as separate [M] arrays (XLA on CPU runs elementwise work
# on them several times faster than on the columns of [M, 2] arrays).


def _pick(edge: Array, values) -> Array:
    """``values[edge]`` elementwise, for a short list of ``[M]`` arrays or numbers."""
    out = jnp.asarray(values[0])
    for e, value in enumerate(values[1:], 1):
        out = jnp.where(edge == e, value, out)
    return out


def _clip(u: Array, v: Array, quad: bool):
    """``(u, v)`` clamped to ``[0, 1]^2``; for the triangle, where ``u + v > 1``, the smaller of
    the two is lowered to ``1 -`` the larger (exact in floating point: the larger is over 1/2)."""
    u, v = jnp.clip(u, 0.0, 1.0), jnp.clip(v, 0.0, 1.0)
    if quad:
        return u, v
    low_u = u < v
    return jnp.where(low_u, jnp.minimum(u, 1 - v), u), jnp.where(low_u, v, jnp.minimum(v, 1 - u))


def _exit(u: Array, v: Array, du: Array, dv: Array, entry: Array, quad: bool):
    """Where the line ``(u, v) + tau (du, dv)`` leaves the domain: ``(tau, edge, t)``, each
    ``[M]``, with ``tau = inf`` where it never does (a zero step, or one along the edge it is
    on), ``t`` the position along the edge. The edge ``entry`` the point came in by is not an
    exit: unfolded, the step points into the face, but along that edge rounding could turn it
    out and send the point back and forth."""
    if quad:  # per edge: the distance to it and the rate at which the line closes in
        sides = [(v, -dv), (1 - u, du), (1 - v, dv), (u, -du)]
    else:
        sides = [(v, -dv), (1 - u - v, du + dv), (u, -du)]
    tau, edge = jnp.full_like(u, jnp.inf), jnp.zeros(u.shape, jnp.int32)
    for e, (dist, rate) in enumerate(sides):  # the first edge reached (the lowest on ties)
        going = (rate > 0) & (entry != e)
        tau_e = jnp.where(going, jnp.maximum(dist, 0) / jnp.where(going, rate, 1), jnp.inf)
        first = tau_e < tau
        tau, edge = jnp.where(first, tau_e, tau), jnp.where(first, e, edge)
    s = jnp.where(jnp.isfinite(tau), tau, 0)
    xu, xv = u + s * du, v + s * dv
    t = _pick(edge, [xu, xv, 1 - xu, 1 - xv] if quad else [xu, xv, 1 - xv])
    return tau, edge, jnp.clip(t, 0.0, 1.0)


def _on_edge(edge: Array, t: Array, quad: bool):
    """The point ``(u, v)`` at position ``t`` on ``edge``, exactly on it."""
    if quad:
        return _pick(edge, [t, 1, 1 - t, 0]), _pick(edge, [0, t, 1, 1 - t])
    return _pick(edge, [t, 1 - t, 0]), _pick(edge, [0, t, 1 - t])


def walk(
    adjacency: PtexAdjacency,
    face_ids: Int[Array, " m"],
    uv: Float[Array, "m 2"],
    delta: Float[Array, "m 2"],
    *,
    max_crossings: int = MAX_CROSSINGS,
    return_step: bool = False,
):
    """Move footpoints ``(face_ids, uv)`` by the parameter steps ``delta``, across ptex edges.

    Each point goes along the straight line ``uv + tau delta`` of its face's parameter plane,
    ``tau`` from 0 to 1. Where the line leaves the face through edge ``e`` (at position ``t``
    along it, half ``t >= 1/2``), the point is put exactly on the edge and moved into the
    neighbour by that edge's affine map ``A`` (:class:`PtexAdjacency`); the rest of the step,
    ``(1 - tau) delta``, becomes ``A_lin (1 - tau) delta`` (the linear part of ``A``: the line
    goes on straight in the neighbour's unfolded frame), and the walk goes on from there. It
    stops when the step is used up, on the boundary edge where it meets a boundary (the rest of
    the step is dropped), or where it would cross edge ``max_crossings + 1`` (on that edge). A
    line through a vertex leaves by the first of the edges there (edge order) and crosses the
    others at ``tau = 0``; the edge a point came in by is never its next exit. Points stay in
    their domain (``uv`` is clamped to it first); zero steps stay put. Pure ``jax.numpy`` and a
    ``lax.while_loop``: jittable, vmappable, no NaN; it is a reparametrisation, so
    differentiate the evaluator at the result instead.

    Args:
        adjacency: from :func:`ptex_adjacency` for the mesh and scheme of ``face_ids``.
        face_ids: ``[M]`` valid ptex faces (not checked on the device).
        uv: ``[M, 2]`` their parameters.
        delta: ``[M, 2]`` the steps, in the frames of ``face_ids``.
        max_crossings: the most edges a point crosses (static).
        return_step: also return ``delta`` carried into the final faces' frames (the product of
            the linear parts of the crossed edges' maps times ``delta``), ``[M, 2]``.

    Returns:
        ``(face_ids [M] int32, uv [M, 2])`` (and the carried step with ``return_step``).

    Raises:
        ParameterError: mismatched shapes, or (for concrete inputs) a face id that is not a
            ptex face.
    """
    uv, delta = jnp.asarray(uv), jnp.asarray(delta)
    dtype = jnp.result_type(uv.dtype, delta.dtype, jnp.float32)
    face_ids = jnp.asarray(face_ids)
    m = face_ids.shape[0] if face_ids.ndim == 1 else -1
    if face_ids.ndim != 1 or uv.shape != (m, 2) or delta.shape != (m, 2):
        raise ParameterError(
            f"walk takes face_ids [M], uv [M, 2] and delta [M, 2], got {face_ids.shape}, {uv.shape}, {delta.shape}"
        )
    n_ptex, n_e = adjacency.neighbor.shape[:2]
    if not isinstance(face_ids, jax.core.Tracer):
        bad = np.nonzero((np.asarray(face_ids) < 0) | (np.asarray(face_ids) >= n_ptex))[0]
        if bad.size:
            i = int(bad[0])
            raise ParameterError(f"face_ids[{i}] = {int(face_ids[i])} is not a ptex face (0 <= id < {n_ptex})")
    quad = n_e == 4
    # Flat tables: one row per (face, edge, half). Each pass gathers at the exit found by the
    # pass before (carried in the loop state, so the gathers do not recompute it).
    neighbor, neighbor_edge = adjacency.neighbor.reshape(-1), adjacency.neighbor_edge.reshape(-1)
    maps = adjacency.affine.astype(dtype).reshape(-1, 6)

    def cross(state):
        i, face, u, v, ru, rv, su, sv, moving, (tau, edge, t) = state
        leaves = moving & (tau < 1)
        row = (face * n_e + edge) * 2 + (t >= 0.5)
        nb, nb_edge, a = neighbor[row], neighbor_edge[row], maps[row]
        a00, a01, b0, a10, a11, b1 = (a[:, j] for j in range(6))
        goes_on = leaves & (nb >= 0) & (i < max_crossings)
        ou, ov = _on_edge(edge, t, quad)
        go = jnp.where(moving, 1, 0)
        xu, xv = jnp.where(leaves, ou, u + go * ru), jnp.where(leaves, ov, v + go * rv)
        left = jnp.where(leaves, 1 - tau, 0)
        ru, rv = left * ru, left * rv

        def turn(wu, wv, bu=0, bv=0):  # the edge's map, or its linear part
            mu, mv = a00 * wu + a01 * wv + bu, a10 * wu + a11 * wv + bv
            return jnp.where(goes_on, mu, wu), jnp.where(goes_on, mv, wv)

        u, v = _clip(*turn(xu, xv, b0, b1), quad)
        ru, rv = turn(ru, rv)
        entry = jnp.where(goes_on, nb_edge, -1)
        return (i + 1, jnp.where(goes_on, nb, face), u, v, ru, rv, *turn(su, sv), goes_on,
                _exit(u, v, ru, rv, entry, quad))

    # Each pass crosses one edge or ends the walk: max_crossings + 1 passes at most.
    u, v = _clip(uv[:, 0].astype(dtype), uv[:, 1].astype(dtype), quad)
    du, dv = delta[:, 0].astype(dtype), delta[:, 1].astype(dtype)
    start = (0, face_ids.astype(jnp.int32), u, v, du, dv, du, dv, jnp.ones(m, dtype=bool),
             _exit(u, v, du, dv, jnp.full(m, -1, jnp.int32), quad))
    busy = lambda state: (state[0] <= max_crossings) & jnp.any(state[8])  # noqa: E731
    _, face, u, v, _, _, su, sv, _, _ = jax.lax.while_loop(busy, cross, start)
    uv = jnp.stack([u, v], axis=1)
    return (face, uv, jnp.stack([su, sv], axis=1)) if return_step else (face, uv)
