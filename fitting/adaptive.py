"""Tolerance mode: grow the cage where the error stays above a tolerance, and refit.

:func:`fit_to_tolerance` fits and measures, in rounds. While the Hausdorff distance of the report
is above ``tolerance`` (a fraction of the scan's bounding-box diagonal), it splits the cage faces
under the worst regions and fits again from the split cage. A round adds at most ``growth`` times
the cage's vertices (at least one face), worst faces first, and never takes the cage past
``max_cage_vertices``: the vertices a split adds are counted before it is made, and the selection
shrinks until they fit. Every round's cage is larger than the last, so the first round that meets
the tolerance has the smallest cage this method finds, and that fit is returned. Otherwise the
rounds stop

* ``"stalled"``: ``STALL_ROUNDS`` rounds in a row did not lower the Hausdorff distance by
  ``STALL_GAIN`` (a fraction) below the best before them (sparse clouds: the sampled points
  bound what a finer cage can show);
* ``"max_cage_vertices"``: not even the worst face can be split within the limit;
* ``"max_rounds"``;

and the fit with the lowest Hausdorff distance is returned. The report lists every round.

Where the error is: every scan point's distance to the surface is charged to the cage vertex with
the largest weight in the subdivision rows of its footpoint triangle, and every refined vertex's
distance to the scan to the cage vertex with the largest weight in its row of ``S``; a cage
face's error is the largest of its vertices'. Faces whose error is above the tolerance are split,
worst first (when the charged errors of all faces are under the tolerance although the measured
Hausdorff distance is not, the worst quarter of a round's budget is split anyway).

How faces are split (:func:`split_faces`), by what the scheme takes:

* triangles only (Loop): **red-green refinement**. A selected triangle is split 1-to-4 at its edge
  midpoints ("red"); a neighbour with one split edge is bisected 1-to-2 ("green"); a triangle
  with two or three split edges becomes red too, repeated until that closes. Green triangles of
  one round may be split again later (they are not undone first, so repeated rounds can make
  thin triangles).
* any polygons (Catmull-Clark): a selected n-gon becomes n quads (edge midpoints and its
  centroid); a neighbour gets the midpoint of each split edge as an extra corner (an n-gon with a
  split edge becomes an (n+1)-gon, which Catmull-Clark takes).
* a fixed arity other than triangles: every face is split (uniform refinement keeps the arity).

New vertices start at the midpoints (and centroids) of the fitted cage; the refit moves them.
"""

from __future__ import annotations

import numpy as np

import subdiv_jax as sj
from subdiv_jax.errors import OptionError
from subdiv_jax.schemes import SCHEMES

from .correspond import ClosestPoints
from .fit import FitOptions, FitResult, fit
from .report import cloud_distance
from .targets import Target, from_points, triangulate

#: Default growth of the cage per round (fraction of its vertices).
DEFAULT_GROWTH = 0.5
#: Default limit of the cage size, as a multiple of the first cage's.
DEFAULT_SIZE_FACTOR = 16
#: A round improves when its Hausdorff distance is below ``1 - STALL_GAIN`` times the best before.
STALL_GAIN = 0.05
#: Rounds in a row without improvement that stop the growth (``"stalled"``).
STALL_ROUNDS = 2


