import heapq
import collections
import numpy as np


def plane_quadrics(v, tri):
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
    return np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)


def coarsen_quads(v, faces, tri, n_vertices):
    """Quad diagonal collapses, least quadric error first, until n_vertices remain."""
    v = np.array(v, np.float64)
    Q = plane_quadrics(v, np.asarray(tri))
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
    def nbrs(x):
        out = set()
        for fi in vf[x]:
            q = faces[fi]; i = q.index(x)
            out.add(q[i - 1]); out.add(q[(i + 1) % len(q)])
        return out
    version = collections.Counter()
    def cost(a, c):
        if a in boundary and c in boundary:
            return None
        opts = [v[a]] if a in boundary else [v[c]] if c in boundary else [v[a], v[c], 0.5 * (v[a] + v[c])]
        Qs = Q[a] + Q[c]
        errs = [np.r_[p, 1] @ Qs @ np.r_[p, 1] for p in opts]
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
        Q[a] = Q[a] + Q[c]
        if c in boundary:
            boundary.add(a)
        version[a] += 1
        version[c] += 1
        n_alive -= 1
        for g in vf[a]:
            push(g)
    used = sorted({x for fi, q in enumerate(faces) if alive[fi] for x in q})
    remap = {x: k for k, x in enumerate(used)}
    out = np.array([[remap[x] for x in q] + [-1] * (4 - len(q)) for fi, q in enumerate(faces) if alive[fi]])
    return v[used], out
