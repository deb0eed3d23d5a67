#!/usr/bin/env python3
"""Plan files: building a plan against loading it (``sj.save_plan`` / ``sj.load_plan``), and the
library's reader against ``np.load`` of the same file, in one run. Medians of ``--repeats`` loads
after a warm-up (the page cache holds the file); every load waits for its device arrays.

    python benchmarks/bench_plan_file.py                  # icosphere of 5,120 faces, 3 levels
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import jax
import numpy as np
import trimesh

import subdiv_jax as sj
import subdiv_jax.plan_file as plan_file

PLANS = {
    "loop": ("loop", {}),
    "catmull_clark, limit=True": ("catmull_clark", {"limit": True}),
    "loop, factorised": ("loop", {"evaluation": "factorised"}),
}


def _np_load_members(file):
    with np.load(file, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _timed(f, repeats):
    f()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(jax.tree_util.tree_leaves(f()))
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subdivisions", type=int, default=4, help="icosphere subdivisions (4: 5,120 faces)")
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    faces = np.asarray(trimesh.creation.icosphere(subdivisions=args.subdivisions).faces)
    print(f"icosphere, {len(faces)} faces, {args.levels} levels, {jax.devices()[0].platform}; medians of {args.repeats}")
    print("| plan | build | load (np.load) | load (library) | build / load | file | device leaves |")
    print("|---|---|---|---|---|---|---|")
    library = plan_file._members
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "plan.npz")
        for label, (scheme, options) in PLANS.items():
            build = _timed(lambda: sj.plan(faces, scheme, args.levels, **options), max(2, args.repeats // 3))
            plan = sj.plan(faces, scheme, args.levels, **options)
            sj.save_plan(path, plan)
            try:
                plan_file._members = _np_load_members
                slow = _timed(lambda: sj.load_plan(path), args.repeats)
            finally:
                plan_file._members = library
            fast = _timed(lambda: sj.load_plan(path), args.repeats)
            leaves = sum(x.nbytes for x in jax.tree_util.tree_leaves(plan) if hasattr(x, "nbytes"))
            print(f"| {label} | {build:.3f} s | {slow:.3f} s | {fast:.3f} s | {build / fast:.0f}x | "
                  f"{os.path.getsize(path) / 1e6:.1f} MB | {leaves / 1e6:.1f} MB |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
