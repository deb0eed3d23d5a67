"""Candidate quad cages for Catmull-Clark that ``bench_quad_cages.py`` measures against
:func:`fitting.quadcage.quad_cage`'s (issue 6). None of them beat it on all the shared scans, so
they live here, not in the package (``benchmarks/README.md``, "Catmull-Clark on quad cages").

* :func:`split_cage`: one Catmull-Clark split of a coarser cage (paired quads or triangles).
* :func:`rotate_edges`: quad edge rotations that make valences regular, on the paired cage.
* :func:`coarsen_quads`: quad diagonal collapses from a finer paired cage.
* :func:`coarsened_retopology`: the same from a finer Instant Meshes cage.
* :func:`shaped_pairs`: the paired cage from one pymeshlab decimation with other options.
"""

from __future__ import annotations

import collections
import heapq

import numpy as np

from fitting.cage import decimate, repair, topology_counts
from fitting.quadcage import pair_triangles, paired_cage


def split_cage(vertices, faces, n_vertices: int, *, pair: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A cage of about ``n_vertices`` made by one Catmull-Clark split of a coarser cage of the
    mesh ``(vertices, faces)``: every ``k``-gon into ``k`` quads (a face point, edge points and the
    old corners), the new mesh's points placed by Catmull-Clark's rules and projected onto the mesh.
    With ``pair`` the coarse cage is :func:`paired_cage`'s (mostly quads: ``V + E + F`` is about
    ``4 V``), else :func:`fitting.cage.decimate`'s triangles (about ``6 V``). Every new point is of
    valence 4 except the face points of triangles (3); the coarse cage's valences stay."""
    import subdiv_jax as sj
    from fitting.correspond import closest_points

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if pair:
        cv, cf = paired_cage(v, f, max(4, round(n_vertices / 4)))
    else:
        cv, cf = decimate(v, f, max(4, round(n_vertices / 6)))
    plan = sj.host_plan(sj.as_faces(cf, len(cv)), "catmull_clark", 1)
    refined = np.asarray(plan.matrix() @ cv)
    return repair(closest_points(v, f, refined).points, np.asarray(plan.faces, np.int64))


def rotate_edges(vertices, faces, *, passes: int = 10, max_corner: float = 170.0) -> np.ndarray:
    """Quad edge rotations that make vertex valences regular: ``faces [F, 4]`` (``-1``-padded, kept
    vertices, orientation and topology) with the edges between two quads turned, one step either
    way inside their hexagon, wherever that lowers the sum of ``(valence - regular)^2`` over the
    six vertices (regular: 4 inside, 3 on the boundary), the new edge is not already there, both
    end vertices keep 3 edges (2 on the boundary) and both new quads are convex (corners below
    ``max_corner`` degrees) and face the old quads' way. Greedy passes until nothing turns."""
    v = np.asarray(vertices, np.float64)
    faces = [[int(i) for i in q if i >= 0] for q in np.asarray(faces)]
    edge_faces = collections.defaultdict(list)
    for fi, q in enumerate(faces):
        for a, b in zip(q, q[1:] + q[:1]):
            edge_faces[frozenset((a, b))].append(fi)
    valence = collections.Counter()
    boundary = set()
    for e, fs in edge_faces.items():
        valence.update(e)
        if len(fs) == 1:
            boundary.update(e)
    regular = lambda x: 3 if x in boundary else 4  # noqa: E731
    cost = lambda xs, d: sum((valence[x] + d.get(x, 0) - regular(x)) ** 2 for x in xs)  # noqa: E731
    for _ in range(passes):
        turned = 0
        for e in list(edge_faces):
            fs = edge_faces.get(e)
            if fs is None or len(fs) != 2 or len(faces[fs[0]]) != 4 or len(faces[fs[1]]) != 4:
                continue
            hexagon = _hexagon(faces[fs[0]], faces[fs[1]], e)
            if hexagon is None:
                continue
            b, _, _, a, _, _ = hexagon
            if valence[a] - 1 < regular(a) - 1 or valence[b] - 1 < regular(b) - 1:
                continue
            best, before = None, cost(hexagon, {})
            for s in (1, 2):
                h = hexagon[s:] + hexagon[:s]  # new edge h[0]-h[3]
                new = frozenset((h[0], h[3]))
                if new in edge_faces:
                    continue
                c = cost(hexagon, {a: -1, b: -1, h[0]: 1, h[3]: 1})
                if c < before and (best is None or c < best[0]) and _convex_turn(v, faces[fs[0]], faces[fs[1]], h, max_corner):
                    best = c, h, new
            if best is None:
                continue
            _, h, new = best
            fs = list(fs)  # edge_faces[e] empties below
            for fi, q in zip(fs, (h[0:4], h[3:] + h[:1])):
                for x, y in zip(faces[fi], faces[fi][1:] + faces[fi][:1]):
                    edge_faces[frozenset((x, y))].remove(fi)
                faces[fi] = list(q)
            del edge_faces[e]
            for fi in fs:
                for x, y in zip(faces[fi], faces[fi][1:] + faces[fi][:1]):
                    edge_faces[frozenset((x, y))].append(fi)
            valence.update({a: -1, b: -1, h[0]: 1, h[3]: 1})
            turned += 1
        if not turned:
            break
    return np.array([q + [-1] * (4 - len(q)) for q in faces], dtype=np.int64)


