#!/usr/bin/env python3
"""The direct inner solve's assembly (``fitting.direct``): the six ``N x N`` blocks of one outer
iteration's normal equations, as the library builds them (complex-packed Gram products of the
scan rows ``C = B S`` on two threads, one fixed product ``P u`` for the refined vertices) against
the straightforward ``S^T G S`` of each block over the refined mesh's pattern (what
``fitting.direct`` did before), in one run; both on the same random weights, checked equal.
Then the factorisation of the assembled ``3N x 3N`` system (point-to-plane weights along random
normals, fairness 1e-4): SuperLU in its own minimum-degree order of ``A^T + A`` (before) against
the cached METIS order of :class:`fitting.direct.FillOrder` (its first call finds the order), by
SuperLU and by :func:`fitting.direct.spd_solve` (CHOLMOD where the ``cholmod`` extra is installed).

    python benchmarks/bench_direct.py                     # spot's 500-vertex cage, Loop x3, 20,000 points
    python benchmarks/bench_direct.py --cage 1000 --points 50000
    python benchmarks/bench_direct.py --mesh bunny --cage 5000 --points 100000 --repeats 3
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg  # noqa: F401  (sp.linalg)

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
    ap.add_argument("--mesh", default="spot", choices=["spot", "bunny", "demosthenes"])
    ap.add_argument("--cage", type=int, default=500)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(SHARED / "baselines"))
    import fit_baseline as fb
    from bench_fit import MESHES

    import subdiv_jax as sj
    from fitting import direct, losses

    vt, ft = fb.load_mesh(str(MESHES[args.mesh]))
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
    print(f"{args.mesh} cage {n}, Loop x3 ({k} refined vertices), {m} points; median of {args.repeats}")
    print("| assembly of the six blocks | ms | ratio |")
    print("|---|---|---|")
    print(f"| S^T G S per block, G on the refined pattern (before) | {1e3 * t_ref:.1f} | 1 |")
    print(f"| Gram products of C = B S (complex pairs, two threads) + P u (now) | {1e3 * t_lib:.1f} | {t_lib / t_ref:.2f}x |")
    print(f"P built once per level: {1e3 * t_build:.0f} ms, {fixed.products.nnz:,} entries; largest difference {err:.1e} (relative)")

    normal = rng.normal(size=(m, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    near = rng.normal(size=(k, 3))
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    h = direct.symmetric_weights(np.full(m, 1.0 / m), np.full(m, 1e-3 / m), normal)
    u = direct.symmetric_weights(np.full(k, 1.0 / k), np.zeros(k), near)
    graph = losses.uniform_laplacian(np.asarray(cf), n)
    lap = (1e-4 / n) * (graph.T @ graph).tocsr()
    matrix = direct.block_matrix(library_weights(direct, fixed, s, bary, faces, face, h, u, m, k), lap)
    matrix = matrix + sp.diags(np.full(3 * n, 1e-12), format="csc")
    rhs = rng.normal(size=3 * n)

    def before():
        lu = sp.linalg.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                            options=dict(SymmetricMode=True))
        return lu.solve(rhs)

    direct.METIS_FROM = 0  # the METIS order at every size, to compare
    order = direct.FillOrder()
    t0 = time.perf_counter()
    order(matrix)
    t_order = time.perf_counter() - t0
    t_old, x_old = median_time(before, args.repeats)
    t_lu, x_lu = median_time(lambda: direct._superlu_solve(matrix, rhs, order(matrix)), args.repeats)
    t_new, x_new = median_time(lambda: direct.spd_solve(matrix, rhs, order), args.repeats)
    res = max(np.linalg.norm(matrix @ x - rhs) / np.linalg.norm(rhs) for x in (x_old, x_lu, x_new))
    print(f"\n| factorisation + solve of the {3 * n} x {3 * n} system ({matrix.nnz:,} non-zeros) | s | ratio |")
    print("|---|---|---|")
    print(f"| SuperLU, its minimum-degree order of A^T + A | {t_old:.3f} | 1 |")
    print(f"| SuperLU in the cached METIS order | {t_lu:.3f} | {t_lu / t_old:.2f}x |")
    print(f"| spd_solve in the cached METIS order ({direct.factorisation()}) | {t_new:.3f} | {t_new / t_old:.2f}x |")
    print(f"the METIS order, found once per level: {t_order:.3f} s; largest relative residual {res:.1e}")
    return 0


def library_weights(direct, fixed, s, bary, faces, face, h, u, m, k):
    """The six blocks as the library assembles them."""
    b = sp.csr_matrix((bary.ravel(), faces[face].ravel(), np.arange(0, 3 * m + 1, 3)), shape=(m, k))
    rows = (b @ s).tocsr()
    return [a + c for a, c in zip(direct.weighted_grams(rows, h), fixed(u))]


if __name__ == "__main__":
    sys.exit(main())
