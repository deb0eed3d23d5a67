"""The ``subdiv`` command line and mesh file I/O (subdiv_jax.cli, subdiv_jax.io)."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import trimesh

from subdiv_jax import errors
from subdiv_jax.cli import main
from subdiv_jax.io import demo_mesh_path, load_mesh, save_mesh

SPOT_V, SPOT_F = 2930, 5856
SPOT_E = 3 * SPOT_F // 2  # closed triangle mesh

TETRA = """\
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""


def write(path, text):
    path.write_text(text)
    return path


def run(capsys, *argv):
    """``main(argv)`` -> (status, stdout, stderr)."""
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


def leftovers(directory):
    """Temporary files a write may have left (there must be none)."""
    return [p.name for p in directory.iterdir() if ".tmp-" in p.name]


# ----------------------------------------------------------------------------------- refine


@pytest.mark.parametrize("ext", ["obj", "ply"])
def test_refine_spot_one_level(tmp_path, capsys, ext):
    out = tmp_path / f"spot1.{ext}"
    status, stdout, err = run(capsys, "refine", demo_mesh_path(), "--scheme", "loop", "--levels", "1", "-o", out)
    assert status == 0, err
    assert err == ""
    assert len(stdout.strip().splitlines()) == 1
    assert f"{SPOT_V + SPOT_E} vertices" in stdout
    mesh = trimesh.load(out, process=False, force="mesh")
    assert mesh.vertices.shape == (SPOT_V + SPOT_E, 3)
    assert mesh.faces.shape == (4 * SPOT_F, 3)
    assert np.isfinite(mesh.vertices).all()
    # Even vertices come first and move a little; the cow stays where it was.
    cage, _ = load_mesh(demo_mesh_path())
    diag = np.linalg.norm(np.ptp(cage, axis=0))
    assert np.abs(mesh.vertices[:SPOT_V] - cage).max() < 0.05 * diag
    assert leftovers(tmp_path) == []


def test_refine_levels_zero_is_identity(tmp_path, capsys):
    src = write(tmp_path / "tetra.obj", TETRA)
    out = tmp_path / "same.obj"
    status, _, err = run(capsys, "refine", src, "--levels", "0", "-o", out)
    assert status == 0, err
    v, f = load_mesh(out)
    v0, f0 = load_mesh(src)
    np.testing.assert_allclose(v, v0)
    np.testing.assert_array_equal(f, f0)


def test_refine_x64_and_options(tmp_path, capsys, x64_off):
    """``--x64`` computes in float64 with the caller's x64 off, and leaves it off afterwards."""
    import jax

    src = write(tmp_path / "tetra.obj", TETRA)
    out = tmp_path / "t.obj"
    status, stdout, err = run(
        capsys, "refine", src, "-o", out, "--x64", "--beta", "warren", "--boundary", "edge_and_corner"
    )
    assert status == 0, err
    assert "float64" in stdout
    assert not jax.config.jax_enable_x64  # the flag does not leak out of main()
    assert load_mesh(out)[0].shape == (10, 3)


def test_missing_input(tmp_path, capsys):
    out = tmp_path / "out.obj"
    status, stdout, err = run(capsys, "refine", tmp_path / "nope.obj", "-o", out)
    assert_error(status, err, "nope.obj")
    assert stdout == ""
    assert not out.exists()


def test_garbage_input(tmp_path, capsys):
    src = tmp_path / "junk.obj"
    src.write_bytes(b"this is not a mesh\n" + os.urandom(2000))
    out = tmp_path / "out.obj"
    status, _, err = run(capsys, "refine", src, "-o", out)
    assert_error(status, err, "junk.obj")
    assert not out.exists()


def test_garbage_ply(tmp_path, capsys):
    src = tmp_path / "junk.ply"
    src.write_bytes(os.urandom(500))
    out = tmp_path / "out.ply"
    status, _, err = run(capsys, "refine", src, "-o", out)
    assert_error(status, err, "junk.ply")
    assert not out.exists()


