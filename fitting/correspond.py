"""Closest points on a triangle mesh: exact point-triangle projection with barycentric coordinates.

:class:`ClosestPoints` indexes a triangle mesh once and answers, for many query points at a time,
the closest point on the mesh, its triangle and its barycentric coordinates. This is how the fit
finds *footpoints*: for fixed ``(triangle, barycentric)`` pairs a footpoint on the refined surface
``S @ cage`` is linear in the cage, so the scan-to-surface residuals are linear too.

Three kinds of query (``search``):

* ``"exact"``: libigl's axis-aligned bounding-box tree (``igl.AABB``, float64), built on the
  first exact query; the barycentric coordinates come from its closest point (a degenerate
  triangle's from the projection below). Measured against the candidate search below with 8 candidates
  (``benchmarks/bench_closest.py``, the two queries of a fitting iteration on three scans):
  1.5-2.9x faster on five of six, 0.81x on the sixth, and exact where the candidates missed by
  up to 2.3e-4 of the diagonal. (It replaced the candidate search's certification rounds.)
* ``"bvh"`` (what the fit's iterations use, :class:`fitting.FitOptions` ``search``): fcpw's
  bounding-volume hierarchy in float32 (coordinates taken relative to the mesh's centre) finds the
  triangle, and the footpoint is then projected onto that triangle in float64. Where two
  triangles are within float32 rounding of each other the other one may win, so a distance can
  exceed the exact one by float32 rounding of the mesh's size (at most 4e-8 of the diagonal on
  the bunny's 640k refined triangles). Building and querying the 640k triangles' tree takes
  0.46x libigl's time (``benchmarks/bench_closest.py --meshes bunny --cage 5000 --points
  100000``); a batch runs on worker threads fcpw starts per call, one a core, the caller waiting
  (``benchmarks/README.md``, issue 6). Upper bounds of the distances (``within``: the
  distance to a triangle of an earlier search) prune the search without changing its result;
  ``previous`` (that search's triangles) bounds it so and keeps their projections where they win again.
* ``"candidates"`` (what ``FitOptions(candidates=k)`` asks of the fit's
  iterations): k-d trees (``scipy.spatial.cKDTree``) of triangle centroids give the ``k`` nearest
  centroids of each query point, each candidate is projected exactly and the nearest projection
  wins; a point whose true closest triangle is not among them gets a slightly farther footpoint.
  Triangles are grouped into tiers by their circumradius-like size (factors of 4), each with its
  own tree, so that a few large triangles (scans, decimated cages) are still found.

The projection (Ericson, *Real-Time Collision Detection*, 2005, section 5.1.5: the Voronoi regions
of the triangle's vertices, edges and face) handles degenerate (zero-area) triangles: it falls
back to the nearest of their edges' points.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import dataclass

import numpy as np

from subdiv_jax.errors import OptionError

from .errors import FitError

#: Candidates per query point of a ``search="candidates"`` query.
DEFAULT_K = 8
#: The kinds of query (module docstring).
SEARCHES = ("exact", "bvh", "candidates")
#: fcpw's tree builds by :class:`ClosestPoints` ``tree``: a mesh indexed for one query, or for many.
TREES = ("fast", "sah")
#: Slack of a ``within`` bound, relative to the mesh's bounding-box diagonal (float32 rounding of
#: fcpw's distances is about 1e-7 of it): a bound a little short still finds the same triangle.
_WITHIN_SLACK = 1e-5
_TIER_FACTOR = 4.0
# Candidate projections per numpy chunk (keeps the temporaries in cache).
_CHUNK = 16384
#: Points per block of a ``search="bvh"`` query (each point's result is its own: the blocks bound
#: the temporaries, fcpw's hit list and the corners, to a few MB instead of 50 for 320k points).
_BVH_BLOCK = 1 << 16
#: A hit's triangle (``map`` of it: 0.9x a generator's time, 8.0 against 8.8 ms for 64k hits).
_PRIMITIVE = operator.attrgetter("primitive_index")
#: Bits a coordinate of :func:`spatial_order`'s grid (1024 cells an axis: a 30-bit Morton code).
_ORDER_BITS = 10


def spatial_order(p: np.ndarray) -> np.ndarray:
    """``[M]`` an order of the points ``p [M, 3]`` along a Morton (Z-order) curve of a
    ``2^10``-cell grid over their bounding box: neighbours in it are near in space, so a tree
    query of the points in this order finds its nodes in cache (fcpw: 0.5x the time of the
    fit's 20,000 scan points, drawn in random order, on spot's 128k refined triangles). Made a
    column at a time (numpy's broadcasts over ``[M, 3]`` are several times slower) in int32:
    about 30 ms for 320k points, most of it the sort."""
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    lo, hi = _bounds(p)
    size = float((hi - lo).max())
    cells = (1 << _ORDER_BITS) - 1
    scale = cells / size if size > 0 else 0.0
    code = np.zeros(len(p), dtype=np.int32)
    for axis in range(3):
        v = ((p[:, axis] - lo[axis]) * scale).astype(np.int32)  # 25x faster than to int64
        np.clip(v, 0, cells, out=v)
        v |= v << 16  # spread the 10 bits three apart: bit b to bit 3b
        v &= 0x030000FF
        v |= v << 8
        v &= 0x0300F00F
        v |= v << 4
        v &= 0x030C30C3
        v |= v << 2
        v &= 0x09249249
        code |= v << axis
    return np.argsort(code)


def _put_rows(out: np.ndarray, at: np.ndarray, rows: np.ndarray) -> None:
    """``out[at] = rows`` for ``out [M, C]``, a column at a time (0.3x the time for 65k random
    rows of 3)."""
    for c in range(out.shape[1]):
        out[:, c][at] = rows[:, c]


def _centred32(p: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``[M, 3]`` float32 in Fortran order (fcpw's layout): ``p [M, 3] - centre [3]`` in float64,
    rounded; a column at a time (0.2x the time of ``np.asfortranarray(p - centre, np.float32)``)."""
    out = np.empty(p.shape, dtype=np.float32, order="F")
    for axis in range(p.shape[1]):
        out[:, axis] = p[:, axis] - centre[axis]
    return out


def _bounds(p: np.ndarray):
    """``(lo [3], hi [3])`` the bounding box of ``p [M, 3]`` (M >= 1), a column at a time: numpy
    reduces the outer axis of ``[M, 3]`` 15x slower (25 ms for 320k points)."""
    columns = [p[:, axis] for axis in range(p.shape[1])]
    return np.array([c.min() for c in columns]), np.array([c.max() for c in columns])


@dataclass(frozen=True)
class Footpoints:
    """Closest points of ``M`` query points on a triangle mesh.

    Attributes:
        points: ``[M, 3]`` the closest points.
        distance: ``[M]`` distances from the query points.
        face: ``[M]`` index of the triangle each closest point lies on.
        bary: ``[M, 3]`` barycentric coordinates in that triangle (non-negative, sum 1).
    """

    points: np.ndarray
    distance: np.ndarray
    face: np.ndarray
    bary: np.ndarray


def project_to_triangles(p, a, b, c):
    """Closest points of ``p [n, 3]`` on triangles ``(a, b, c)`` (each ``[n, 3]``).

    Returns ``(closest [n, 3], bary [n, 3], squared distance [n])``, float64.
    """
    p = np.asarray(p, np.float64).reshape(-1, 3)
    corners = np.stack([np.asarray(x, np.float64).reshape(-1, 3) for x in (a, b, c)], axis=1)
    bary, d2 = _project(p, corners)
    closest = np.einsum("ni,nij->nj", bary, corners)
    return closest, bary, d2


def _project(p: np.ndarray, corners: np.ndarray, chunk: int = _CHUNK):
    """Barycentric coordinates ``[n, 3]`` and squared distances ``[n]`` of the closest points of
    ``p [n, 3]`` on the triangles ``corners [n, 3, 3]``, in cache-sized chunks."""
    n = len(p)
    bary = np.empty((n, 3))
    d2 = np.empty(n)
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        t = corners[s:e]
        w, d = _project_chunk(p[s:e].T, t[:, 0].T, t[:, 1].T, t[:, 2].T)
        bary[s:e] = w.T
        d2[s:e] = d
    return bary, d2


def _project_chunk(p, a, b, c):
    """Structure-of-arrays kernel: ``p, a, b, c`` are ``[3, n]``; returns ``(bary [3, n], d2 [n])``.

    The closest point of a triangle is the orthogonal projection onto its plane when that falls
    inside the triangle, else the closest point of one of its three edges (a clamped segment
    projection, which covers the corners and degenerate triangles too).
    """
    ax, ay, az = a[0] - p[0], a[1] - p[1], a[2] - p[2]  # corners relative to the query point
    bx, by, bz = b[0] - p[0], b[1] - p[1], b[2] - p[2]
    cx, cy, cz = c[0] - p[0], c[1] - p[1], c[2] - p[2]
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    d00 = abx * abx + aby * aby + abz * abz
    d01 = abx * acx + aby * acy + abz * acz
    d11 = acx * acx + acy * acy + acz * acz
    r0 = -(ax * abx + ay * aby + az * abz)
    r1 = -(ax * acx + ay * acy + az * acz)
    det = d00 * d11 - d01 * d01
    ok = det > 1e-12 * d00 * d11
    det = np.where(ok, det, 1.0)
    s = (d11 * r0 - d01 * r1) / det
    t = (d00 * r1 - d01 * r0) / det
    inside = ok & (s >= 0) & (t >= 0) & (s + t <= 1)
    qx, qy, qz = ax + s * abx + t * acx, ay + s * aby + t * acy, az + s * abz + t * acz
    best = np.where(inside, qx * qx + qy * qy + qz * qz, np.inf)
    w = [1.0 - s - t, s, t]
    corner = ((ax, ay, az), (bx, by, bz), (cx, cy, cz))
    zero = np.zeros_like(s)
    for i0, i1 in ((0, 1), (1, 2), (2, 0)):
        ex, ey, ez = corner[i0]
        fx, fy, fz = corner[i1]
        dx, dy, dz = fx - ex, fy - ey, fz - ez
        ll = dx * dx + dy * dy + dz * dz
        u = -(ex * dx + ey * dy + ez * dz) / np.where(ll > 0, ll, 1.0)
        np.clip(u, 0.0, 1.0, out=u)
        qx, qy, qz = ex + u * dx, ey + u * dy, ez + u * dz
        dq = qx * qx + qy * qy + qz * qz
        better = dq < best
        best = np.where(better, dq, best)
        for i in range(3):
            value = 1.0 - u if i == i0 else (u if i == i1 else zero)
            w[i] = np.where(better, value, w[i])
    return np.stack(w), best


def _gram(corners: np.ndarray):
    """``(e1, e2, d00, d01, d11, det, flat)`` of triangles ``corners [M, 3, 3]``: the edges from
    the first corner, their Gram matrix and determinant, and which triangles are too degenerate
    for barycentric coordinates."""
    a = corners[:, 0]
    e1, e2 = corners[:, 1] - a, corners[:, 2] - a
    d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    det = d00 * d11 - d01 * d01
    return e1, e2, d00, d01, d11, det, ~(det > 1e-12 * d00 * d11)


def _barycentric(q: np.ndarray, corners: np.ndarray):
    """``(bary [M, 3], flat [M])``: the barycentric coordinates of points ``q [M, 3]`` lying on
    triangles ``corners [M, 3, 3]`` (clipped to the triangle), and which triangles are too
    degenerate for them."""
    e1, e2, d00, d01, d11, det, flat = _gram(corners)
    d = q - corners[:, 0]
    r0, r1 = (d * e1).sum(1), (d * e2).sum(1)
    det = np.where(flat, 1.0, det)
    s = np.clip((d11 * r0 - d01 * r1) / det, 0.0, 1.0)
    t = np.clip((d00 * r1 - d01 * r0) / det, 0.0, 1.0)
    total = np.maximum(s + t, 1.0)
    s, t = s / total, t / total
    return np.stack([1.0 - s - t, s, t], axis=1), flat


class ClosestPoints:
    """An index of a triangle mesh for closest-point queries (see the module docstring).

    Args:
        vertices: ``[V, 3]`` float.
        triangles: ``[F, 3]`` int.
        k: candidates per query point of a ``search="candidates"`` query.
        tree: fcpw's tree of a ``search="bvh"`` query (:data:`TREES`): ``"fast"`` to build
            (longest-axis centre splits: a mesh queried once), ``"sah"`` to query (surface area
            heuristic: 0.64x the query time of 320k points on the bunny's 50k triangles, 3x the
            build time of 0.014 s; not the fit's: other triangles win at float32 ties, which moves
            the last printed digits of the benchmarks' fits).
    """

    def __init__(self, vertices, triangles, *, k: int = DEFAULT_K, tree: str = "fast"):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3 or len(self.triangles) == 0:
            raise ValueError(f"triangles must be a non-empty [F, 3] array, got {self.triangles.shape}")
        if tree not in TREES:
            raise OptionError(f"tree must be one of {TREES}, got {tree!r}")
        self.k = int(k)
        self.tree = tree
        self._aabb = None
        self._bvh = None
        self._last = None  # ([M] triangles, [M] spatial order) of the last "bvh" query
        self._tiers = None

    def query(self, points, *, search: str = "exact", within=None, previous=None) -> Footpoints:
        """Closest points on the mesh of ``points [M, 3]`` by one of :data:`SEARCHES`: exact
        (libigl), ``"bvh"`` (fcpw's float32 tree picks the triangle, the footpoint is projected
        in float64) or ``"candidates"`` (the best of the ``k`` triangles with the nearest
        centroids, each projection exact). ``within [M]``: upper bounds of the distances (say, to
        triangles found before); the ``"bvh"`` search skips what lies farther (a point with no
        triangle that near is searched again without), the others ignore it. ``previous [M]``:
        triangles found before (``"bvh"`` only, instead of ``within``): the distances to them
        bound the search, and their projections are kept where it finds the same triangle (the
        same footpoints as without, one projection fewer). A ``"bvh"`` query given neither takes
        the triangles of this index's last ``"bvh"`` query as ``previous`` where that had as many
        points (the fit's queries of the moving refined vertices against the scan: 0.6-0.7x the
        time at scale), and its points' :func:`spatial_order`; the result is the same."""
        if search not in SEARCHES:
            raise OptionError(f"search must be one of {SEARCHES}, got {search!r}")
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if search == "bvh":
            if not np.isfinite(p).all():
                raise FitError(f"closest points asked for {int((~np.isfinite(p)).any(axis=1).sum())} non-finite points")
            last = self._last if self._last is not None and len(self._last[0]) == len(p) else (None, None)
            if within is None and previous is None:
                previous = last[0]
            fp, order = self._bvh_query(p, within, previous, last[1])
            self._last = (fp.face.copy(), order)
            return fp
        if search == "exact":
            d2, face, closest = self._exact(p)
            corners = self._corners_of(face)
            bary, flat = _barycentric(np.asarray(closest), corners)
            if flat.any():  # degenerate triangles: their nearest edge point
                bary[flat], d2[flat] = _project(p[flat], corners[flat])
        else:
            face, bary, d2 = self._nearest_candidates(p)
            corners = np.take(self._corners, face, axis=0)
        closest = np.einsum("mi,mij->mj", bary, corners)
        return Footpoints(points=closest, distance=np.sqrt(d2), face=face, bary=bary)

    def _bvh_query(self, p, within, previous=None, order=None):
        """``(Footpoints, order)``: the ``"bvh"`` search of ``p [M, 3]`` (finite) in blocks of
        :data:`_BVH_BLOCK` points taken in ``order [M]`` (a permutation; :func:`spatial_order`
        of ``p`` if ``None``); ``previous [M]``: earlier triangles, projected onto first
        (:meth:`query`). Every point's result is its own: the order changes the time, not the result."""
        m = len(p)
        within = None if within is None else np.asarray(within, dtype=np.float64)
        if previous is not None:
            previous = np.asarray(previous, dtype=np.int64)
            if previous.shape != (m,):
                raise ValueError(f"previous must hold one triangle per point, got {previous.shape} for {m} points")
        order = spatial_order(p) if order is None else order
        closest, d2, face, bary = np.empty((m, 3)), np.empty(m), np.empty(m, dtype=np.int64), np.empty((m, 3))
        for s in range(0, m, _BVH_BLOCK):
            at = order[s:s + _BVH_BLOCK]  # a block of neighbours, written back to their rows
            q = np.take(p, at, axis=0)
            bound = None if within is None else within[at]
            if previous is not None:  # the projections onto the earlier triangles bound the search
                corners = self._corners_of(previous[at])
                w, dd = _project(q, corners)
                bound = np.sqrt(dd)
            found = self._bvh_faces(q, bound)
            if previous is None:
                corners = self._corners_of(found)
                w, dd = _project(q, corners)
            else:  # only the points whose triangle changed are projected again
                moved = np.flatnonzero(found != previous[at])
                corners[moved] = self._corners_of(found[moved])
                w[moved], dd[moved] = _project(q[moved], corners[moved])
            face[at], d2[at] = found, dd
            _put_rows(bary, at, w)
            _put_rows(closest, at, np.einsum("mi,mij->mj", w, corners))
        return Footpoints(points=closest, distance=np.sqrt(d2), face=face, bary=bary), order

    def _corners_of(self, faces: np.ndarray) -> np.ndarray:
        """``[R, 3, 3]`` the corners of the triangles ``faces [R]`` (``np.take``: 0.1-0.2x the time
        of ``vertices[triangles[faces]]`` for 65k random triangles, the same values)."""
        return np.take(self.vertices, np.take(self.triangles, faces, axis=0), axis=0)

    def distances(self, points) -> np.ndarray:
        """``[M]`` the distances of the exact :meth:`query` of ``points [M, 3]``, without the
        footpoints (what the report measures)."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        d2, face, _ = self._exact(p)
        corners = self._corners_of(face)
        flat = _gram(corners)[-1]
        if flat.any():  # degenerate triangles: their nearest edge point, as in query
            d2[flat] = _project(p[flat], corners[flat])[1]
        return np.sqrt(d2)

    def _exact(self, p):
        """libigl's ``(squared distances [M] >= 0, triangles [M], closest points [M, 3])``, the
        points queried in :func:`spatial_order`."""
        if self._aabb is None:
            import igl

            self._aabb = igl.AABB()
            self._aabb.init(self.vertices, self.triangles)
        order = spatial_order(p)  # each point's result is its own (the order: 0.5x the time)
        d2, face, closest = self._aabb.squared_distance(self.vertices, self.triangles, np.take(p, order, axis=0))
        out = np.empty(len(p)), np.empty(len(p), dtype=np.int64), np.empty((len(p), 3))
        out[0][order], out[1][order] = np.maximum(d2, 0.0), face
        _put_rows(out[2], order, np.asarray(closest))
        return out

    def _bvh_faces(self, p, within=None) -> np.ndarray:
        """``[M]`` the triangle fcpw's float32 tree finds closest to each of ``p [M, 3]``,
        searched within the distances ``within [M]`` (plus :data:`_WITHIN_SLACK`) where given."""
        import fcpw

        if self._bvh is None:
            lo, hi = _bounds(self.vertices)
            scene = fcpw.scene_3D()
            scene.set_object_count(1)
            scene.set_object_vertices(_centred32(self.vertices, 0.5 * (lo + hi)), 0)
            scene.set_object_triangles(np.asfortranarray(self.triangles, dtype=np.int32), 0)
            kind = fcpw.aggregate_type.bvh_surface_area if self.tree == "sah" else fcpw.aggregate_type.bvh_longest_axis_center
            scene.build(kind, True)
            self._bvh = (scene, 0.5 * (lo + hi), float(np.linalg.norm(hi - lo)))
        scene, centre, diagonal = self._bvh
        query = _centred32(p, centre)
        if within is None:
            face = _fcpw_faces(scene, query, np.full(len(p), np.inf, dtype=np.float32))
        else:
            radius = np.asarray(within, dtype=np.float64) * (1.0 + _WITHIN_SLACK) + _WITHIN_SLACK * diagonal
            face = _fcpw_faces(scene, query, np.where(np.isfinite(radius), radius**2, np.inf).astype(np.float32))
            missed = np.flatnonzero(face < 0)  # no triangle within the bound: a wrong bound
            if missed.size:
                face[missed] = _fcpw_faces(scene, np.asfortranarray(query[missed]),
                                           np.full(missed.size, np.inf, dtype=np.float32))
        if len(face) and (face.min() < 0 or face.max() >= len(self.triangles)):
            raise FitError("fcpw's closest-point search found no triangle for some points (a mesh of non-finite vertices?)")
        return face

    @functools.cached_property
    def _corners(self) -> np.ndarray:
        """``[F, 3, 3]`` the triangles' corners (the candidate search's)."""
        return self.vertices[self.triangles]

    def _nearest_candidates(self, p):
        """``(face [M], bary [M, 3], d2 [M])``: the best projection onto the ``k`` triangles of
        each tier whose centroids are nearest."""
        m = len(p)
        best_d2 = np.full(m, np.inf)
        best_face = np.zeros(m, dtype=np.int64)
        best_bary = np.zeros((m, 3))
        for members, tree in self._candidate_tiers():
            k = min(self.k, len(members))
            cand = np.asarray(tree.query(p, k=k, workers=-1)[1]).reshape(m, -1)
            faces = members[cand]  # [M, k]
            bary, d2 = _project(np.repeat(p, k, axis=0), self._corners[faces.reshape(-1)])
            d2 = d2.reshape(m, k)
            j = np.argmin(d2, axis=1)
            rows = np.arange(m)
            better = d2[rows, j] < best_d2
            best_d2[better] = d2[rows, j][better]
            best_face[better] = faces[rows, j][better]
            best_bary[better] = bary.reshape(m, k, 3)[rows, j][better]
        return best_face, best_bary, best_d2

    def _candidate_tiers(self):
        """``[(member triangles, k-d tree of their centroids)]``, by size (module docstring)."""
        if self._tiers is None:
            from scipy.spatial import cKDTree

            centroid = self._corners.mean(axis=1)
            radius = np.sqrt(((self._corners - centroid[:, None, :]) ** 2).sum(axis=2).max(axis=1))
            self._tiers = []
            bound = max(float(np.median(radius)) * 2.0, 1e-300)
            remaining = np.arange(len(radius))
            while remaining.size:
                inside = radius[remaining] <= bound
                if inside.any():
                    self._tiers.append((remaining[inside], cKDTree(centroid[remaining[inside]])))
                remaining = remaining[~inside]
                bound *= _TIER_FACTOR
        return self._tiers


def _fcpw_faces(scene, query: np.ndarray, squared_radii: np.ndarray) -> np.ndarray:
    """``[M]`` fcpw's closest triangles of ``query [M, 3]`` (float32, Fortran order) within
    ``squared_radii [M]``; ``-1`` where none is that near."""
    import fcpw

    found = fcpw.interaction_3D_list()
    scene.find_closest_points(query, squared_radii, found)
    return np.fromiter(map(_PRIMITIVE, found), dtype=np.int64, count=len(query))


def closest_points(vertices, triangles, points, *, k: int = DEFAULT_K) -> Footpoints:
    """One-off :meth:`ClosestPoints.query` (builds the index, then queries ``points``)."""
    return ClosestPoints(vertices, triangles, k=k).query(points)


def face_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals ``[F, 3]`` of triangles (zero for degenerate ones)."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 0, n / np.where(norm > 0, norm, 1.0), 0.0)