def fit_to_tolerance(points, cage_vertices, cage_faces, scheme: str = "loop", levels: int = 3, *,
                     tolerance: float, max_cage_vertices: int | None = None, max_rounds: int = 12,
                     growth: float = DEFAULT_GROWTH, options: FitOptions | None = None, progress=None,
                     on_round=None, **kwargs) -> FitResult:
    """Fit, then grow the cage and refit until ``hausdorff <= tolerance`` (see the module
    docstring).

    Args:
        points, cage_vertices, cage_faces, scheme, levels, options, progress, kwargs: as
            :func:`fitting.fit` takes them (``[M, 3]`` points or a Target, ``[N, 3]`` cage).
        tolerance: the Hausdorff distance to reach, a fraction of the bounding-box diagonal.
        max_cage_vertices: no round's cage has more vertices (default: ``DEFAULT_SIZE_FACTOR``
            times the first cage's).
        max_rounds: fits at most.
        growth: vertices a round adds at most, a fraction of the cage's (at least one face).
        on_round: called with each round's record (a dict) after its fit.

    Returns:
        The first fit that meets the tolerance, or else the one with the lowest Hausdorff
        distance; ``report["adaptive"]`` lists every round (``round``, ``cage_vertices``,
        ``hausdorff``, ``chamfer``, ``fit_seconds``), the ``returned_round``, whether the
        tolerance was met (``tolerance_met``) and why the rounds stopped (``stop``:
        ``"tolerance"``, ``"stalled"``, ``"max_cage_vertices"`` or ``"max_rounds"``).

    Raises:
        OptionError: a tolerance, size limit, round count or growth out of range.
    """
    if not isinstance(tolerance, (int, float, np.floating)) or isinstance(tolerance, bool) or not (0 < tolerance < 1):
        raise OptionError(f"tolerance must be a number between 0 and 1 (a fraction of the bounding-box diagonal), got {tolerance!r}")
    if not isinstance(growth, (int, float)) or not (0 < growth <= 4):
        raise OptionError(f"growth must be a number in (0, 4], got {growth!r}")
    if not isinstance(max_rounds, (int, np.integer)) or max_rounds < 1:
        raise OptionError(f"max_rounds must be a positive integer, got {max_rounds!r}")
    target = points if isinstance(points, Target) else from_points(points, kwargs.pop("normals", None))
    v = np.asarray(cage_vertices, dtype=np.float64)
    f = np.asarray(cage_faces)
    limit = DEFAULT_SIZE_FACTOR * len(v) if max_cage_vertices is None else max_cage_vertices
    if not isinstance(limit, (int, np.integer)) or limit < len(v):
        raise OptionError(f"max_cage_vertices must be an integer of at least the cage size {len(v)}, got {limit!r}")
    if scheme not in SCHEMES:
        raise OptionError(f"unknown scheme {scheme!r}; choose from {sorted(SCHEMES)}")
    rounds = []
    best = best_h = None
    stale = 0
    reason = "max_rounds"
    for r in range(max_rounds):
        result = fit(target, v, f, scheme, levels, options=options, progress=progress, **kwargs)
        h = result.report["metrics"]["hausdorff"]
        n = len(result.vertices)
        rounds.append({"round": r, "cage_vertices": int(n), "hausdorff": h,
                       "chamfer": result.report["metrics"]["chamfer"], "fit_seconds": result.report["fit_seconds"]})
        if on_round is not None:
            on_round(rounds[-1])
        stale = 0 if best is None or h < (1 - STALL_GAIN) * best_h else stale + 1
        if best is None or h < best_h:
            best, best_h = r, h
            returned = result
        if h <= tolerance:  # the first round under the tolerance, and the best one
            reason = "tolerance"
            break
        if stale >= STALL_ROUNDS:
            reason = "stalled"
            break
        if r == max_rounds - 1:
            break
        err = vertex_errors(target, result, scheme, levels)
        split = split_worst(result.vertices, result.faces, err, tolerance, max(1, int(growth * n)), limit - n, scheme)
        if split is None:
            reason = "max_cage_vertices"
            break
        v, f = split
    returned.report["adaptive"] = {
        "tolerance": float(tolerance), "stop": reason, "returned_round": best,
        "tolerance_met": bool(best_h <= tolerance), "rounds": rounds, "max_cage_vertices": int(limit),
    }
    return returned


