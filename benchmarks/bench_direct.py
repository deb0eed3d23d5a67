#!/usr/bin/env python3
"""The direct inner solve's assembly (``fitting.direct``): the six ``N x N`` blocks of one outer
iteration's normal equations, as the library builds them (complex-packed Gram products of the
scan rows ``C = B S`` on two threads, one fixed product ``P u`` for the refined vertices) against
the straightforward ``S^T G S`` of each block over the refined mesh's pattern (what
``fitting.direct`` did before), in one run; both on the same random weights, checked equal.

    python benchmarks/bench_direct.py                     # spot's 500-vertex cage, Loop x3, 20,000 points
    python benchmarks/bench_direct.py --cage 1000 --points 50000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


def refined_pattern_blocks(s, faces, face, bary, h, u):
    """Six ``S^T G S`` products, ``G`` summed into the refined mesh's pattern (the reference)."""
    k = s.shape[0]
    rows = np.concatenate([np.repeat(faces, 3, axis=1).ravel(), np.arange(k)])
    cols = np.concatenate([np.tile(faces, (1, 3)).ravel(), np.arange(k)])
    pattern = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(k, k))
    pattern.sum_duplicates()
    pattern.sort_indices()
    keys = np.repeat(np.arange(k, dtype=np.int64), np.diff(pattern.indptr)) * k + pattern.indices
    slot = np.searchsorted(keys, rows.astype(np.int64) * k + cols)
    corner, diagonal = slot[: 9 * len(faces)].reshape(-1, 3, 3), slot[9 * len(faces):]
    s_t = s.T.tocsr()

    def assemble():
        slots = corner[face].ravel()
        pair = (bary[:, :, None] * bary[:, None, :]).reshape(len(bary), 9)
        out = []
        for j in range(6):
            data = np.bincount(slots, weights=(pair * h[:, j, None]).ravel(), minlength=len(pattern.indices))
            data[diagonal] += u[:, j]
            g = sp.csr_matrix((data, pattern.indices, pattern.indptr), shape=(k, k))
            out.append(s_t @ (g @ s))
        return out

    return assemble


def median_time(f, repeats):
    f()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cage", type=int, default=500)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(SHARED / "baselines"))
    import fit_baseline as fb

    import subdiv_jax as sj
    from fitting import direct

    vt, ft = fb.load_mesh(str(SHARED / "data" / "spot" / "spot_triangulated.obj"))
    cv, cf, _ = fb.decimate_to_vertices(vt, ft, args.cage)
    plan = sj.plan(cf, "loop", 3)
    s = plan.matrix().tocsr()
    faces = np.asarray(plan.faces, dtype=np.int64)
    k, n = s.shape
    rng = np.random.default_rng(0)
    m = args.points
    face = rng.integers(0, len(faces), m)
    bary = rng.dirichlet([1, 1, 1], m)
    h, u = rng.random((m, 6)), rng.random((k, 6))

    t0 = time.perf_counter()
    fixed = direct.FixedGrams(s)
    t_build = time.perf_counter() - t0

    def library():
        b = sp.csr_matrix((bary.ravel(), faces[face].ravel(), np.arange(0, 3 * m + 1, 3)), shape=(m, k))
        rows = (b @ s).tocsr()
        return [a + c for a, c in zip(direct.weighted_grams(rows, h), fixed(u))]

    t_ref, ref = median_time(refined_pattern_blocks(s, faces, face, bary, h, u), args.repeats)
    t_lib, out = median_time(library, args.repeats)
    err = max(float(abs(a - b).max()) for a, b in zip(ref, out)) / max(float(abs(a).max()) for a in ref)
    print(f"spot cage {n}, Loop x3 ({k} refined vertices), {m} points; median of {args.repeats}")
    print("| assembly of the six blocks | ms | ratio |")
    print("|---|---|---|")
    print(f"| S^T G S per block, G on the refined pattern (before) | {1e3 * t_ref:.1f} | 1 |")
    print(f"| Gram products of C = B S (complex pairs, two threads) + P u (now) | {1e3 * t_lib:.1f} | {t_lib / t_ref:.2f}x |")
    print(f"P built once per level: {1e3 * t_build:.0f} ms, {fixed.products.nnz:,} entries; largest difference {err:.1e} (relative)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
