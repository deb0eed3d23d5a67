"""Quad-dominant initial cages for the polygon schemes (Catmull-Clark and others).

:func:`quad_cage` retopologises the scan with Instant Meshes (Jakob, Tarini, Panozzo and
Sorkine-Hornung, "Instant Field-Aligned Meshes", SIGGRAPH Asia 2015; the ``pyinstantmeshes``
bindings): a 4-RoSy orientation field and a 4-PoSy position field on the scan, extracted as a
quad-dominant mesh of about ``n`` vertices (most faces quads, a few triangles and pentagons at the
field's singularities). Its output is repaired like the Loop cages (:func:`fitting.cage.repair`);
when the count misses ``n`` by more than :data:`SIZE_TOLERANCE`, a second run corrects the target.

Instant Meshes fills holes of the scan that are small next to its edge length, and can cut a thin
handle. A cage whose components, boundary loops or genus differ from the scan's (or that cannot be
repaired) is not used: the cage is then :func:`fitting.cage.decimate`'s topology-preserving
triangle cage with its triangles paired into quads (:func:`pair_triangles`: best-shaped pairs
first, then augmenting paths until nearly every triangle has a partner), which has the scan's topology and about ``n`` vertices by
construction. (pymeshlab's ``meshing_tri_to_quad_by_smart_triangle_pairing`` was tried for this:
reading its polygons back with ``polygonal_face_list`` ran out of memory on the genus-12 test plate.)

When both cages exist, a short trial fit of each (:func:`trial_energy`: Catmull-Clark, two levels,
two outer iterations) decides: Instant Meshes' field-aligned cage is kept unless the paired cage's
energy is lower by more than :data:`PREFER_RETOPOLOGY`. Measured at about 1000 vertices
(``benchmarks/README.md``, "Catmull-Clark on quad cages"): the trial's ranking is the full fit's
on the shared scans, where Instant Meshes' cages fitted 1.5x (demosthenes) and 1.6x (spot) worse.
Other quad cages measured against these (``benchmarks/bench_quad_cages.py``: Instant Meshes'
options, Catmull-Clark splits of coarser cages, edge rotations, diagonal collapses) lost.
"""

from __future__ import annotations

import collections
import contextlib
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from .cage import decimate, manifold_problem, merge_coincident, repair, topology_counts
from .errors import CageError
from .targets import triangulate

#: A retopology whose vertex count misses the request by more than this fraction is redone once.
SIZE_TOLERANCE = 0.10
#: The paired cage replaces Instant Meshes' when its trial energy is lower by more than this factor.
PREFER_RETOPOLOGY = 1.1
#: Scan samples of a trial fit.
TRIAL_SAMPLES = 5000


