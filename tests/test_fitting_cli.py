"""``subdiv fit``: the four output files, one-line errors with exit status 2, the demo."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from fitting.cli import OUTPUT_FILES
from subdiv_jax.cli import main


def run(capsys, *argv):
    status = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def assert_error(status, err, *words):
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("subdiv: error:"), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """A small bumpy closed scan mesh."""
    m = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(m.vertices)
    v = v * (1 + 0.1 * np.sin(4 * v[:, :1]) * np.cos(3 * v[:, 2:]))
    path = tmp_path_factory.mktemp("scan") / "bumpy.obj"
    trimesh.Trimesh(v, m.faces, process=False).export(path)
    return path


FAST = ("--levels", "1", "--iterations", "2", "--points", "2000", "-q")


def test_fit_writes_the_four_files(tmp_path, scan, capsys):
    out = tmp_path / "out"
    status, stdout, err = run(capsys, "fit", scan, "--cage", 60, *FAST, "-o", out)
    assert status == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    report = json.loads((out / "report.json").read_text())
    for key in ("scan_to_surface_rms", "scan_to_surface_max", "surface_to_scan_rms", "surface_to_scan_max", "chamfer", "hausdorff"):
        assert 0 <= report["metrics"][key] < 0.2
    assert report["outer_iterations"] >= 1 and report["fit_seconds"] > 0 and "history" in report
    cage = trimesh.load(out / "cage.obj", process=False)
    assert abs(len(cage.vertices) - 60) <= 6
    assert (out / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_progress_bar_on_stderr(tmp_path, scan, capsys):
    status, stdout, err = run(capsys, "fit", scan, "--cage", 60, *FAST[:-1], "-o", tmp_path / "o")
    assert status == 0
    assert "subdiv fit: level 1" in err and "iteration 1/2" in err and "iteration 2/2" in err
    assert "loss" in err and "rms" in err and "#" * 20 in err  # tqdm's bar, full at the end
    assert "chamfer" in stdout and "hausdorff" in stdout


def test_quiet_mode_prints_nothing(tmp_path, scan, capsys):
    status, stdout, err = run(capsys, "fit", scan, "--cage", 60, *FAST, "-o", tmp_path / "o")
    assert status == 0 and stdout == "" and err == ""


def test_progress_has_a_bar_per_level_with_that_level_s_iterations(capsys):
    from fitting.cli import _Progress

    p = _Progress("subdiv", levels=2, iterations=3, coarse_iterations=2)
    for level, n in ((1, 2), (2, 3)):
        for i in range(n):
            p(dict(level=level, iteration=i, loss=1.0 / (i + 1), scan_to_surface_rms=0.01, solver_result="successful"))
    p.round(dict(round=0, cage_vertices=100, hausdorff=0.02))
    p(dict(level=1, iteration=0, loss=1.0, scan_to_surface_rms=0.01, solver_result="successful"))
    p.close()
    err = capsys.readouterr().err
    assert "level 1" in err and "iteration 2/2" in err and "level 2" in err and "iteration 3/3" in err
    assert "loss 3.333e-01 rms 1.000e-02 (successful)" in err
    assert "round 1: cage 100 vertices, hausdorff 2.000e-02" in err and "round 2 level 1" in err


def _file(path, data: bytes):
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda d: d / "missing.obj", ["missing.obj", "no such file"]),
        (lambda d: _file(d / "garbage.ply", b"\x00\x01 not a ply"), ["garbage.ply"]),
        (lambda d: _file(d / "empty.xyz", b""), ["empty.xyz", "no points"]),
        (lambda d: _file(d / "nan.xyz", b"0 0 0\n1 nan 0\n0 1 0\n0 0 1\n1 1 1\n"), ["nan.xyz", "NaN"]),
        (lambda d: _file(d / "words.xyz", b"one two three\n"), ["words.xyz", "cannot read"]),
        (lambda d: _file(d / "scan.abc", b"x"), ["unsupported"]),
    ],
)
def test_bad_scan_is_one_line_and_writes_nothing(tmp_path, capsys, make, words):
    bad = make(tmp_path)
    out = tmp_path / "out"
    status, _, err = run(capsys, "fit", bad, "-o", out, "-q")
    assert_error(status, err, *words)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


@pytest.mark.parametrize(
    "args, words",
    [
        (["--cage", "3"], ["at least"]),
        (["--tolerance", "5"], ["--tolerance"]),
        (["--levels", "9"], ["--levels"]),
        (["--iterations", "0"], ["max_iterations"]),
        (["--points", "2"], ["--points"]),
        (["--max-time", "-1"], ["max_time"]),
    ],
)
def test_options_out_of_range(tmp_path, scan, capsys, args, words):
    out = tmp_path / "out"
    status, _, err = run(capsys, "fit", scan, *args, "-o", out, "-q")
    assert_error(status, err, *words)
    assert not out.exists()


def test_bad_cage_mesh(tmp_path, scan, capsys):
    quads = tmp_path / "quads.obj"
    quads.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nf 1 2 3 4\nf 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n")
    status, _, err = run(capsys, "fit", scan, "--cage-mesh", quads, "-o", tmp_path / "out", "-q")
    assert_error(status, err, "quads.obj", "3 corners")
    fin = tmp_path / "fin.obj"
    fin.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n")
    status, _, err = run(capsys, "fit", scan, "--cage-mesh", fin, "-o", tmp_path / "out", "-q")
    assert_error(status, err, "fin.obj", "shared by 3 faces")
    assert not (tmp_path / "out").exists()


def test_usage_errors(tmp_path, capsys):
    status, _, err = run(capsys, "fit", "-q")
    assert_error(status, err, "scan")
    status, _, err = run(capsys, "fit", "x.obj", "-q")
    assert_error(status, err, "-o OUTDIR")


def test_demo(tmp_path, capsys):
    out = tmp_path / "demo"
    status, stdout, err = run(capsys, "fit", "--demo", "--cage", 100, *FAST, "-o", out)
    assert status == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["scan"] == "demosthenes_lowres.obj" and report["cage_vertices"] > 80
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)


def test_catmull_clark_fit_starts_from_a_quad_cage(tmp_path, scan, capsys):
    from fitting.cage import manifold_problem
    from subdiv_jax.io import load_mesh

    out = tmp_path / "cc"
    status, _, err = run(capsys, "fit", scan, "--scheme", "catmull_clark", "--cage", 80, *FAST, "-o", out)
    assert status == 0, err
    v, f = load_mesh(out / "cage.obj")
    sizes = (np.asarray(f) >= 0).sum(axis=1)
    assert np.mean(sizes == 4) >= 0.75 and manifold_problem(f, len(v)) is None
    assert abs(len(v) - 80) <= 16


@pytest.mark.parametrize(
    "cloud, words",
    [
        (np.ones((200, 3)), ("1 distinct position",)),
        (np.vstack([np.zeros((100, 3)), np.ones((100, 3))]), ("2 distinct position",)),
        (np.c_[np.linspace(0, 1, 200), np.zeros((200, 2))], ("on a line",)),
        (np.c_[np.random.default_rng(0).random((200, 2)), np.zeros(200)], ("on a plane",)),
    ],
)
def test_degenerate_clouds_are_one_line(tmp_path, capsys, cloud, words):
    path = tmp_path / "cloud.xyz"
    np.savetxt(path, cloud)
    status, _, err = run(capsys, "fit", str(path), "--cage", "100", "-o", str(tmp_path / "out"), "-q")
    assert_error(status, err, *words)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_outliers_do_not_inflate_the_point_cloud_cage():
    from conftest import sphere_cloud

    from fitting.cage import cage_from_points

    v, _ = cage_from_points(np.vstack(sphere_cloud(5000, 500)), 300)
    radius = np.linalg.norm(v, axis=1)
    assert radius.max() < 1.05 and radius.min() > 0.95  # the unit sphere, not the outliers' hull


def test_huge_cage_is_refused_before_any_work(tmp_path, capsys):
    import time

    path = tmp_path / "cloud.xyz"
    np.savetxt(path, np.random.default_rng(0).standard_normal((500, 3)))
    t = time.perf_counter()
    status, _, err = run(capsys, "fit", str(path), "--cage", "10000000", "-o", str(tmp_path / "out"), "-q")
    assert_error(status, err, "100,000,000 faces")
    status, _, err = run(capsys, "fit", str(path), "--cage", "600", "--levels", "1", "-o", str(tmp_path / "out"), "-q")
    assert_error(status, err, "not smaller than the point cloud")
    assert time.perf_counter() - t < 30
