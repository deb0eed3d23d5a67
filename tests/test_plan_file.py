"""sj.save_plan / sj.load_plan: a plan read back equals the plan written (outputs, faces, matrix,
report, limit and tangents, learnable parameters), with no pickled objects in the file and a size
close to the plan's device arrays."""

import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from conftest import CUBE_F, CUBE_V

import subdiv_jax as sj
from subdiv_jax.errors import MeshFileError

SPHERE = trimesh.creation.icosphere(subdivisions=1)
V, F = np.asarray(SPHERE.vertices), np.asarray(SPHERE.faces)

CASES = [
    ("loop", F, V, {}),
    ("loop", F, V, {"limit": True}),
    ("catmull_clark", CUBE_F, CUBE_V, {"tangents": True}),
    ("loop", F, V, {"evaluation": "factorised"}),
    ("loop", F, V, {"learnable_beta": True, "beta": "warren"}),
    ("catmull_clark", CUBE_F, CUBE_V, {"creases": [[0, 1], [1, 3]], "crease_sharpness": [1.5, 10.0]}),
    ("catmull_clark", CUBE_F, CUBE_V, {"creases": [[0, 1]], "crease_sharpness": [0.5], "learnable_sharpness": True}),
    ("butterfly", F, V, {"learnable_tension": True}),
    ("kobbelt", CUBE_F, CUBE_V, {"learnable_tension": True}),
    ("doo_sabin", CUBE_F, CUBE_V, {}),
    ("sqrt3", F, V, {}),
]


@pytest.mark.parametrize("scheme,faces,verts,options", CASES)
def test_round_trip(tmp_path, scheme, faces, verts, options):
    p = sj.plan(faces, scheme, 2, **options)
    path = tmp_path / "plan.npz"
    sj.save_plan(path, p)
    q = sj.load_plan(path)
    np.testing.assert_array_equal(np.asarray(q(verts)), np.asarray(p(verts)))
    for level in range(3):
        np.testing.assert_array_equal(q.faces_at(level), p.faces_at(level))
    assert q.report == p.report and q.scheme == p.scheme and (q.n_in, q.n_out) == (p.n_in, p.n_out)
    assert (q.matrix() != p.matrix()).nnz == 0
    cage = jnp.asarray(verts, jnp.float32)
    grad = lambda plan: jax.grad(lambda c: jnp.sum(plan(c) ** 2))(cage)  # noqa: E731  (the backward tables)
    np.testing.assert_array_equal(np.asarray(grad(q)), np.asarray(grad(p)))
    for name, table in p.params.items():
        np.testing.assert_array_equal(np.asarray(q.params[name]), np.asarray(table))
        np.testing.assert_array_equal(np.asarray(q(verts, **{name: table * 1.01})), np.asarray(p(verts, **{name: table * 1.01})))
    if scheme in ("loop", "catmull_clark") and not p.params:
        np.testing.assert_array_equal(np.asarray(q.with_tangent_masks().normals(verts)),
                                      np.asarray(p.with_tangent_masks().normals(verts)))
    # the loaded plan shares the compiled program of the original (same static info)
    assert jax.tree_util.tree_structure(q) == jax.tree_util.tree_structure(p)
    # no pickled object; size close to the device arrays
    with np.load(path, allow_pickle=False) as data:
        assert "structure" in data.files
    device = sum(x.nbytes for x in jax.tree_util.tree_leaves(p))
    assert path.stat().st_size < 1.1 * device + 64_000


def test_tangent_masks_travel_with_the_plan(tmp_path):
    """A plan built with ``tangents=True`` keeps its tangent masks as leaves through a file and a
    pickle (no position mask, outputs and matrix unchanged, learnable parameters too)."""
    import pickle

    p = sj.plan(F, "loop", 2, tangents=True, learnable_beta=True)
    sj.save_plan(tmp_path / "t.npz", p)
    beta = p.beta * 1.01
    for q in (sj.load_plan(tmp_path / "t.npz"), pickle.loads(pickle.dumps(p))):
        assert q.limit_maps.position is None and q.info.limit is None
        assert jax.tree_util.tree_structure(q) == jax.tree_util.tree_structure(p)
        np.testing.assert_array_equal(np.asarray(q.normals(V)), np.asarray(p.normals(V)))
        for a, b in zip(q.tangents(V, beta=beta), p.tangents(V, beta=beta)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert (q.matrix() != p.matrix()).nnz == 0 and q.with_tangent_masks() is q
        np.testing.assert_array_equal(np.asarray(q(V)), np.asarray(p(V)))


def test_file_objects_and_bad_files(tmp_path):
    p = sj.plan(F, "loop", 1)
    buf = io.BytesIO()
    sj.save_plan(buf, p)
    buf.seek(0)
    np.testing.assert_array_equal(np.asarray(sj.load_plan(buf)(V)), np.asarray(p(V)))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a plan")
    with pytest.raises(MeshFileError, match="not a subdiv_jax plan file"):
        sj.load_plan(bad)
    with pytest.raises(MeshFileError, match="not a subdiv_jax plan file"):
        sj.load_plan(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(MeshFileError, match="not a subdiv_jax plan file"):
        sj.load_plan(tmp_path / "other.npz")
    good = tmp_path / "good.npz"
    sj.save_plan(good, p)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(MeshFileError, match="not a subdiv_jax plan file"):
        sj.load_plan(cut)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(MeshFileError, match="not a subdiv_jax plan file"):
        sj.load_plan(empty)


def test_a_compressed_or_rewritten_archive_reads_the_same(tmp_path):
    """The reader takes the stored members' bytes at their offsets; an archive written another
    way (compressed, or members in another order) goes through ``np.load`` and gives the same plan."""
    p = sj.plan(F, "loop", 2)
    sj.save_plan(tmp_path / "plan.npz", p)
    with np.load(tmp_path / "plan.npz") as data:
        members = {k: data[k] for k in data.files}
    np.savez_compressed(tmp_path / "compressed.npz", **members)
    np.savez(tmp_path / "reordered.npz", **dict(reversed(list(members.items()))))
    for name in ("compressed.npz", "reordered.npz"):
        q = sj.load_plan(tmp_path / name)
        np.testing.assert_array_equal(np.asarray(q(V)), np.asarray(p(V)))
        np.testing.assert_array_equal(np.asarray(q.faces), np.asarray(p.faces))
        assert (q.matrix() != p.matrix()).nnz == 0