def quad_cage(vertices, faces, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """A manifold quad-dominant cage ``(vertices [V, 3], faces [F, k] -1-padded)`` of about
    ``n_vertices`` with the topology of the mesh ``(vertices, faces)`` (see the module docstring).

    Raises:
        CageError: no cage could be made either way.
    """
    v, f = merge_coincident(vertices, triangulate(faces))
    want = _topology(f, len(v))
    retopology = None
    try:
        qv, qf = retopologise(v, f, n_vertices)
        if _topology(qf, len(qv)) == want:
            retopology = qv, qf
    except CageError:
        pass
    if retopology is None:
        return paired_cage(v, f, n_vertices)
    try:
        paired = paired_cage(v, f, n_vertices)
    except CageError:
        return retopology
    if trial_energy(v, f, *paired) * PREFER_RETOPOLOGY < trial_energy(v, f, *retopology):
        return paired
    return retopology


def trial_energy(vertices, faces, cage_vertices, cage_faces) -> float:
    """The fit energy of a Catmull-Clark cage after two outer iterations at two levels, against
    :data:`TRIAL_SAMPLES` samples of the mesh ``(vertices, faces)`` (infinite where the fit fails)."""
    from subdiv_jax.errors import SubdivError

    from .fit import fit
    from .targets import from_mesh

    target = from_mesh(vertices, faces, samples=TRIAL_SAMPLES, seed=0)
    try:
        result = fit(target, cage_vertices, cage_faces, "catmull_clark", 2, max_iterations=2, tol=0.0,
                     measure_result=False)
    except SubdivError:  # a cage the fit refuses (say, a singular solve) loses the trial
        return float("inf")
    return float(result.report["energy_history"][-1])


def retopologise(vertices, faces, n_vertices: int, **options) -> tuple[np.ndarray, np.ndarray]:
    """Instant Meshes' quad-dominant remesh of a triangle mesh to about ``n_vertices``, repaired;
    ``options`` go to ``pyinstantmeshes.remesh_file`` (default: ``deterministic=True``).

    Raises:
        CageError: the package is missing, or its output cannot be repaired into a manifold.
    """
    try:
        import pyinstantmeshes
    except ImportError as e:  # pragma: no cover - dependency missing
        raise CageError(f"quad retopology needs pyinstantmeshes: {e}") from None
    from subdiv_jax.io import save_mesh

    target = n_vertices
    with tempfile.TemporaryDirectory(prefix="subdiv-quads-") as tmp:
        scan, out = Path(tmp) / "scan.obj", Path(tmp) / "quads.obj"
        save_mesh(scan, np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
        for _ in range(2):
            try:
                with _stdout_silenced():  # the library logs every step on file descriptor 1
                    pyinstantmeshes.remesh_file(str(scan), str(out), target_vertex_count=int(target),
                                                **{"deterministic": True, **options})
            except RuntimeError as e:  # its own failures, e.g. on meshes it cannot parametrise
                raise CageError(f"the quad retopology failed: {e}") from None
            qv, qf = _read_polygons(out)
            miss = len(qv) / n_vertices - 1
            if abs(miss) <= SIZE_TOLERANCE:
                break
            target = max(4, round(target / (1 + miss)))
    return repair(qv, qf)


def paired_cage(vertices, faces, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The topology-preserving triangle cage of ``n_vertices`` (:func:`fitting.cage.decimate`)
    with its triangles paired into quads (:func:`pair_triangles`), repaired."""
    tv, tf = decimate(vertices, faces, n_vertices)
    return repair(tv, pair_triangles(tv, tf))


def pair_triangles(vertices, triangles, *, max_dihedral: float = 90.0, max_score: float = np.inf) -> np.ndarray:
    """Merge neighbouring triangles ``[F, 3]`` into quads, best pairs first: ``[F', 4]`` with
    ``-1`` padding for the triangles left alone. A pair is scored by how far its quad's corner
    angles are from 90 degrees plus the angle between the two triangles' normals; pairs whose
    quad would be non-convex (a corner of 170 degrees or more) or folded (normals more than
    ``max_dihedral`` degrees apart), or scored over ``max_score``, are not merged. Pairs are
    taken in score order, then augmenting paths pair nearly every triangle left (:func:`_match`:
    on the shared scans' cages of 1,000 and 5,000 vertices, 0-3 triangles stay where the score
    order alone left 5 %). It keeps the vertices, the orientation and the topology of the mesh."""
    import subdiv_jax as sj

    v = np.asarray(vertices, np.float64)
    f = np.asarray(triangles, np.int64)
    topo = sj.build_topology(sj.as_faces(f, len(v)))
    h = np.nonzero(topo.he_twin > np.arange(len(topo.he_twin)))[0]  # one half-edge per inner edge
    t = topo.he_twin[h]
    a, b = topo.he_src[h], topo.he_dst[h]
    c = topo.he_dst[topo.he_next[h]]  # third corner of the face of h (a -> b -> c)
    d = topo.he_dst[topo.he_next[t]]  # third corner of the twin's face (b -> a -> d)
    quad = np.stack([a, d, b, c], axis=1)
    p = v[quad]
    e_in = p - np.roll(p, 1, axis=1)
    e_out = np.roll(p, -1, axis=1) - p
    cos = -np.einsum("qij,qij->qi", e_in, e_out) / np.maximum(
        np.linalg.norm(e_in, axis=2) * np.linalg.norm(e_out, axis=2), 1e-300)
    corner = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    n1 = np.cross(v[b] - v[a], v[c] - v[a])
    n2 = np.cross(v[a] - v[b], v[d] - v[b])
    cos_n = np.einsum("ij,ij->i", n1, n2) / np.maximum(np.linalg.norm(n1, axis=1) * np.linalg.norm(n2, axis=1), 1e-300)
    dihedral = np.degrees(np.arccos(np.clip(cos_n, -1, 1)))
    score = np.abs(corner - 90).max(axis=1) + dihedral
    ok = (corner.max(axis=1) < 170) & (dihedral <= max_dihedral) & (score <= max_score)
    pair = _match(topo.he_face[h], topo.he_face[t], np.nonzero(ok)[0][np.argsort(score[ok], kind="stable")], len(f))
    chosen = np.unique(pair[pair >= 0])
    alone = pair < 0
    rest = np.c_[f[alone], np.full(int(alone.sum()), -1)]
    return np.concatenate([quad[chosen], rest]) if len(chosen) else rest


def _match(face_a, face_b, order, n_faces: int, *, max_search: int = 4096) -> np.ndarray:
    """A matching of faces along the allowed pairs ``order`` (indices into ``face_a``/``face_b``,
    best first): greedy, then grown by augmenting paths (a free face, a pair, a matched pair, a
    pair, ... a free face: every pair along the path swaps between matched and not, one more
    pair). Each free face's paths are searched breadth first (shortest first) over at most
    ``max_search`` faces, without Edmonds' blossoms, so a few free faces may stay where a maximum
    matching would have none. Returns ``[F]`` the pair of every face, ``-1`` for faces left alone."""
    pair = np.full(n_faces, -1, dtype=np.int64)
    for i in order:
        if pair[face_a[i]] < 0 and pair[face_b[i]] < 0:
            pair[face_a[i]] = pair[face_b[i]] = i
    options = [[] for _ in range(n_faces)]
    for i in order:
        options[face_a[i]].append(i)
        options[face_b[i]].append(i)
    other = lambda i, face: face_b[i] if face_a[i] == face else face_a[i]  # noqa: E731
    grown = True
    while grown:
        grown = False
        for root in np.nonzero(pair < 0)[0]:
            if pair[root] < 0 and _augment(int(root), pair, options, other, max_search):
                grown = True
    return pair


def _augment(root: int, pair, options, other, max_search: int) -> bool:
    """Search an augmenting path from the free face ``root`` and flip it (``pair`` in place)."""
    reached = {root: (-1, -1)}  # face at an even step -> (pair that led to its partner, face before)
    partners = set()
    queue = collections.deque([root])
    while queue and len(reached) < max_search:
        x = queue.popleft()
        for i in options[x]:
            y = other(i, x)
            if y in partners or y in reached:
                continue
            if pair[y] < 0:  # free: flip the path root ... x = y
                while True:
                    pair[x] = pair[y] = i
                    i, before = reached[x]
                    if i < 0:
                        return True
                    x, y = before, other(i, before)
            partners.add(y)
            z = other(pair[y], y)
            if z not in reached:
                reached[z] = (i, x)
                queue.append(z)
    return False


def _topology(faces, n_vertices: int) -> tuple[int, int, int] | None:
    if manifold_problem(faces, n_vertices) is not None:
        return None
    t = topology_counts(faces, n_vertices)
    return t["components"], t["boundary_loops"], t["genus"]


def _read_polygons(path: Path) -> tuple[np.ndarray, list[list[int]]]:
    """Vertices and polygons of an OBJ file (``v`` and ``f`` lines; ``i/t/n`` corners)."""
    v, f = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                v.append(line.split()[1:4])
            elif line.startswith("f "):
                f.append([int(c.split("/")[0]) - 1 for c in line.split()[1:]])
    if not v or not f:
        raise CageError("the quad retopology produced no faces")
    return np.asarray(v, dtype=np.float64), f


@contextlib.contextmanager
def _stdout_silenced():
    """Send file descriptor 1 to the null device (C++ code writes there, past ``sys.stdout``)."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)