def vertex_errors(target: Target, result: FitResult, scheme: str, levels: int) -> np.ndarray:
    """Error charged to every cage vertex (fractions of the diagonal; see the module docstring)."""
    faces = result.faces
    n = len(result.vertices)
    plan = sj.host_plan(faces, scheme, levels, n_vertices=n, boundary=result.report["options"]["boundary"])
    s = plan.matrix().tocsr()
    owner = _row_argmax(s)  # refined vertex -> cage vertex with the largest weight
    diag = target.diagonal
    surf_v = result.surface_vertices
    tri = triangulate(result.surface_faces)
    err = np.zeros(n)
    fp = ClosestPoints(surf_v, tri).query(target.points)
    corner = tri[fp.face][np.arange(len(tri[fp.face])), np.argmax(fp.bary, axis=1)]
    np.maximum.at(err, owner[corner], fp.distance / diag)
    if target.mesh is not None:
        d = ClosestPoints(*target.mesh).query(surf_v).distance
    else:
        d = cloud_distance(target, surf_v)
    np.maximum.at(err, owner, d / diag)
    return err


def split_worst(vertices, faces, vertex_error, tolerance, budget: int, room: int, scheme: str):
    """Split the faces whose error is above ``tolerance``, worst first: as many as add at most
    ``budget`` vertices (at least the worst face), and never more than ``room``.

    Args:
        vertices, faces: ``[N, 3]`` the cage and its ``[F, k]`` faces (``-1`` pads polygons).
        vertex_error: ``[N]`` the error charged to every cage vertex (:func:`vertex_errors`).

    Returns:
        The split ``(vertices, faces)``, or ``None`` when not even the worst face can be split
        within ``room`` vertices.
    """
    faces = np.asarray(faces)
    mask = faces >= 0
    err = np.where(mask, vertex_error[np.where(mask, faces, 0)], -np.inf).max(axis=1)
    order = np.argsort(-err, kind="stable")
    bad = order[err[order] > tolerance]
    if bad.size == 0:  # the charged errors are estimates: then split the worst faces anyway
        bad, budget = order, max(1, budget // 4)
    n = len(vertices)

    def split(k):  # the worst k faces; the vertices it adds grow with k (closure is monotone)
        selected = np.zeros(len(faces), dtype=bool)
        selected[bad[:k]] = True
        return split_faces(vertices, faces, selected, scheme)

    chosen = split(1)
    if len(chosen[0]) - n > room:
        return None
    cap = min(budget, room)
    lo, hi = 1, len(bad)  # the largest k whose split adds at most cap vertices (or k = 1)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        trial = split(mid)
        if len(trial[0]) - n <= cap:
            lo, chosen = mid, trial
        else:
            hi = mid - 1
    return chosen


def split_faces(vertices, faces, selected, scheme: str):
    """Split the ``selected`` faces of a cage for ``scheme`` (see the module docstring)."""
    arity = SCHEMES[scheme].ARITY
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if not np.any(selected):
        return v, f
    if arity is not None and tuple(arity) == (3,):
        return _red_green(v, f.astype(np.int64), np.asarray(selected, bool))
    if arity is not None:
        selected = np.ones(len(f), dtype=bool)  # uniform split keeps a fixed arity
    return _polygon_split(v, f, np.asarray(selected, bool))


def _red_green(v, f, selected):
    topo = sj.build_topology(sj.as_faces(f, len(v)))
    he_edge = topo.he_edge.reshape(-1, 3)  # edge of (a,b), (b,c), (c,a)
    marked = np.zeros(topo.n_edges, dtype=bool)
    marked[he_edge[selected].reshape(-1)] = True
    while True:  # closure: two split edges make a triangle red
        count = marked[he_edge].sum(axis=1)
        red = count >= 2
        grow = red & (count < 3)
        if not grow.any():
            break
        marked[he_edge[grow].reshape(-1)] = True
    mid = np.full(topo.n_edges, -1, dtype=np.int64)
    mid[marked] = len(v) + np.arange(int(marked.sum()))
    e = topo.edges[marked]
    new_v = np.concatenate([v, 0.5 * (v[e[:, 0]] + v[e[:, 1]])])
    count = marked[he_edge].sum(axis=1)
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    m0, m1, m2 = mid[he_edge[:, 0]], mid[he_edge[:, 1]], mid[he_edge[:, 2]]
    keep = f[count == 0]
    r = count == 3
    red_children = np.concatenate([
        np.stack([a[r], m0[r], m2[r]], 1), np.stack([m0[r], b[r], m1[r]], 1),
        np.stack([m2[r], m1[r], c[r]], 1), np.stack([m0[r], m1[r], m2[r]], 1),
    ])
    g = np.nonzero(count == 1)[0]
    k = np.argmax(marked[he_edge[g]], axis=1)  # which edge is split: rotate it to (a, b)
    rot = (k[:, None] + np.arange(3)) % 3
    fa, fb, fc = (f[g][np.arange(len(g))[:, None], rot]).T
    m = mid[he_edge[g, k]]
    green_children = np.concatenate([np.stack([fa, m, fc], 1), np.stack([m, fb, fc], 1)])
    return new_v, np.concatenate([keep, red_children, green_children]).astype(np.int64)


def _polygon_split(v, f, selected):
    faces = sj.as_faces(f, len(v))
    topo = sj.build_topology(faces)
    sizes = faces.sizes
    he_face = topo.he_face
    marked = np.zeros(topo.n_edges, dtype=bool)
    marked[topo.he_edge[selected[he_face]]] = True
    mid = np.full(topo.n_edges, -1, dtype=np.int64)
    mid[marked] = len(v) + np.arange(int(marked.sum()))
    e = topo.edges[marked]
    sel = np.nonzero(selected)[0]
    centre_index = np.full(faces.n_faces, -1, dtype=np.int64)
    centre_index[sel] = len(v) + int(marked.sum()) + np.arange(len(sel))
    corners = faces.corners
    centroid = np.zeros((faces.n_faces, 3))
    np.add.at(centroid, he_face, v[corners])
    centroid /= sizes[:, None]
    new_v = np.concatenate([v, 0.5 * (v[e[:, 0]] + v[e[:, 1]]), centroid[sel]])
    # selected faces: a quad (v_h, m_h, centre, m_prev(h)) per corner h
    h = np.nonzero(selected[he_face])[0]
    quads = np.stack([corners[h], mid[topo.he_edge[h]], centre_index[he_face[h]], mid[topo.he_edge[topo.he_prev[h]]]], 1)
    # the others: insert the midpoint of every split edge after its first corner
    h = np.nonzero(~selected[he_face])[0]
    extra = marked[topo.he_edge[h]]
    out_len = 1 + extra.astype(np.int64)
    flat = np.empty(int(out_len.sum()), dtype=np.int64)
    pos = np.cumsum(out_len) - out_len
    flat[pos] = corners[h]
    flat[pos[extra] + 1] = mid[topo.he_edge[h[extra]]]
    new_sizes = np.bincount(he_face[h], weights=out_len, minlength=faces.n_faces).astype(np.int64)[~selected]
    width = int(max(4, new_sizes.max() if len(new_sizes) else 4))
    out = np.full((len(quads) + len(new_sizes), width), -1, dtype=np.int64)
    out[: len(quads), :4] = quads
    if len(new_sizes):
        rows = np.repeat(np.arange(len(new_sizes)), new_sizes) + len(quads)
        cols = np.arange(len(flat)) - np.repeat(np.cumsum(new_sizes) - new_sizes, new_sizes)
        out[rows, cols] = flat
    return new_v, out


def _row_argmax(s) -> np.ndarray:
    """Column of the largest entry of every row of a CSR matrix (vectorised)."""
    s = s.tocsr()
    rows = np.repeat(np.arange(s.shape[0]), np.diff(s.indptr))
    order = np.lexsort((-s.data, rows))
    first = np.searchsorted(rows[order], np.arange(s.shape[0]))
    return s.indices[order][first]
