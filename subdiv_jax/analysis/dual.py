"""Face-centred local subdivision matrices of the dual schemes (``doo_sabin``, ``midedge``,
``biquartic``), for :mod:`subdiv_jax.analysis`.

A dual scheme keeps no old vertex: the extraordinary element it leaves behind is an ``n``-gon
(the dual of a valence-``n`` vertex; after one step every vertex has valence 4). The canonical
mesh is an ``n``-gon with regular rings of quads around it (:func:`face_disk`), and the
neighbourhood ``N_k`` is numbered as the primal one, breadth first over faces, but from the
central face's corners: ``N_0`` is the ``n``-gon's corners, ``N_k`` every vertex of a face touching
``N_{k-1}``. One step of the scheme's own plan maps the ``n``-gon to one child ``n``-gon: the
child face of ``n`` corners whose stencils put the most weight on the parent ``n``-gon. Its
corners are matched to the parent's from the child corner whose stencil weighs the parent's first
corner most; where two child corners tie (midedge turns the ``n``-gon by half a sector per
step), two steps are analysed together. Doo-Sabin's ``N_0`` is already invariant (its matrix is
the circulant of the corner weights); midedge's is over two steps.

No boundary analysis: under this package's boundary rules for the dual schemes the boundary
valence does not survive. After two steps every boundary face of Doo-Sabin and biquartic is a quad
with two faces at each boundary vertex, and midedge's boundary alternates triangles and pentagons,
whatever the valence was. An ``n``-gon near the boundary moves away from it in face rings at
every step, so its analysis is the interior one.
"""

from __future__ import annotations

import numpy as np

from ..errors import OptionError
from ..mesh import Faces
from ..neighbourhood import refine_disk, ring_disk
from ..topology import build_topology
from .neighbourhood import MAX_RING, LocalMatrix, faces_among, invariant_block, walk_from

_TIE = 1e-12


def face_disk(n: int, rings: int) -> Faces:
    """An ``n``-gon (face 0, corners ``0 .. n-1`` counter-clockwise) with ``rings`` regular rings
    of quads around it: the dual of a valence-``n`` vertex with ``rings + 1`` rings of quads."""
    primal = build_topology(ring_disk(n, rings + 1, True, False))
    offsets, _, ring_f = primal.rings
    inner = np.nonzero(~primal.boundary_vertex)[0]  # vertex 0 first: the n-gon is face 0
    polygons = [ring_f[offsets[v] : offsets[v + 1]] for v in inner]
    flat = np.concatenate(polygons)
    _, first = np.unique(flat, return_index=True)
    number = np.empty(primal.n_faces, dtype=np.int64)
    used = flat[np.sort(first)]  # primal faces in the order they first appear
    number[used] = np.arange(len(used))
    sizes = np.array([len(p) for p in polygons])
    return Faces(corners=number[flat], offsets=np.concatenate([[0], np.cumsum(sizes)]), n_vertices=len(used))


def face_walk(topo, face: int, start: int, depth: int) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices, layer)`` of ``N_0 .. N_depth`` around ``face``, from its corner ``start``."""
    corners = topo.faces.corners[topo.faces.offsets[face] : topo.faces.offsets[face + 1]]
    return walk_from(topo, np.roll(corners, -start), face, depth)


def centre_face(s, child_faces: Faces, parent_corners: np.ndarray) -> int:
    """The child face of ``len(parent_corners)`` corners whose rows of ``s`` (``[V', V]``) weigh
    the parent corners most."""
    n = len(parent_corners)
    weight = np.asarray(s[:, parent_corners].sum(axis=1)).ravel()
    sizes = child_faces.sizes
    candidates = np.nonzero(sizes == n)[0]
    total = np.add.reduceat(weight[child_faces.corners], child_faces.offsets[:-1])[candidates]
    return int(candidates[np.argmax(total)])


def child_start(s, corners: np.ndarray, first: int) -> int | None:
    """Position of the child corner (of ``corners``) that weighs parent vertex ``first`` most;
    ``None`` on a tie."""
    w = np.asarray(s[corners][:, [first]].todense()).ravel()
    best = np.nonzero(w >= w.max() - _TIE)[0]
    return int(best[0]) if len(best) == 1 else None


def dual_matrix(scheme: str, n: int, options: dict, ring: int | None = None):
    """The smallest invariant face-centred neighbourhood's :class:`~subdiv_jax.analysis.LocalMatrix`
    (``ring=None``) or that of ``N_ring``, around an ``n``-gon."""
    last_error = None
    for steps in (1, 2):
        for k in range(0, MAX_RING + 1) if ring is None else (ring,):
            faces = face_disk(n, 2 * k + 2 + 2 * steps)
            disk = refine_disk(faces, scheme, steps, options)
            s, parent_topo, child_topo, child_faces = disk.matrix, disk.parent, disk.child, disk.child_faces
            parent, p_layer = face_walk(parent_topo, 0, 0, k)
            face = centre_face(s, child_faces, parent[:n])
            own = child_faces.corners[child_faces.offsets[face] : child_faces.offsets[face + 1]]
            start = child_start(s, own, int(parent[0]))
            if start is None:
                break  # the step turns the n-gon by half a sector: analyse two steps together
            child, c_layer = face_walk(child_topo, face, start, k)
            sub, why = invariant_block(s, k, (parent_topo, parent, p_layer), (child_topo, child, c_layer))
            if sub is None:
                last_error = why
                continue
            return LocalMatrix(
                matrix=sub, ring=k, steps=steps, layer=p_layer, faces=faces_among(parent_topo, parent),
                mesh_faces=faces, parent=parent, child=child, face_centred=True,
            )
        else:
            break
    what = f"the {ring}-ring is not an invariant neighbourhood" if ring is not None else (
        f"no invariant neighbourhood up to the {MAX_RING}-ring")
    raise OptionError(f"{scheme!r} around a {n}-gon: {what}" + (f" ({last_error})" if last_error else ""))


def map_disk(n: int, ring: int) -> tuple[Faces, np.ndarray]:
    """A face disk just larger than ``N_ring`` and its neighbourhood vertices in canonical order
    (the characteristic map's control net)."""
    faces = face_disk(n, ring + 2)
    vertices, _ = face_walk(build_topology(faces), 0, 0, ring)
    return faces, vertices


def refined_centre(m, corners: np.ndarray) -> int:
    """A refined vertex (row of ``m``) that weighs the ``n``-gon ``corners`` most: a vertex of the
    refined central face."""
    return int(np.argmax(np.asarray(m[:, corners].sum(axis=1)).ravel()))
