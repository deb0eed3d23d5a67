"""The characteristic map: the control net of the subdominant eigenvectors, refined a few more
steps and checked for regularity and injectivity (:class:`CharacteristicMap`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..neighbourhood import ring_disk
from ..topology import build_topology
from .dual import map_disk, refined_centre
from .neighbourhood import LocalMatrix, pad_first, ring_walk


@dataclass(frozen=True)
class CharacteristicMap:
    """The characteristic map's control net after ``levels`` more steps, and the checks on it.

    Attributes:
        points: ``[M, 2]`` (curves ``[M]``) refined control points.
        faces: ``[F, k]`` refined faces over ``points`` (``None`` for curves).
        regular: every face keeps the orientation (curves: the points are strictly monotone).
        injective: the faces do not overlap and the outline winds once around the centre
            (half disk: no overlap; curves: as ``regular``).
        winding: turns of the outline around the centre (``None`` at a boundary and for curves).
        overlap: sum of the face areas over the area inside the outline, minus 1.
        eigenvalues: the eigenvalues whose eigenvectors make the map.
    """

    points: np.ndarray
    faces: np.ndarray | None
    regular: bool
    injective: bool
    winding: int | None
    overlap: float
    eigenvalues: tuple


def surface_map(scheme, local: LocalMatrix, basis: np.ndarray, values, boundary, levels, options) -> CharacteristicMap:
    from ..plan import plan as make_plan

    # A disk just larger than N_k: refined rows that reach its rim are not used anyway.
    if local.face_centred:
        faces, vertices = map_disk(int(np.sum(local.layer == 0)), local.ring)
    else:
        n = int(build_topology(local.mesh_faces).valence[0])
        faces = ring_disk(n, local.ring + 2, local.faces.shape[1] == 4, boundary)
        vertices, _ = ring_walk(build_topology(faces), 0, 0, local.ring)  # the same order as local.parent
    if len(vertices) != len(local.parent):  # pragma: no cover - the walk is canonical
        raise AssertionError("the characteristic map's disk does not hold the neighbourhood")
    p = make_plan(faces, scheme, levels * local.steps, **options)
    m = p.matrix().tocsr()
    control = np.zeros((faces.n_vertices, 2))
    control[vertices] = _whiten(basis[:, :2])
    inside = np.zeros(faces.n_vertices, dtype=bool)
    inside[vertices] = True
    # Rows that depend on N_k alone are exact samples of the map's control net.
    absm = abs(m)
    complete = np.isclose(absm @ inside.astype(np.float64), absm @ np.ones(faces.n_vertices), atol=1e-12, rtol=0)
    pts = m @ control
    fine = pad_first(p.faces)
    ok = np.all(complete[fine], axis=1)
    # The faces joined to the centre: vertex 0 in every level, or a corner of the refined n-gon.
    centre = refined_centre(m, vertices[local.layer == 0]) if local.face_centred else 0
    fine = _component(fine[ok], centre)
    areas = signed_areas(pts, fine)
    sign = np.sign(areas.sum()) or 1.0
    regular = bool(len(areas) and np.all(areas * sign > 1e-14 * np.abs(areas).max()))
    loops = _outlines(fine)
    loop_areas = [_polygon_area(pts[lp]) for lp in loops]
    outline = loops[int(np.argmax(np.abs(loop_areas)))] if loops else None
    enclosed = abs(sum(loop_areas))  # the outer loop less the holes
    overlap = float(np.abs(areas).sum() / enclosed - 1) if enclosed > 0 else np.inf
    winding = None
    if not boundary and outline is not None:
        ang = np.arctan2(pts[outline, 1], pts[outline, 0])
        d = np.diff(np.concatenate([ang, ang[:1]]))
        winding = int(round(abs(np.sum((d + np.pi) % (2 * np.pi) - np.pi)) / (2 * np.pi)))
    injective = bool(regular and outline is not None and abs(overlap) < 1e-6 and (boundary or winding == 1))
    return CharacteristicMap(points=pts, faces=fine, regular=regular, injective=injective, winding=winding,
                             overlap=overlap, eigenvalues=tuple(values))


def _whiten(xy: np.ndarray) -> np.ndarray:
    """The map is defined up to a linear map of the plane: take the one that makes the control
    points' second moments isotropic (a rotationally symmetric map then looks symmetric)."""
    cov = xy.T @ xy
    w, u = np.linalg.eigh(cov)
    if w.min() <= 1e-14 * max(w.max(), 1e-300):
        return xy
    return xy @ u @ np.diag(w ** -0.5) @ u.T  # symmetric positive definite: keeps orientation


def signed_areas(pts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    x, y = pts[faces, 0], pts[faces, 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _component(faces: np.ndarray, vertex: int) -> np.ndarray:
    """The faces connected (through shared vertices) to ``vertex``."""
    if len(faces) == 0:
        return faces
    n = int(faces.max()) + 1
    f_ids = np.repeat(np.arange(len(faces)), faces.shape[1])
    g = sp.coo_matrix((np.ones(faces.size), (f_ids, faces.reshape(-1))), shape=(len(faces), n)).tocsr()
    adj = (g @ g.T).tocsr()
    _, label = connected_components(adj, directed=False)
    mine = np.nonzero((faces == vertex).any(axis=1))[0]
    return faces[np.isin(label, label[mine])] if len(mine) else faces[:0]


def _outlines(faces: np.ndarray) -> list[np.ndarray]:
    """The boundary loops of a set of faces (vertex ids in order; the outer loop counter-clockwise
    for faces oriented so, holes the other way); loops through a vertex twice are split there."""
    src = faces.reshape(-1)
    dst = np.roll(faces, -1, axis=1).reshape(-1)
    key = set(zip(src.tolist(), dst.tolist()))
    nxt: dict[int, list[int]] = {}
    for a, b in zip(src.tolist(), dst.tolist()):
        if (b, a) not in key:
            nxt.setdefault(a, []).append(b)
    loops = []
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        while True:
            b = nxt[loop[-1]].pop()
            if not nxt[loop[-1]]:
                del nxt[loop[-1]]
            if b == start:
                break
            loop.append(b)
            if b not in nxt:  # an open chain: not a closed outline
                return []
        loops.append(np.array(loop))
    return loops


def curve_map(scheme, local: LocalMatrix, vec, value, boundary, levels, options) -> CharacteristicMap:
    from .. import curves

    n_points = 33
    m = curves.plan(n_points, scheme, levels, not boundary, **options).matrix().tocsr()
    c = 0 if boundary else n_points // 2
    k = local.ring
    offs = np.arange(0, k + 1) if boundary else np.arange(-k, k + 1)
    control = np.zeros(n_points)
    control[c + offs] = vec
    inside = np.zeros(n_points)
    inside[c + offs] = 1.0
    absm = abs(m)
    complete = np.isclose(absm @ inside, absm @ np.ones(n_points), atol=1e-12, rtol=0)
    pts = (m @ control)[complete]
    d = np.diff(pts)
    scale = np.abs(pts).max() or 1.0
    monotone = bool(len(d) and (np.all(d > 1e-12 * scale) or np.all(d < -1e-12 * scale)))
    return CharacteristicMap(points=pts, faces=None, regular=monotone, injective=monotone, winding=None,
                             overlap=0.0, eigenvalues=(value,))
