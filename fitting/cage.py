"""Initial control cages: topology-preserving quadric decimation of the scan, repaired into a
manifold mesh (polygons too), and the topology counts that check it.

* :func:`decimate` simplifies a mesh scan to about ``n`` vertices with quadric error metrics and
  collapses that keep its topology (pymeshlab), so the cage has the scan's genus and boundary
  loops at every size (``benchmarks/bench_cages.py`` compares it with plain quadric decimation,
  which pinches handles and holes into non-manifold edges).
* :func:`repair` turns a mesh into a cage every scheme can take: a scan that is not a manifold to
  begin with, or a cage given by hand, may have edges with three or more faces and vertices
  where separate fans of faces meet. One round of repair, repeated until nothing changes:

  1. merge coincident vertices, drop repeated corners, faces that use a vertex twice or have no
     area, and duplicate faces (faces are ``[F, k]`` arrays, ``-1``-padded for mixed polygons);
  2. on every edge with more than two faces keep the two largest faces and drop the others;
  3. split every non-manifold vertex into one vertex per fan of faces (a "bow-tie" becomes two
     vertices at the same position);
  4. drop connected components of fewer than :data:`MIN_COMPONENT_FACES` faces (slivers left by
     the steps above) and unreferenced vertices;
  5. make the orientation consistent (``trimesh.repair.fix_winding`` on the polygons' triangle
     fans).

  The result is checked with :func:`subdiv_jax.build_topology` (no edge with three faces, a
  consistent orientation) and for non-manifold vertices; a cage that still fails raises
  :class:`~fitting.errors.CageError`: a broken cage is never handed on.
* :func:`cage_from_points` is the route for a bare point cloud (no mesh to decimate): an
  icosphere around the points is shrink-wrapped onto their convex hull (each vertex moved along
  its ray from the hull's centre to where the ray leaves the hull), decimated to ``n`` vertices
  and repaired. This gives a genus-0 cage that the fit then pulls into the concave parts; for
  scans of another topology (handles, or an open sheet), give a cage (``--cage-mesh``) instead.
* :func:`topology_counts` gives components, boundary loops, Euler characteristic and genus of a
  manifold polygon mesh, by counting.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

import subdiv_jax as sj
from subdiv_jax.errors import NonFiniteError, OptionError, OrientationError, SubdivError

from .errors import CageError
from .targets import Target, triangulate

#: Components with fewer faces than this are dropped by :func:`repair`.
MIN_COMPONENT_FACES = 4
#: The smallest cage :func:`initial_cage` builds.
MIN_CAGE_VERTICES = 8


def initial_cage(target: Target, n_vertices: int, *, quads: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A cage of about ``n_vertices`` for ``target``: its decimated mesh, or for a point cloud
    the shrink-wrapped icosphere (see the module docstring). Always manifold. Triangles, or with
    ``quads`` a quad-dominant ``-1``-padded cage (:func:`fitting.quadcage.quad_cage`; for a point
    cloud, the icosphere cage's triangles paired into quads).

    Raises:
        OptionError: ``n_vertices`` below :data:`MIN_CAGE_VERTICES`.
        CageError: no manifold cage could be made.
    """
    from . import quadcage

    if not isinstance(n_vertices, (int, np.integer)) or n_vertices < MIN_CAGE_VERTICES:
        raise OptionError(f"the cage needs at least {MIN_CAGE_VERTICES} vertices, got {n_vertices!r}")
    if target.mesh is not None:
        v, f = target.mesh
        if n_vertices >= len(v):
            raise OptionError(
                f"a cage of {n_vertices} vertices is not smaller than the scan ({len(v)} vertices); "
                "ask for fewer"
            )
        return quadcage.quad_cage(v, f, n_vertices) if quads else decimate(v, f, n_vertices)
    if n_vertices >= len(target.points):
        raise OptionError(
            f"a cage of {n_vertices} vertices is not smaller than the point cloud ({len(target.points)} points); ask for fewer"
        )
    cv, cf = cage_from_points(target.points, n_vertices)
    return quadcage.paired_cage(cv, cf, len(cv)) if quads else (cv, cf)


