#!/usr/bin/env python3
"""Quad cages for Catmull-Clark, candidate by candidate, against Loop's decimated cage (issue 6).

Every candidate cage of about ``--cage`` vertices is made from the scan, checked for the scan's
topology (components, boundary loops, genus), given :func:`fitting.quadcage.trial_energy`'s short
trial fit, then fitted as ``bench_fit_schemes.py`` fits it (``fitting.fit``, default options, 10
iterations, 3 levels, 20,000 samples) and scored by ``../shared/baselines/fit_baseline.py``'s
``errors()``. Loop on :func:`fitting.cage.decimate`'s cage is the reference row.

    python benchmarks/bench_quad_cages.py                              # demosthenes, all candidates
    python benchmarks/bench_quad_cages.py --meshes spot bunny --candidates paired split_paired
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from bench_fit import MESHES, baseline_module, scan_target  # the same scans, found the same way


def candidates():
    """name -> (scheme, cage maker ``(v, f, n) -> (cv, cf)``)."""
    import quad_candidates as c

    from fitting import quadcage as q
    from fitting.cage import decimate

    im = lambda **o: lambda v, f, n: q.retopologise(v, f, n, **o)  # noqa: E731
    return {
        "loop": ("loop", decimate),
        "paired": ("catmull_clark", q.paired_cage),
        "im": ("catmull_clark", im()),
        "im_boundary": ("catmull_clark", im(align_to_boundaries=True)),
        "im_extrinsic_boundary": ("catmull_clark", im(extrinsic=True, align_to_boundaries=True)),
        "im_pure_boundary": ("catmull_clark", im(pure_quad=True, align_to_boundaries=True)),
        "im_smooth8_boundary": ("catmull_clark", im(smooth_iterations=8, align_to_boundaries=True)),
        "paired_rotated": ("catmull_clark", c.rotated),
        "triangles": ("catmull_clark", decimate),
        "paired_score30": ("catmull_clark", lambda v, f, n: c.partly_paired(v, f, n, 30)),
        "paired_score60": ("catmull_clark", lambda v, f, n: c.partly_paired(v, f, n, 60)),
        "paired_quality06": ("catmull_clark", lambda v, f, n: c.shaped_pairs(v, f, n, qualitythr=0.6)),
        "paired_quality10": ("catmull_clark", lambda v, f, n: c.shaped_pairs(v, f, n, qualitythr=1.0)),
        "triangles_quality10": ("catmull_clark", lambda v, f, n: c.shaped_pairs(v, f, n, qualitythr=1.0, pair=False)),
        "coarsened_1.3": ("catmull_clark", lambda v, f, n: c.coarsened(v, f, n, 1.3)),
        "coarsened_2": ("catmull_clark", lambda v, f, n: c.coarsened(v, f, n, 2.0)),
        "im_coarsened_2": ("catmull_clark", lambda v, f, n: c.coarsened_retopology(v, f, n, 2.0)),
        "im_coarsened_4": ("catmull_clark", lambda v, f, n: c.coarsened_retopology(v, f, n, 4.0)),
        "im_triangles_loop": ("loop", im(rosy=6, posy=3)),
        "split_paired": ("catmull_clark", lambda v, f, n: c.split_cage(v, f, n, pair=True)),
        "split_triangles": ("catmull_clark", lambda v, f, n: c.split_cage(v, f, n, pair=False)),
        "quad_cage": ("catmull_clark", q.quad_cage),
    }


def main(argv=None) -> int:
    table = candidates()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--meshes", nargs="+", default=["demosthenes"], choices=list(MESHES))
    ap.add_argument("--candidates", nargs="+", default=[c for c in table if c != "quad_cage"], choices=list(table))
    ap.add_argument("--cage", type=int, default=1000)
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args(argv)
    fb = baseline_module()
    import trimesh

    import fitting
    from fitting.quadcage import _topology, trial_energy
    from fitting.targets import triangulate

    rows = []
    for name in args.meshes:
        vt, ft, diag, target = scan_target(name, 20_000)
        points = target.points
        mesh = trimesh.Trimesh(np.asarray(vt, np.float64), ft, process=True, validate=False)
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces, np.int64)
        want = _topology(f, len(v))
        loop = None
        for cand in ["loop"] + [c for c in args.candidates if c != "loop"]:
            scheme, make = table[cand]
            t0 = time.perf_counter()
            try:
                cv, cf = make(v, f, args.cage)
            except Exception as e:  # noqa: BLE001 - a candidate that fails is a row too
                print(f"{name} {cand}: no cage ({e})", flush=True)
                continue
            t_cage = time.perf_counter() - t0
            cf = np.asarray(cf)
            sizes = (cf >= 0).sum(axis=1)
            valence = np.bincount(cf[cf >= 0], minlength=len(cv))  # faces per vertex
            same = _topology(cf, len(cv)) == want
            trial = trial_energy(v, f, cv, cf) if scheme == "catmull_clark" else float("nan")
            result = fitting.fit(target, cv, cf, scheme, 3, max_iterations=args.iterations, measure_result=False)
            err = fb.errors(points, vt, ft, result.surface_vertices, triangulate(result.surface_faces), 20_000, diag, 0)
            if cand == "loop":
                loop = err["chamfer_rms"]
            regular = np.mean(valence == (6 if scheme == "loop" else 4))
            rows.append((name, cand, len(cv), np.mean(sizes == 4), regular, same, trial, err["chamfer_rms"],
                         err["hausdorff"], err["chamfer_rms"] / loop, t_cage))
            r = rows[-1]
            print(f"{name} {cand}: V {r[2]} quads {100 * r[3]:.0f}% faces-per-vertex regular {100 * r[4]:.0f}% "
                  f"topology {'same' if same else 'DIFFERS'} trial {trial:.3e} chamfer {1e3 * r[7]:.4f} "
                  f"hausdorff {1e3 * r[8]:.3f} ({r[9]:.3f}x Loop) cage {t_cage:.1f} s", flush=True)
    print("\n| mesh | cage | V | quads | regular | topology | trial energy | Chamfer / Hausdorff (x 1e-3) | / Loop | cage s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {100 * r[3]:.0f}% | {100 * r[4]:.0f}% | {'same' if r[5] else 'differs'} | "
              f"{r[6]:.3g} | {1e3 * r[7]:.3f} / {1e3 * r[8]:.2f} | {r[9]:.3f}x | {r[10]:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