def test_nan_vertex(tmp_path, capsys):
    src = write(tmp_path / "nan.obj", TETRA.replace("v 0 1 0", "v 0 nan 0"))
    out = tmp_path / "out.obj"
    status, _, err = run(capsys, "refine", src, "-o", out)
    assert_error(status, err, "NaN", "vertex 2")
    assert not out.exists()


def test_unknown_output_extension(tmp_path, capsys):
    src = write(tmp_path / "tetra.obj", TETRA)
    out = tmp_path / "out.xyz"
    status, _, err = run(capsys, "refine", src, "-o", out)
    assert_error(status, err, ".xyz")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [src]


def test_missing_output_directory(tmp_path, capsys):
    src = write(tmp_path / "tetra.obj", TETRA)
    status, _, err = run(capsys, "refine", src, "-o", tmp_path / "no" / "out.obj")
    assert_error(status, err, "does not exist")


def test_failed_run_keeps_existing_output(tmp_path, capsys):
    out = write(tmp_path / "out.obj", "old")
    bad = write(tmp_path / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")  # index out of range
    status, _, err = run(capsys, "refine", bad, "-o", out)
    assert_error(status, err, "bad.obj", "vertex 6")
    assert out.read_text() == "old"
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize(
    "text, words",
    [
        ("", ["no faces"]),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 2\n", ["more than once"]),
        (TETRA + "f 1 2 3\n", ["edge"]),  # an edge in three faces
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 3 4\n", []),  # inconsistent winding
        ("v 0 0 0\nv 1 0 x\nf 1 2 3\n", [":2:"]),  # unreadable coordinate: line number
    ],
)
def test_bad_meshes_are_one_line_errors(tmp_path, capsys, text, words):
    src = write(tmp_path / "bad.obj", text)
    out = tmp_path / "out.obj"
    status, _, err = run(capsys, "refine", src, "-o", out)
    assert_error(status, err, *words)
    assert not out.exists()


def test_polygons_need_triangulate(tmp_path, capsys):
    cube = (
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
        "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n"
    )
    src = write(tmp_path / "cube.obj", cube)
    out = tmp_path / "out.obj"
    status, _, err = run(capsys, "refine", src, "-o", out)
    assert_error(status, err, "--triangulate")
    assert not out.exists()
    status, _, err = run(capsys, "refine", src, "-o", out, "--triangulate")
    assert status == 0, err
    v, f = load_mesh(out)
    # 8 vertices, 12 triangles, 18 edges -> 26 vertices, 48 triangles
    assert v.shape == (26, 3) and f.shape == (48, 3)


def test_nonmanifold_vertex_warning(tmp_path, capsys):
    # Two tetrahedra sharing vertex 1 (two fans of faces meet there).
    second = "v -1 0 0\nv 0 -1 0\nv 0 0 -1\nf 1 5 6\nf 1 6 7\nf 1 7 5\nf 5 7 6\n"
    src = write(tmp_path / "bowtie.obj", TETRA + second)
    out = tmp_path / "out.obj"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        status, stdout, err = run(capsys, "refine", src, "-o", out)
    assert status == 0, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("subdiv: warning:"), err
    assert "non-manifold" in lines[0]
    # Printed by the CLI, not passed on as a Python warning.
    assert not [w for w in caught if issubclass(w.category, errors.NonManifoldVertexWarning)]
    assert out.exists()


def test_usage_errors(tmp_path, capsys):
    src = write(tmp_path / "tetra.obj", TETRA)
    assert main([]) == 2
    assert main(["refine", str(src)]) == 2  # no -o
    assert main(["refine", str(src), "-o", str(tmp_path / "o.obj"), "--levels", "-1"]) == 2
    assert main(["refine", str(src), "-o", str(tmp_path / "o.obj"), "--scheme", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("subdiv: error: argument --scheme: invalid choice: 'nope'")
    assert main(["refine", str(src)]) == 2  # one line, not argparse's usage block
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["--help"]) == 0
    capsys.readouterr()
    assert not (tmp_path / "o.obj").exists()


def test_python_dash_m(tmp_path):
    src = write(tmp_path / "tetra.obj", TETRA)
    out = tmp_path / "out.obj"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    ok = subprocess.run(
        [sys.executable, "-m", "subdiv_jax", "refine", str(src), "--levels", "1", "-o", str(out)],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert ok.returncode == 0, ok.stderr
    assert "Traceback" not in ok.stderr
    assert out.exists()
    bad = subprocess.run(
        [sys.executable, "-m", "subdiv_jax", "refine", str(tmp_path / "missing.obj"), "-o", str(tmp_path / "x.obj")],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines()[-1].startswith("subdiv: error:")
    assert not (tmp_path / "x.obj").exists()


# --------------------------------------------------------------------------------------- io


def test_load_keeps_obj_vertex_order():
    v, f = load_mesh(demo_mesh_path())
    assert v.dtype == np.float64 and v.shape == (SPOT_V, 3)
    assert f.shape == (SPOT_F, 3)
    lines = demo_mesh_path().read_text().splitlines()
    first_v = [float(x) for x in next(l for l in lines if l.startswith("v ")).split()[1:4]]
    first_f = [int(t.split("/")[0]) - 1 for t in next(l for l in lines if l.startswith("f ")).split()[1:]]
    np.testing.assert_array_equal(v[0], first_v)
    np.testing.assert_array_equal(f[0], first_f)


def test_load_obj_polygons_groups_and_negative_indices(tmp_path):
    # usemtl groups share vertices (trimesh would split them apart); negative indices are relative.
    text = (
        "mtllib none.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nvt 0 0\n"
        "usemtl a\nf 1/1 2/1 3/1 4/1\nusemtl b\nf -4 5 -3\n"
    )
    v, f = load_mesh(write(tmp_path / "m.obj", text))
    assert v.shape == (5, 3)
    np.testing.assert_array_equal(f, [[0, 1, 2, 3], [1, 4, 2, -1]])
    tri = load_mesh(tmp_path / "m.obj", triangulate=True)[1]
    np.testing.assert_array_equal(tri, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])


def test_unreferenced_vertices_are_kept(tmp_path):
    v, f = load_mesh(write(tmp_path / "t.obj", TETRA + "v 9 9 9\n"))
    assert v.shape == (5, 3)


@pytest.mark.parametrize("ext", ["obj", "ply", "off", "stl"])
def test_save_load_round_trip(tmp_path, ext):
    v, f = load_mesh(write(tmp_path / "t.obj", TETRA))
    path = tmp_path / f"t2.{ext}"
    save_mesh(path, v, f)
    v2, f2 = load_mesh(path)
    assert v2.shape == v.shape and f2.shape == f.shape
    if ext != "stl":  # STL has no vertex order
        np.testing.assert_allclose(v2, v, atol=1e-6)
        np.testing.assert_array_equal(f2, f)
    assert leftovers(tmp_path) == []


def test_save_obj_polygons_and_precision(tmp_path):
    v = np.array([[0.1, 1 / 3, 2.0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]])
    f = np.array([[0, 1, 2, 3], [1, 4, 2, -1]])
    save_mesh(tmp_path / "p.obj", v, f)
    v2, f2 = load_mesh(tmp_path / "p.obj")
    np.testing.assert_array_equal(v2, v)  # float64 written exactly
    np.testing.assert_array_equal(f2, f)
    with pytest.raises(errors.MeshFileError, match="triangles only"):
        save_mesh(tmp_path / "p.ply", v, f)
    assert not (tmp_path / "p.ply").exists()


def test_save_failure_leaves_nothing(tmp_path, monkeypatch):
    v, f = load_mesh(write(tmp_path / "t.obj", TETRA))
    out = write(tmp_path / "out.ply", "old")
    import trimesh.base

    def boom(*a, **k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(trimesh.base.Trimesh, "export", boom)
    with pytest.raises(errors.MeshFileError, match="disk on fire"):
        save_mesh(out, v, f)
    assert out.read_text() == "old"
    assert leftovers(tmp_path) == []


def test_load_errors(tmp_path):
    with pytest.raises(errors.MeshFileError, match="no such file"):
        load_mesh(tmp_path / "missing.obj")
    with pytest.raises(errors.MeshFileError, match="unsupported"):
        load_mesh(write(tmp_path / "m.txt", TETRA))
    with pytest.raises(errors.EmptyMeshError):
        load_mesh(write(tmp_path / "v.obj", "v 0 0 0\nv 1 0 0\n"))
    with pytest.raises(errors.NonFiniteError):
        load_mesh(write(tmp_path / "inf.obj", TETRA.replace("v 1 0 0", "v inf 0 0")))
    for e in (errors.MeshFileError, errors.EmptyMeshError, errors.NonFiniteError):
        assert issubclass(e, errors.SubdivError)


def test_garbage_binary_mesh_file_is_named_not_a_missing_module(tmp_path, capsys):
    bad = tmp_path / "garbage.stl"
    bad.write_bytes(bytes(range(256)) * 3)
    assert main(["refine", str(bad), "-o", str(tmp_path / "o.obj")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("subdiv: error:") and "module" not in err[0]
    assert not (tmp_path / "o.obj").exists()


def test_obj_vertex_rows_are_pythons_17g(monkeypatch):
    from subdiv_jax import numtext
    from subdiv_jax.numtext import float_rows

    rng = np.random.default_rng(0)
    near_powers = 10.0 ** rng.integers(-5, 17, (3000, 3)) * (1 + rng.integers(-3, 4, (3000, 3)) * 2.2e-16)
    ties = (rng.integers(1, 2**52, (3000, 3)) * 2.0 + 1) / 2.0 ** rng.integers(1, 8, (3000, 3))  # x 10^k ends in .5
    edges = [[0.0, -0.0, 1e-4], [np.nextafter(1e-4, 0), 1e16, np.nextafter(1e16, 0)], [np.nan, np.inf, -np.inf],
             [5e-324, -1.7e308, 0.5], [9.999999999999999e15, 99999999999999.99, -0.1]]
    for a in (rng.normal(size=(5000, 3)) * 0.05, rng.normal(size=(3000, 3)) * 10.0 ** rng.integers(-320, 300, (3000, 3)),
              near_powers, ties, np.round(rng.normal(size=(3000, 3)), 3), np.array(edges), rng.normal(size=(50, 7)),
              np.zeros((0, 3))):
        k, before = a.shape[1], a.copy()
        assert float_rows(b"v", a) == ((("v" + " %.17g" * k + "\n") * len(a)) % tuple(a.ravel().tolist())).encode()
        assert float_rows(b"v", np.asfortranarray(a)) == float_rows(b"v", a)
        np.testing.assert_array_equal(a, before)  # the input is left alone
    a = rng.normal(size=(100, 3))
    whole = float_rows(b"v", a)
    monkeypatch.setattr(numtext, "_BLOCK", 7)  # blocks of rows: the same bytes
    assert float_rows(b"v", a) == whole


def test_obj_face_rows_are_pythons_d():
    from subdiv_jax.numtext import integer_rows

    rng = np.random.default_rng(0)
    for a in (rng.integers(1, 400_000, size=(5000, 3)), np.array([[0, 9, 10, 99], [100, 9999, 10000, 123456789012]]),
              np.zeros((2, 3), dtype=np.int64)):
        k = a.shape[1]
        assert integer_rows(b"f", a) == ((("f" + " %d" * k + "\n") * len(a)) % tuple(a.ravel().tolist())).encode()
    with pytest.raises(ValueError):
        integer_rows(b"f", np.array([[1, -1, 2]]))

