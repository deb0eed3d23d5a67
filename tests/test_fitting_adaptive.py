"""Tolerance mode (``fitting.adaptive``, ``subdiv fit --tolerance``): the returned fit meets the
tolerance with the first (smallest) cage that does, or is the best round; no round's cage passes
the size limit; rounds that stop improving end the growth.

The fits start from the 12-vertex icosahedron at level 1 with 2 outer iterations, on one scan
file that the command line test reads too, so that most rounds reuse compiled solvers.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import trimesh

import fitting
from fitting import adaptive, cage
from fitting.cli import OUTPUT_FILES
from subdiv_jax.cli import main

ICO = trimesh.creation.icosahedron()
ICO_V, ICO_F = np.asarray(ICO.vertices), np.asarray(ICO.faces)
LIMIT = 30
FAST = {"levels": 1, "max_iterations": 2}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A bumpy closed scan mesh and the icosahedron cage, as files."""
    d = tmp_path_factory.mktemp("adaptive")
    m = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(m.vertices)
    v = v * (1 + 0.1 * np.sin(4 * v[:, :1]) * np.cos(3 * v[:, 2:]))
    trimesh.Trimesh(v, m.faces, process=False).export(d / "bumpy.obj")
    ICO.export(d / "ico.obj")
    return d / "bumpy.obj", d / "ico.obj"


@pytest.fixture(scope="module")
def scan(files):
    return fitting.load_target(files[0], samples=2000, seed=0)


@pytest.fixture(scope="module")
def limited(scan):
    """A tolerance no cage of ``LIMIT`` vertices meets."""
    return adaptive.fit_to_tolerance(scan, ICO_V, ICO_F, tolerance=1e-5, max_cage_vertices=LIMIT, **FAST)


def _returned_is_the_best(result):
    a = result.report["adaptive"]
    h = [r["hausdorff"] for r in a["rounds"]]
    assert a["returned_round"] == int(np.argmin(h))
    chosen = a["rounds"][a["returned_round"]]
    assert result.report["metrics"]["hausdorff"] == chosen["hausdorff"]
    assert len(result.vertices) == chosen["cage_vertices"]
    assert cage.manifold_problem(result.faces, len(result.vertices)) is None


def test_the_first_cage_that_meets_the_tolerance_is_returned(scan):
    loose = adaptive.fit_to_tolerance(scan, ICO_V, ICO_F, tolerance=0.9, **FAST)
    a = loose.report["adaptive"]
    assert (a["stop"], a["returned_round"], len(a["rounds"]), len(loose.vertices)) == ("tolerance", 0, 1, 12)
    tol = 0.75 * a["rounds"][0]["hausdorff"]  # the first cage does not meet it
    result = adaptive.fit_to_tolerance(scan, ICO_V, ICO_F, tolerance=tol, max_rounds=6, **FAST)
    a = result.report["adaptive"]
    assert a["stop"] == "tolerance" and a["tolerance_met"]
    assert result.report["metrics"]["hausdorff"] <= tol
    *before, last = a["rounds"]
    assert before and all(r["hausdorff"] > tol for r in before)
    assert a["returned_round"] == last["round"] and len(result.vertices) == last["cage_vertices"]
    sizes = [r["cage_vertices"] for r in a["rounds"]]
    assert sizes == sorted(set(sizes))  # every round larger: the first to meet it is the smallest
    _returned_is_the_best(result)


def test_no_round_passes_the_cage_size_limit(limited):
    a = limited.report["adaptive"]
    assert a["stop"] == "max_cage_vertices" and not a["tolerance_met"] and a["max_cage_vertices"] == LIMIT
    sizes = [r["cage_vertices"] for r in a["rounds"]]
    assert len(sizes) >= 3 and sizes == sorted(set(sizes)) and max(sizes) <= LIMIT
    # growth: a round adds at most half the cage, unless one face alone adds more
    assert all(q - p <= max(p // 2, 3) for p, q in itertools.pairwise(sizes))
    _returned_is_the_best(limited)


def test_rounds_that_stop_improving_stall(files):
    # 60 points of the scan: a finer cage cannot show more than they sample
    sparse = fitting.from_points(fitting.load_target(files[0], samples=60, seed=0).points)
    # s2t_weight=1.0 (the default before 0.5): with it the finer cages of this scan get worse, which
    # the last assertion needs (at 0.5 the last of the stalled rounds is the best)
    result = adaptive.fit_to_tolerance(sparse, ICO_V, ICO_F, tolerance=1e-5, max_rounds=8, s2t_weight=1.0, **FAST)
    a = result.report["adaptive"]
    h = [r["hausdorff"] for r in a["rounds"]]
    assert a["stop"] == "stalled" and not a["tolerance_met"] and len(h) < 8
    k = adaptive.STALL_ROUNDS
    assert all(h[i] >= (1 - adaptive.STALL_GAIN) * min(h[:i]) for i in range(len(h) - k, len(h)))
    assert a["returned_round"] < len(h) - 1  # here the finer cages got worse: the best, not the last
    _returned_is_the_best(result)


@pytest.mark.parametrize("scheme", ["loop", "catmull_clark"])
def test_split_never_passes_the_room(scheme):
    if scheme == "loop":
        m = trimesh.creation.icosphere(subdivisions=1)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        one = 3  # a red triangle: three edge midpoints, its neighbours turn green
    else:
        from subdiv_jax.io import demo_cage_path, load_mesh

        v, f = load_mesh(demo_cage_path())
        one = None
    err = np.random.default_rng(0).random(len(v))
    worst = np.argmax(np.where(f >= 0, err[np.where(f >= 0, f, 0)], -np.inf).max(axis=1))
    added = []
    for room in range(40):
        split = adaptive.split_worst(v, f, err, 0.0, 10**6, room, scheme)
        if split is None:
            added.append(None)
            continue
        nv, nf = split
        added.append(len(nv) - len(v))
        assert 0 < added[-1] <= room
        assert cage.manifold_problem(nf, len(nv)) is None
        kept = {tuple(sorted(x[x >= 0])) for x in np.asarray(nf)}
        assert tuple(sorted(f[worst][f[worst] >= 0])) not in kept  # the worst face is split
    first = next(i for i, x in enumerate(added) if x is not None)
    assert all(x is None for x in added[:first]) and None not in added[first:]
    if one is not None:
        assert first == one
    # the growth budget caps a round too, though never below the worst face
    nv, _ = adaptive.split_worst(v, f, err, 0.0, 1, 40, scheme)
    assert len(nv) - len(v) == added[first]


def test_command_line_writes_the_outputs(files, tmp_path, capsys):
    scan_file, ico_file = files
    out = tmp_path / "out"
    argv = ["fit", scan_file, "--cage-mesh", ico_file, "--tolerance", 1e-5, "--max-cage", LIMIT,
            "--levels", 1, "--iterations", 2, "--points", 2000, "-o", out]
    status = main([str(x) for x in argv])
    stdout, err = capsys.readouterr()
    assert status == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    a = json.loads((out / "report.json").read_text())["adaptive"]
    assert a["stop"] == "max_cage_vertices" and max(r["cage_vertices"] for r in a["rounds"]) <= LIMIT
    chosen = a["rounds"][a["returned_round"]]
    assert len(trimesh.load(out / "cage.obj", process=False).vertices) == chosen["cage_vertices"]
    assert "round 1:" in err and "tolerance 1e-05 not met" in stdout