#: :func:`decimate` stops collapsing once the cage is within this fraction above the vertex count asked
#: for (at 0.03 the demosthenes scan asked for 1,007 got 1,030: a 2 % larger budget than the baseline's cage).
VERTEX_TOLERANCE = 0.01
#: Each retry of :func:`decimate` whose cage lost the scan's topology asks for this many times the vertices.
TOPOLOGY_RETRY_GROWTH = 1.25
#: Retries of :func:`decimate` before it gives up on a cage with the scan's topology.
TOPOLOGY_RETRIES = 6
#: Every parameter of pymeshlab's quadric edge collapse but the face target. pymeshlab keeps a
#: filter's last parameters for later calls in the process, so none is left to its default.
_COLLAPSE = dict(
    targetperc=0.0, qualitythr=0.3, preserveboundary=False, boundaryweight=1.0, preservenormal=False,
    preservetopology=True, optimalplacement=True, planarquadric=True, planarweight=0.001,
    qualityweight=False, autoclean=True, selected=False,
)


def decimate(vertices, faces, n_vertices: int, *, rounds: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Topology-preserving quadric decimation to about ``n_vertices`` vertices, then :func:`repair`.

    pymeshlab's quadric edge collapse with ``preservetopology`` refuses every collapse that
    would change the genus, close a hole or pinch the surface (the link condition), so handles
    and boundary loops survive. The first face target comes from the Euler characteristic
    ``chi`` of the scan (a closed triangle mesh has ``F = 2 (V - chi)``); each later round
    decimates the result further, by the vertices still over the target, until the count is
    within :data:`VERTEX_TOLERANCE` or nothing more can collapse. A cage of that genus may need more vertices than
    asked for; it is then as small as the collapses allow. At the smallest sizes of a scan with
    handles and boundaries the collapses can still merge two of them (a genus-12 plate with two
    holes kept its genus from 87 vertices up, not at 75): where the scan is a manifold and the
    cage has its components but not its boundary loops or genus, the decimation is redone for
    :data:`TOPOLOGY_RETRY_GROWTH` times more vertices, up to :data:`TOPOLOGY_RETRIES` times. (A
    cage with fewer components is kept: :func:`repair` drops components that the collapses left
    with fewer than :data:`MIN_COMPONENT_FACES` faces, a scan's debris; more vertices would not
    grow them back.)

    Raises:
        CageError: no cage of at most ``n_vertices * TOPOLOGY_RETRY_GROWTH ** TOPOLOGY_RETRIES``
            vertices kept the scan's topology (the message names both).
    """
    v, f = merge_coincident(vertices, triangulate(faces))
    scan = topology_counts(f, len(v)) if manifold_problem(f, len(v)) is None else None
    ask = int(n_vertices)
    for _ in range(TOPOLOGY_RETRIES + 1):
        cv, cf = _collapse(v, f, ask, rounds)
        if scan is None:
            return cv, cf
        got = topology_counts(cf, len(cv))
        if got["components"] != scan["components"] or all(got[k] == scan[k] for k in ("boundary_loops", "genus")):
            return cv, cf
        ask = int(np.ceil(ask * TOPOLOGY_RETRY_GROWTH))
        if ask >= len(v):
            break
    raise CageError(
        f"decimation to {n_vertices} vertices gave no cage with the scan's topology ({_counts(scan)}; the "
        f"last cage, of {len(cv)} vertices: {_counts(got)}): ask for more vertices"
    )


def _counts(t: dict) -> str:
    return f"{t['components']} component(s), {t['boundary_loops']} boundary loop(s), genus {t['genus']}"


def _collapse(v, f, n_vertices: int, rounds: int) -> tuple[np.ndarray, np.ndarray]:
    """The quadric collapse rounds of :func:`decimate` on the merged triangles ``v, f``, repaired."""
    import pymeshlab

    _, n_edges, _ = _edges_of(f)
    chi = len(v) - n_edges + len(f)
    meshes = pymeshlab.MeshSet()
    meshes.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    target, faces_now = 2 * (n_vertices - chi), len(f)
    for _ in range(rounds):
        if target >= faces_now:
            break
        meshes.meshing_decimation_quadric_edge_collapse(targetfacenum=max(int(target), 4), **_COLLAPSE)
        nv, nf = meshes.current_mesh().vertex_number(), meshes.current_mesh().face_number()
        if nv <= (1 + VERTEX_TOLERANCE) * n_vertices or nf >= faces_now:
            break
        faces_now, target = nf, nf - round((nv - n_vertices) * nf / nv)
    out = meshes.current_mesh()
    return repair(out.vertex_matrix(), out.face_matrix())


#: Coordinates that agree when rounded to this many decimals are one vertex (:func:`merge_coincident`).
MERGE_DIGITS = 8


def merge_coincident(vertices, triangles) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices [V', 3] float64, triangles [F, 3] int64)``: the vertices that the triangles use,
    those whose coordinates agree to :data:`MERGE_DIGITS` decimals merged into the first of them,
    in the order of their first appearance. The result of ``trimesh.Trimesh(vertices, triangles,
    process=True, validate=False)`` on finite vertices (the tests compare them), without importing
    trimesh (0.3-0.5 s of a ``subdiv fit``).

    Raises:
        NonFiniteError: a vertex the triangles use is not finite (naming the first).
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    used = np.zeros(len(v), dtype=bool)
    used[t] = True
    kept = np.flatnonzero(used)
    bad = ~np.isfinite(v[kept]).all(axis=1)
    if bad.any():  # rounding would merge them into arbitrary vertices
        raise NonFiniteError(f"the mesh's faces use {int(bad.sum())} vertices with NaN or infinite coordinates, "
                             f"first vertex {int(kept[np.argmax(bad)])}")
    key = np.round(v[kept] * 10**MERGE_DIGITS).astype(np.int64)
    _, first, group = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # groups by their first vertex
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    new_index = np.zeros(len(v), dtype=np.int64)
    new_index[kept] = rank[group.reshape(-1)]
    return v[kept[first[order]]], new_index[t]


def cage_from_points(points, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """A genus-0 cage for a point cloud: an icosphere shrink-wrapped onto the convex hull of its
    :func:`inliers` (so outliers do not inflate it).

    Raises:
        CageError: the points span no volume (all identical, on a line or on a plane).
    """
    import trimesh

    p = inliers(np.asarray(points, dtype=np.float64))
    try:
        hull = trimesh.convex.convex_hull(p)
    except Exception as e:  # qhull raises its own errors on flat or degenerate clouds
        raise CageError(f"the points span no volume, so no closed cage can be wrapped around them ({type(e).__name__})") from None
    level = 1
    while 10 * 4**level + 2 < 2 * n_vertices and level < 8:
        level += 1
    sphere = trimesh.creation.icosphere(subdivisions=level)
    centre = np.asarray(hull.vertices).mean(axis=0)  # inside the (convex) hull
    wrapped = centre + _ray_to_hull(np.asarray(sphere.vertices), hull, centre)
    return decimate(wrapped, np.asarray(sphere.faces), n_vertices)


#: Neighbours whose mean distance measures how isolated a point is (:func:`inliers`).
OUTLIER_NEIGHBOURS = 8
#: A point is an outlier when its isolation is this many robust deviations above the median.
OUTLIER_DEVIATIONS = 6.0


def inliers(points: np.ndarray) -> np.ndarray:
    """The distinct points that are not :func:`isolated` (statistical outlier removal).

    Raises:
        CageError: fewer than 4 distinct points, or points that span no volume.
    """
    distinct = np.unique(points, axis=0)
    if len(distinct) < 4:
        raise CageError(f"the points have {len(distinct)} distinct positions: a closed cage needs a cloud that spans a volume")
    spread = np.linalg.svd(distinct - distinct.mean(axis=0), compute_uv=False)
    if spread[-1] <= 1e-9 * spread[0]:
        shape = "a line" if spread[1] <= 1e-9 * spread[0] else "a plane"
        raise CageError(f"the points lie on {shape} and span no volume: no closed cage can be wrapped around them (give one with --cage-mesh)")
    return distinct[~isolated(distinct)]


def isolated(points: np.ndarray) -> np.ndarray:
    """``[M]`` whether each point is isolated: its mean distance to its :data:`OUTLIER_NEIGHBOURS`
    nearest neighbours is more than :data:`OUTLIER_DEVIATIONS` robust (MAD) deviations above the
    median of those distances."""
    from scipy.spatial import cKDTree

    k = min(OUTLIER_NEIGHBOURS, len(points) - 1)
    if k < 1:
        return np.zeros(len(points), dtype=bool)
    isolation = cKDTree(points).query(points, k + 1)[0][:, 1:].mean(axis=1)
    median = np.median(isolation)
    mad = 1.4826 * np.median(np.abs(isolation - median))
    return isolation > median + OUTLIER_DEVIATIONS * max(mad, 1e-12 * median)


def _ray_to_hull(directions, hull, centre, chunk: int = 4096) -> np.ndarray:
    """Where the rays ``centre + t u`` leave the convex ``hull`` (one point per direction): the
    nearest of its face planes ahead of the ray. A bijection of the sphere onto the hull, so
    the wrapped icosphere keeps its topology."""
    normal = np.asarray(hull.face_normals)
    offset = np.einsum("ij,ij->i", normal, np.asarray(hull.vertices)[np.asarray(hull.faces)[:, 0]] - centre)
    out = np.empty_like(directions)
    for s in range(0, len(directions), chunk):
        u = directions[s : s + chunk]
        along = u @ normal.T  # [n, F]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(along > 1e-12, offset[None, :] / along, np.inf)
        out[s : s + chunk] = u * t.min(axis=1, keepdims=True)
    return out


def repair(vertices, faces, *, rounds: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Make a polygon mesh manifold and consistently oriented (see the module docstring).

    Args:
        vertices: ``[V, 3]``.
        faces: ``[F, k]`` (``-1``-padded for mixed polygons) or a list of vertex lists.

    Returns:
        new ``(vertices [V', 3] float64, faces [F', k'] int64)``, triangles staying ``[F', 3]``.

    Raises:
        CageError: the mesh could not be repaired.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = padded(faces)
    for _ in range(rounds):
        before = (len(v), len(f))
        v, f = _clean(v, f)
        f = _drop_overshared_edges(v, f)
        v, f = _split_nonmanifold_vertices(v, f)
        v, f = _drop_small_components(v, f)
        f = _fix_winding(v, f)
        if (len(v), len(f)) == before and manifold_problem(f, len(v)) is None:
            break
    problem = manifold_problem(f, len(v))
    if problem is not None:
        raise CageError(f"the cage could not be repaired into a manifold mesh: {problem}")
    return v, f


def manifold_problem(faces, n_vertices: int) -> str | None:
    """``None`` for a manifold, consistently oriented mesh, else what is wrong (one line)."""
    if len(faces) == 0:
        return "no faces are left"
    try:
        topo = sj.build_topology(sj.as_faces(faces, n_vertices))
    except SubdivError as e:
        return str(e)
    bad = np.nonzero(topo.nonmanifold_vertex)[0]
    if bad.size:
        return f"{bad.size} non-manifold vertices (several fans of faces meet there), first {int(bad[0])}"
    return None


def topology_counts(faces, n_vertices: int) -> dict:
    """``components``, ``boundary_loops``, ``euler`` (characteristic) and ``genus`` of a manifold
    polygon mesh ``[F, k]`` (``-1``-padded) or list of vertex lists; unused vertices do not count.
    ``genus = (2 components - boundary_loops - euler) / 2`` (summed over components)."""
    f = padded(faces)
    eid, n_edges, _ = _edges_of(f)
    count = np.bincount(eid, minlength=n_edges)
    used = np.unique(f[f >= 0])
    euler = len(used) - n_edges + len(f)
    a, b = _corner_edges(f)
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_vertices, n_vertices))
    _, label = connected_components(graph, directed=False)
    components = len(np.unique(label[used]))
    border = np.zeros(n_edges, dtype=bool)
    border[eid[count[eid] == 1]] = True
    first = np.full(n_edges, -1)
    first[eid[::-1]] = np.arange(len(eid))[::-1]
    ea, eb = a[first[border]], b[first[border]]
    loops = 0
    if len(ea):
        bgraph = coo_matrix((np.ones(len(ea)), (ea, eb)), shape=(n_vertices, n_vertices))
        _, bl = connected_components(bgraph, directed=False)
        loops = len(np.unique(bl[np.concatenate([ea, eb])]))
    return dict(components=components, boundary_loops=loops, euler=int(euler),
                genus=int((2 * components - loops - euler) // 2))


def padded(faces) -> np.ndarray:
    """Faces as an ``[F, k]`` int64 array, ``-1``-padded where polygons are mixed."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        return faces.astype(np.int64)
    rows = [list(r) for r in faces]
    k = max((len(r) for r in rows), default=3)
    out = np.full((len(rows), k), -1, dtype=np.int64)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


# ------------------------------------------------------------------------------ repair steps


def _corner_edges(f):
    """``(a, b)``: the directed edge ``a -> b`` of every corner of the padded faces, in
    row-major corner order (the half-edge order of :func:`subdiv_jax.build_topology`)."""
    valid = f >= 0
    size = valid.sum(axis=1, keepdims=True)
    j = np.arange(f.shape[1])[None, :]
    nxt = np.take_along_axis(f, np.where(j + 1 < size, j + 1, 0), axis=1)
    return f[valid], nxt[valid]


def _edges_of(f):
    """Undirected edge id of every corner ``[C]``, the number of edges and the face of every
    corner ``[C]`` (corners in row-major order, padding skipped)."""
    a, b = _corner_edges(f)
    key = np.minimum(a, b) * np.int64(f.max() + 1) + np.maximum(a, b)
    _, eid = np.unique(key, return_inverse=True)
    eid = eid.reshape(-1)
    face = np.nonzero(f >= 0)[0]
    return eid, int(eid.max()) + 1 if len(eid) else 0, face


def _areas(v, f):
    """``[F]`` area of every (planar or not) polygon: the norm of its vector area."""
    a, b = _corner_edges(f)
    face = np.nonzero(f >= 0)[0]
    vec = np.zeros((len(f), 3))
    np.add.at(vec, face, np.cross(v[a], v[b]))
    return 0.5 * np.linalg.norm(vec, axis=1)


def _clean(v, f):
    """Merge coincident vertices; drop repeated corners, faces that are degenerate (under three
    corners, a vertex twice, no area) or duplicated, and unused vertices."""
    if len(f) == 0:
        raise CageError("the cage has no faces left")
    v, inverse = np.unique(v, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    f = np.where(f >= 0, inverse[np.maximum(f, 0)], -1)
    valid = f >= 0
    size = valid.sum(axis=1, keepdims=True)
    j = np.arange(f.shape[1])[None, :]
    nxt = np.take_along_axis(f, np.where(j + 1 < size, j + 1, 0), axis=1)
    keep = valid & (f != nxt)  # a corner equal to the next one is the same corner
    order = np.argsort(~keep, axis=1, kind="stable")
    f = np.where(np.take_along_axis(keep, order, axis=1), np.take_along_axis(f, order, axis=1), -1)
    srt = np.sort(f, axis=1)
    twice = np.any((srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] >= 0), axis=1)
    ok = ((f >= 0).sum(axis=1) >= 3) & ~twice
    f, srt = f[ok], srt[ok]
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300) if len(v) else 1.0
    ok = _areas(v, f) > 1e-14 * scale**2
    f, srt = f[ok], srt[ok]
    _, first = np.unique(srt, axis=0, return_index=True)
    f = f[np.sort(first)]
    f = f[:, : max(int((f >= 0).sum(axis=1).max(initial=3)), 3)]
    if len(f) == 0:
        raise CageError("the cage has no faces left")
    used = np.zeros(len(v), dtype=bool)
    used[f[f >= 0]] = True
    remap = np.cumsum(used) - 1
    return v[used], np.where(f >= 0, remap[np.maximum(f, 0)], -1)