def _hexagon(q1, q2, edge) -> list[int] | None:
    """The boundary ``[b, c, d, a, e, f]`` of two quads ``q1 = (a, b, c, d)``, ``q2 = (b, a, e, f)``
    sharing the edge ``{a, b}`` (``None`` unless they share exactly it, oppositely oriented)."""
    if len(set(q1) | set(q2)) != 6:
        return None
    i = next(k for k in range(4) if frozenset((q1[k], q1[(k + 1) % 4])) == edge)
    a, b, c, d = (q1[(i + k) % 4] for k in range(4))
    j = q2.index(b)
    if q2[(j + 1) % 4] != a:
        return None
    e, f = q2[(j + 2) % 4], q2[(j + 3) % 4]
    return [b, c, d, a, e, f]


def _convex_turn(v, q1, q2, h, max_corner: float) -> bool:
    """Whether the quads ``h[0:4]`` and ``h[3:6] + h[0]`` are convex and face like ``q1`` and ``q2``."""
    normal = lambda q: np.cross(v[q[2]] - v[q[0]], v[q[3]] - v[q[1]])  # noqa: E731
    old = normal(q1) + normal(q2)
    for q in (h[0:4], h[3:] + h[:1]):
        p = v[q]
        e_in = p - np.roll(p, 1, axis=0)
        e_out = np.roll(p, -1, axis=0) - p
        cos = -np.einsum("ij,ij->i", e_in, e_out) / np.maximum(
            np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1), 1e-300)
        if np.degrees(np.arccos(np.clip(cos, -1, 1))).max() >= max_corner or normal(q) @ old <= 0:
            return False
        corner_normals = np.cross(e_in, e_out)
        if np.any(corner_normals @ normal(q) <= 0):  # a reflex corner
            return False
    return True


def plane_quadrics(v, tri) -> np.ndarray:
    """[V, 4, 4] area-weighted plane quadrics of the triangles around each vertex."""
    n = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    area = np.linalg.norm(n, axis=1)
    unit = n / np.maximum(area, 1e-300)[:, None]
    p = np.c_[unit, -np.einsum("ij,ij->i", unit, v[tri[:, 0]])]
    k = 0.5 * area[:, None, None] * p[:, :, None] * p[:, None, :]
    q = np.zeros((len(v), 4, 4))
    for c in range(3):
        np.add.at(q, tri[:, c], k)
    return q


def _newell(p):
    """A polygon's area vector ``[3]`` (Newell's method) from its corners ``[k, 3]``."""
    return np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)


