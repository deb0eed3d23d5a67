"""Closest points on a triangle mesh: the three searches of ``fitting.correspond.ClosestPoints``
(libigl's AABB tree, fcpw's float32 BVH, k-d tree candidates) against libigl called directly.

The two queries of every fitting iteration, on a refined Loop x3 surface of a scan's decimated
cage: the scan's points onto the refined surface (a new mesh every iteration: the index is
built every time) and the refined vertices onto the scan mesh (indexed once per fit). Prints a
table of milliseconds per query (median of ``--repeats``, the searches interleaved in every
round) and, per search, the largest amount by which its distances exceed the exact ones
(diagonal 1).

    python benchmarks/bench_closest.py                     # spot, demosthenes, bunny; cage 500, 20,000 points
    python benchmarks/bench_closest.py --meshes bunny --cage 5000 --points 100000 --repeats 3   # the scale run
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import igl
import numpy as np
import trimesh

import subdiv_jax as sj
from fitting.cage import decimate
from fitting.correspond import ClosestPoints

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
MESHES = {"spot": "spot/spot_triangulated.obj", "demosthenes": "demosthenes/demosthenes_lowres.obj",
          "bunny": "bunny/bunny_scan_50k.ply"}
SEARCHES = ("exact", "bvh", "candidates")


def _interleaved_ms(fns: dict, repeats: int):
    """``{name: (median ms, last output)}``, every function once per round."""
    times = {k: [] for k in fns}
    out = {}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            out[name] = fn()
            times[name].append(time.perf_counter() - start)
    return {k: (1e3 * float(np.median(times[k])), out[k]) for k in fns}


def _row(what, results, exact_d):
    igl_ms = results["igl"][0]
    cells = [f"{results[s][0]:.1f} ({results[s][0] / igl_ms:.2f}x, +{float(np.max(results[s][1] - exact_d)):.0e})"
             for s in SEARCHES]
    return f"| {what} | {igl_ms:.1f} | " + " | ".join(cells) + " |"


def run(name, cage_size, points, repeats):
    scan = trimesh.load(DATA / MESHES[name], process=False, force="mesh")
    v = np.asarray(scan.vertices, dtype=np.float64)
    v = (v - v.min(0)) / np.linalg.norm(np.ptp(v, axis=0))
    f = np.asarray(scan.faces, dtype=np.int64)
    samples = np.asarray(trimesh.Trimesh(v, f, process=False).sample(points, seed=0), dtype=np.float64)
    cv, cf = decimate(v, f, cage_size)
    plan = sj.plan(cf, "loop", 3)
    rv = np.asarray(plan(cv), dtype=np.float64)
    rf = np.asarray(plan.faces, dtype=np.int64)

    def igl_onto(vertices, faces, query, tree=None):
        if tree is None:
            tree = igl.AABB()
            tree.init(vertices, faces)
        return np.sqrt(np.maximum(tree.squared_distance(vertices, faces, query)[0], 0.0))

    # scan points onto the refined surface, index built in the timing
    fns = {"igl": lambda: igl_onto(rv, rf, samples)}
    fns.update({s: (lambda s=s: ClosestPoints(rv, rf).query(samples, search=s).distance) for s in SEARCHES})
    res = _interleaved_ms(fns, repeats)
    rows = [_row(f"{name} {len(cv)}: {points} scan points onto the refined surface ({len(rf)} triangles)",
                 res, res["igl"][1])]
    # refined vertices onto the scan mesh, index built once (outside the timing)
    index = ClosestPoints(v, f)
    for s in SEARCHES:
        index.query(v[:10], search=s)
    tree = igl.AABB()
    tree.init(v, f)
    fns = {"igl": lambda: igl_onto(v, f, rv, tree)}
    fns.update({s: (lambda s=s: index.query(rv, search=s).distance) for s in SEARCHES})
    res = _interleaved_ms(fns, repeats)
    rows.append(_row(f"{name} {len(cv)}: {len(rv)} refined vertices onto the scan ({len(f)} triangles)",
                     res, res["igl"][1]))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=list(MESHES))
    ap.add_argument("--cage", type=int, default=500)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print("ms per query (ratio to igl.AABB called directly, largest excess distance over the exact one)")
    print("| query | igl.AABB | " + " | ".join(f"search={s!r}" for s in SEARCHES) + " |")
    print("|---|---|" + "---|" * len(SEARCHES))
    for name in args.meshes:
        for row in run(name, args.cage, args.points, args.repeats):
            print(row, flush=True)


if __name__ == "__main__":
    main()