def _drop_overshared_edges(v, f):
    """Keep the two largest faces of every edge that has more; drop the rest."""
    if len(f) == 0:
        return f
    eid, n_e, face = _edges_of(f)
    count = np.bincount(eid, minlength=n_e)
    if not np.any(count > 2):
        return f
    area = _areas(v, f)
    order = np.lexsort((-area[face], eid))  # by edge, largest face first
    e_sorted = eid[order]
    start = np.searchsorted(e_sorted, np.arange(n_e))
    rank = np.arange(len(order)) - start[e_sorted]
    drop = np.zeros(len(f), dtype=bool)
    drop[face[order][(rank >= 2) & (count[e_sorted] > 2)]] = True
    return f[~drop]


def _split_nonmanifold_vertices(v, f):
    """Give every fan of faces around a vertex its own copy of the vertex."""
    if len(f) == 0:
        return v, f
    try:
        topo = sj.build_topology(sj.as_faces(f, len(v)))
    except OrientationError:
        f = _fix_winding(v, f)
        try:
            topo = sj.build_topology(sj.as_faces(f, len(v)))
        except SubdivError:
            return v, f
    except SubdivError:
        return v, f
    if not topo.nonmanifold_vertex.any():
        return v, f
    n = len(topo.he_src)
    # Corners around the same vertex are joined across edges: h ~ twin(prev(h)).
    succ = topo.he_twin[topo.he_prev]
    has = succ >= 0
    graph = coo_matrix((np.ones(int(has.sum())), (np.nonzero(has)[0], succ[has])), shape=(n, n))
    _, fan = connected_components(graph, directed=True, connection="weak")
    src = topo.he_src
    # One new vertex per (vertex, fan); the first fan of each vertex keeps the old index.
    pair = src * np.int64(fan.max() + 1) + fan
    uniq, inv = np.unique(pair, return_inverse=True)
    vert_of = uniq // (fan.max() + 1)
    first = np.ones(len(uniq), dtype=bool)
    first[1:] = vert_of[1:] != vert_of[:-1]
    new_index = np.where(first, vert_of, 0)
    extra = np.nonzero(~first)[0]
    new_index[extra] = len(v) + np.arange(len(extra))
    v = np.concatenate([v, v[vert_of[extra]]])
    out = f.copy()
    out[f >= 0] = new_index[inv.reshape(-1)]  # half-edges are the corners in row-major order
    return v, out