def coarsen_quads(v, faces, tri, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """A quad cage ``faces [F, 4]`` (``-1``-padded) on ``v [V, 3]`` coarsened to ``n_vertices`` by
    quad diagonal collapses, least quadric error first (Garland-Heckbert plane quadrics of the
    triangles ``tri`` the quads were paired from; the merged point is the better of the two ends
    and their midpoint, a boundary end where there is one). A quad ``(a, b, c, d)`` collapses
    ``a`` and ``c`` only when they share no other face and no neighbour but ``b`` and ``d``, the
    faces around them share no other vertex, ``b`` and ``d`` keep 3 edges (2 on the boundary), not
    both ends are on the boundary and no face around them turns by more than about 72 degrees:
    the topology stays (``V - 1``, ``E - 2``, ``F - 1``). Returns the compacted cage."""
    v = np.array(v, np.float64)
    quadric = plane_quadrics(v, np.asarray(tri))
    faces = [[int(i) for i in q if i >= 0] for q in np.asarray(faces)]
    alive = [True] * len(faces)
    vf = collections.defaultdict(set)
    for fi, q in enumerate(faces):
        for x in q:
            vf[x].add(fi)
    edge_count = collections.Counter()
    for q in faces:
        for a, b in zip(q, q[1:] + q[:1]):
            edge_count[frozenset((a, b))] += 1
    boundary = set()
    for e, c in edge_count.items():
        if c == 1:
            boundary.update(e)
    def nbrs(x):  # edge neighbours
        out = set()
        for fi in vf[x]:
            q = faces[fi]
            i = q.index(x)
            out.update((q[i - 1], q[(i + 1) % len(q)]))
        return out
    version = collections.Counter()
    def cost(a, c):  # (error, merged point), None where both ends are on the boundary
        if a in boundary and c in boundary:
            return None
        opts = [v[a]] if a in boundary else [v[c]] if c in boundary else [v[a], v[c], 0.5 * (v[a] + v[c])]
        qs = quadric[a] + quadric[c]
        errs = [np.r_[p, 1] @ qs @ np.r_[p, 1] for p in opts]
        k = int(np.argmin(errs))
        return errs[k], opts[k]
    heap = []
    def push(fi):
        q = faces[fi]
        if len(q) != 4:
            return
        for a, c in ((q[0], q[2]), (q[1], q[3])):
            r = cost(a, c)
            if r is not None:
                heapq.heappush(heap, (r[0], fi, a, c, version[a], version[c]))
    for fi in range(len(faces)):
        push(fi)
    n_alive = len({x for q in faces for x in q})
    while n_alive > n_vertices and heap:
        _, fi, a, c, va, vc = heapq.heappop(heap)
        if not alive[fi] or version[a] != va or version[c] != vc:
            continue
        q = faces[fi]
        i = q.index(a)
        b, d = q[(i + 1) % 4], q[(i + 3) % 4]
        if vf[a] & vf[c] != {fi}:
            continue
        if nbrs(a) & nbrs(c) != {b, d}:
            continue
        va_face = {x for g in vf[a] for x in faces[g]}
        vc_face = {x for g in vf[c] for x in faces[g]}
        if va_face & vc_face != set(q):
            continue
        ok = True
        for y in (b, d):
            if len(nbrs(y)) - 1 < (2 if y in boundary else 3):
                ok = False
        if not ok:
            continue
        _, pos = cost(a, c)
        for g in (vf[a] | vf[c]) - {fi}:
            old = v[faces[g]]
            new = old.copy()
            for k, x in enumerate(faces[g]):
                if x in (a, c):
                    new[k] = pos
            n0, n1 = _newell(old), _newell(new)
            if n0 @ n1 <= 0.3 * np.linalg.norm(n0) * np.linalg.norm(n1):
                ok = False
                break
        if not ok:
            continue
        # collapse c into a
        alive[fi] = False
        for x in q:
            vf[x].discard(fi)
        for g in list(vf[c]):
            faces[g] = [a if x == c else x for x in faces[g]]
            vf[a].add(g)
        del vf[c]
        v[a] = pos
        quadric[a] = quadric[a] + quadric[c]
        if c in boundary:
            boundary.add(a)
        version[a] += 1
        version[c] += 1
        n_alive -= 1
        for g in vf[a]:
            push(g)
    used = sorted({x for fi, q in enumerate(faces) if alive[fi] for x in q})
    remap = {x: k for k, x in enumerate(used)}
    kept = [[remap[x] for x in q] for fi, q in enumerate(faces) if alive[fi]]
    width = max(map(len, kept))
    out = np.array([q + [-1] * (width - len(q)) for q in kept], dtype=np.int64)
    return v[used], out


def shaped_pairs(v, f, n_vertices: int, *, pair: bool = True, **options) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fitting.cage.decimate`'s collapse in one round, pymeshlab ``options`` added (say
    ``qualitythr``), its triangles paired into quads (with ``pair``) and repaired. The collapse
    runs in a process of its own: pymeshlab keeps a filter's last parameters for the next call in
    the process, so ``options`` would leak into every later :func:`fitting.cage.decimate`."""
    import concurrent.futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as pool:
        tv, tf = pool.submit(_collapse, np.asarray(v, np.float64), np.asarray(f, np.int32), n_vertices, options).result()
    tv, tf = repair(tv, tf)
    return repair(tv, pair_triangles(tv, tf)) if pair else (tv, tf)


def _collapse(v, f, n_vertices: int, options: dict) -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab

    meshes = pymeshlab.MeshSet()
    meshes.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f))
    meshes.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(2 * (n_vertices - topology_counts(f, len(v))["euler"])), preservetopology=True,
        preserveboundary=False, optimalplacement=True, planarquadric=True, autoclean=True, **options)
    return meshes.current_mesh().vertex_matrix(), meshes.current_mesh().face_matrix()


def partly_paired(v, f, n_vertices: int, max_score: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fitting.cage.decimate`'s cage with only the pairs scored at most ``max_score`` merged."""
    tv, tf = decimate(v, f, n_vertices)
    return repair(tv, pair_triangles(tv, tf, max_score=max_score))


def coarsened(v, f, n_vertices: int, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """The paired cage of ``ratio * n_vertices`` coarsened to ``n_vertices`` (:func:`coarsen_quads`)."""
    tv, tf = decimate(v, f, round(ratio * n_vertices))
    return repair(*coarsen_quads(tv, pair_triangles(tv, tf), tf, n_vertices))


def coarsened_retopology(v, f, n_vertices: int, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Instant Meshes' cage of ``ratio * n_vertices`` coarsened to ``n_vertices`` (:func:`coarsen_quads`)."""
    from fitting.quadcage import retopologise
    from fitting.targets import triangulate

    qv, qf = retopologise(v, f, round(ratio * n_vertices), align_to_boundaries=True)
    return repair(*coarsen_quads(qv, qf, triangulate(qf), n_vertices))


def rotated(v, f, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fitting.quadcage.paired_cage` with :func:`rotate_edges` applied."""
    cv, cf = paired_cage(v, f, n_vertices)
    return cv, rotate_edges(cv, cf)