def _drop_small_components(v, f):
    if len(f) == 0:
        return v, f
    eid, n_e, face = _edges_of(f)
    # faces sharing an edge are connected: link each corner's face to the edge node
    graph = coo_matrix((np.ones(len(eid)), (face, len(f) + eid)), shape=(len(f) + n_e,) * 2)
    _, comp = connected_components(graph, directed=False)
    comp = comp[: len(f)]
    size = np.bincount(comp)
    f = f[size[comp] >= min(MIN_COMPONENT_FACES, size.max())]
    used = np.zeros(len(v), dtype=bool)
    used[f[f >= 0]] = True
    remap = np.cumsum(used) - 1
    return v[used], np.where(f >= 0, remap[np.maximum(f, 0)], -1)


def _fix_winding(v, f):
    """Consistent orientation (``trimesh.repair.fix_winding`` on the triangle fans; a polygon
    is reversed when its first triangle was)."""
    try:
        sj.build_topology(sj.as_faces(f, len(v)))
        return f
    except OrientationError:
        pass
    except SubdivError:
        return f
    import trimesh  # only here: its import is a third of a second

    tris = np.stack([f[:, [0, j, j + 1]] for j in range(1, f.shape[1] - 1)], axis=1)  # [F, k-2, 3]
    owner = np.repeat(np.arange(len(f)), f.shape[1] - 2)
    tris = tris.reshape(-1, 3)
    real = (tris >= 0).all(axis=1)
    tris, owner = tris[real], owner[real]
    m = trimesh.Trimesh(v, tris, process=False, validate=False)
    trimesh.repair.fix_winding(m)
    flipped = np.zeros(len(f), dtype=bool)
    lead = np.unique(owner, return_index=True)[1]  # the first triangle of every polygon
    flipped[owner[lead]] = np.any(np.asarray(m.faces)[lead] != tris[lead], axis=1)
    out = f.copy()
    size = (f >= 0).sum(axis=1)
    for k in np.unique(size[flipped]):
        rows = flipped & (size == k)
        out[rows, :k] = f[rows, :k][:, ::-1]
    return out
