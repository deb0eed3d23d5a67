"""Initial cages: manifold, with the scan's components, boundary loops and genus, at every size;
quad-dominant cages for the polygon schemes; the polygon repair and the topology counts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from meshzoo_genus import holed_plate

import subdiv_jax as sj
from fitting import cage, quadcage
from fitting.errors import CageError
from fitting.targets import from_points
from subdiv_jax.io import load_mesh

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "subdiv_jax" / "data" / "spot_triangulated.obj"
DEMOSTHENES = ROOT / "fitting" / "data" / "demosthenes_lowres.obj"


def merged(v, f):
    m = trimesh.Trimesh(v, f, process=True)
    return np.asarray(m.vertices), np.asarray(m.faces)


def topology(v, f):
    t = cage.topology_counts(f, len(v))
    return t["components"], t["boundary_loops"], t["genus"]


@pytest.fixture(scope="module")
def plate():
    """Genus 12, closed, 4,874 vertices."""
    return holed_plate()


@pytest.fixture(scope="module")
def open_plate(plate):
    """The plate with two disks of its top side cut out: genus 12 and two boundary loops."""
    v, f = plate
    top = v[:, 2] > np.quantile(v[:, 2], 0.95)
    corners = [np.argmin(np.where(top, v[:, 0] + v[:, 1], np.inf)), np.argmax(np.where(top, v[:, 0] + v[:, 1], -np.inf))]
    ring = np.isin(f, corners).any(axis=1)
    disk = np.unique(f[ring])  # the corners and their neighbours
    cut = np.isin(f, disk).any(axis=1)  # faces of the 2-ring: a disk around each corner
    m = trimesh.Trimesh(v, f[~cut], process=True)
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.fixture(scope="module")
def scans(plate, open_plate):
    return {
        "plate": plate,
        "open_plate": open_plate,
        "spot": merged(*load_mesh(SPOT)),
        "demosthenes": merged(*load_mesh(DEMOSTHENES)),
    }


# ------------------------------------------------------------------------------ counting


def test_topology_counts_of_known_meshes(plate, open_plate):
    box = trimesh.creation.box()
    assert cage.topology_counts(box.faces, 8) == dict(components=1, boundary_loops=0, euler=2, genus=0)
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    assert cage.topology_counts(torus.faces, len(torus.vertices))["genus"] == 1
    assert topology(*plate) == (1, 0, 12)
    assert topology(*open_plate) == (1, 2, 12)
    two = np.concatenate([box.faces, box.faces + 8])  # two cubes
    assert cage.topology_counts(two, 16)["components"] == 2
    quads = [[0, 1, 2, 3], [1, 4, 5, 2]]  # an open strip of two quads
    assert cage.topology_counts(quads, 6) == dict(components=1, boundary_loops=1, euler=1, genus=0)


# ------------------------------------------------------------------------- triangle cages


@pytest.mark.parametrize("name, sizes", [
    ("plate", (60, 150, 400, 1200)),
    ("open_plate", (150, 600)),
    ("spot", (40, 300, 1500)),
    ("demosthenes", (100, 500, 2000)),
])
def test_decimated_cage_is_manifold_and_keeps_the_topology(scans, name, sizes):
    v, f = scans[name]
    want = topology(v, f)
    for n in sizes:
        cv, cf = cage.decimate(v, f, n)
        assert cf.shape[1] == 3
        assert cage.manifold_problem(cf, len(cv)) is None, (name, n)
        assert topology(cv, cf) == want, (name, n)
        assert abs(len(cv) - n) <= 0.05 * n, (name, n, len(cv))
        sj.plan(cf, "loop", 1)  # the scheme takes it


def test_smallest_cage_of_a_high_genus_scan_keeps_its_genus(plate):
    # 12 handles need more than 8 vertices: the cage is as small as topology allows, still genus 12
    cv, cf = cage.decimate(*plate, 8)
    assert cage.manifold_problem(cf, len(cv)) is None and topology(cv, cf) == (1, 0, 12)
    assert len(cv) < 100


@pytest.mark.parametrize("n", [50, 60, 75])
def test_smallest_cages_of_a_holed_high_genus_scan_keep_its_topology(open_plate, n):
    """Collapses alone merged two of the open plate's handles or holes below about 87 vertices
    (genus 10): the decimation is redone for more vertices until the cage has the scan's topology."""
    cv, cf = cage.decimate(*open_plate, n)
    assert cage.manifold_problem(cf, len(cv)) is None and topology(cv, cf) == (1, 2, 12)
    assert n <= len(cv) < 2 * 87


def test_decimation_of_a_scan_with_debris_keeps_going(scans):
    """A scan with a far-away speck (two triangles) besides its surface: the collapses leave the
    speck under MIN_COMPONENT_FACES faces and repair drops it; the cage is spot's, not an error."""
    v, f = scans["spot"]
    speck = np.array([[9.0, 9, 9], [9.01, 9, 9], [9, 9.01, 9], [9.01, 9.01, 9]])
    v2 = np.concatenate([v, speck])
    f2 = np.concatenate([f, len(v) + np.array([[0, 1, 2], [1, 3, 2]])])
    cv, cf = cage.decimate(v2, f2, 200)
    assert topology(cv, cf) == (1, 0, 0) and abs(len(cv) - 200) <= 10


def test_non_finite_scan_vertices_are_named():
    from subdiv_jax.errors import NonFiniteError

    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 1], [5, 5, 5]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    with pytest.raises(NonFiniteError, match="1 vertices with NaN or infinite coordinates, first vertex 3"):
        cage.merge_coincident(v, f)
    cage.merge_coincident(np.where(np.isnan(v), 7.0, v)[:3].tolist() + [[np.inf] * 3], f[:1])  # unused: fine


def test_decimation_that_never_keeps_the_topology_says_so(scans, monkeypatch):
    v, f = scans["spot"]
    sphere = trimesh.creation.icosphere(subdivisions=1)  # 42 vertices, genus 0: every collapse gives it
    ball = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    monkeypatch.setattr(cage, "_collapse", lambda *a: ball)
    assert topology(*cage.decimate(v, f, 100)) == (1, 0, 0)  # spot's topology too: taken
    plate_v, plate_f = holed_plate()
    with pytest.raises(CageError, match=r"decimation to 100 vertices gave no cage with the scan's topology "
                                        r"\(1 component\(s\), 0 boundary loop\(s\), genus 12; the last cage, of 42"):
        cage.decimate(plate_v, plate_f, 100)


# ------------------------------------------------------------------------------ quad cages


def quad_share(f):
    sizes = (np.asarray(f) >= 0).sum(axis=1)
    return float(np.mean(sizes == 4))


@pytest.mark.parametrize("name, n", [("spot", 300), ("demosthenes", 400), ("plate", 1000), ("plate", 150), ("open_plate", 300)])
def test_quad_cage_is_manifold_mostly_quads_and_keeps_the_topology(scans, name, n):
    v, f = scans[name]
    qv, qf = quadcage.quad_cage(v, f, n)
    assert cage.manifold_problem(qf, len(qv)) is None
    assert topology(qv, qf) == topology(v, f)
    assert quad_share(qf) >= 0.75
    assert abs(len(qv) - n) <= 0.2 * n, len(qv)
    sj.build_topology(sj.as_faces(qf, len(qv)))
    sj.plan(qf, "catmull_clark", 1)


def test_retopology_gives_quads_near_the_requested_size(scans):
    v, f = scans["demosthenes"]
    qv, qf = quadcage.retopologise(v, f, 500)
    assert cage.manifold_problem(qf, len(qv)) is None
    assert quad_share(qf) >= 0.85
    assert abs(len(qv) - 500) <= quadcage.SIZE_TOLERANCE * 500 + 30


def test_retopology_options_reach_instant_meshes(scans):
    v, f = scans["demosthenes"]
    qv, qf = quadcage.retopologise(v, f, 300, pure_quad=True, align_to_boundaries=True)
    assert cage.manifold_problem(qf, len(qv)) is None  # at 300 it closes the bust's open bottom
    assert quad_share(qf) == 1.0 and abs(len(qv) - 300) <= quadcage.SIZE_TOLERANCE * 300 + 30


def test_quad_cage_falls_back_to_paired_triangles(scans, monkeypatch):
    def fails(*a, **k):
        raise CageError("no retopology")

    monkeypatch.setattr(quadcage, "retopologise", fails)
    v, f = scans["open_plate"]
    qv, qf = quadcage.quad_cage(v, f, 300)
    assert cage.manifold_problem(qf, len(qv)) is None and topology(qv, qf) == (1, 2, 12)
    assert quad_share(qf) >= 0.8 and set((qf >= 0).sum(axis=1)) <= {3, 4}
    assert abs(len(qv) - 300) <= 15


def test_quad_cage_chooses_by_a_trial_fit(scans, monkeypatch):
    """Of Instant Meshes' cage and the paired triangles, the trial fit picks the one that fits:
    a retopology shrunk to half its size loses to the paired cage; one as good is kept."""
    v, f = scans["spot"]
    paired = quadcage.paired_cage(v, f, 300)
    centre = paired[0].mean(axis=0)
    shrunk = (centre + 0.5 * (paired[0] - centre), paired[1])
    monkeypatch.setattr(quadcage, "retopologise", lambda *a: shrunk)
    assert quadcage.trial_energy(v, f, *shrunk) > quadcage.PREFER_RETOPOLOGY * quadcage.trial_energy(v, f, *paired)
    qv, qf = quadcage.quad_cage(v, f, 300)
    np.testing.assert_array_equal(qv, paired[0])
    monkeypatch.setattr(quadcage, "trial_energy", lambda vv, ff, cv, cf: 1.0 if cv is shrunk[0] else 1.05)
    qv, _ = quadcage.quad_cage(v, f, 300)
    assert qv is shrunk[0]  # within the margin: the field-aligned cage stays


def test_a_failed_trial_fit_loses(scans, monkeypatch):
    import sys

    from fitting.errors import SolverError

    def fails(*a, **k):
        raise SolverError("the direct solve failed: its normal equations are singular")

    monkeypatch.setattr(sys.modules["fitting.fit"], "fit", fails)
    v, f = scans["spot"]
    assert quadcage.trial_energy(v, f, *quadcage.paired_cage(v, f, 100)) == float("inf")


def _rotated(triangles):
    """Each triangle ``[T, 3]`` turned to start at its smallest vertex (orientation kept), as a set."""
    t = np.asarray(triangles)
    start = np.argmin(t, axis=1)[:, None]
    return {tuple(r) for r in np.take_along_axis(t, (start + np.arange(3)) % 3, axis=1)}


@pytest.mark.parametrize("name, n", [("spot", 300), ("demosthenes", 400), ("plate", 1000)])
def test_paired_triangles_use_every_triangle_once_and_leave_few(scans, name, n):
    """Each quad ``(a, d, b, c)`` is two neighbouring triangles ``(a, b, c)`` and ``(b, a, d)`` of
    the cage in their orientation, each triangle is in exactly one face, and the augmenting
    paths leave at most 1 % of the triangles unpaired (the score order alone left about 5 %)."""
    tv, tf = cage.decimate(*scans[name], n)
    q = quadcage.pair_triangles(tv, tf)
    quads, alone = q[q[:, 3] >= 0], q[q[:, 3] < 0, :3]
    halves = np.concatenate([quads[:, [0, 2, 3]], quads[:, [2, 0, 1]], alone])
    assert len(halves) == len(tf) and _rotated(halves) == _rotated(tf)
    assert len(alone) <= 0.01 * len(tf), len(alone)
    assert cage.manifold_problem(q, len(tv)) is None


def test_pairs_scored_over_max_score_stay_triangles(scans):
    tv, tf = cage.decimate(*scans["spot"], 300)
    np.testing.assert_array_equal(quadcage.pair_triangles(tv, tf, max_score=np.inf), quadcage.pair_triangles(tv, tf))
    assert quad_share(quadcage.pair_triangles(tv, tf, max_score=-1.0)) == 0.0
    some = quadcage.pair_triangles(tv, tf, max_score=30.0)
    assert 0.0 < quad_share(some) < quad_share(quadcage.pair_triangles(tv, tf))
    assert cage.manifold_problem(some, len(tv)) is None


@pytest.mark.parametrize("name, n", [("demosthenes", 400), ("open_plate", 600)])
@pytest.mark.parametrize("candidate", ["split_quads", "split_triangles", "rotated", "coarsened"])
def test_benchmark_candidate_cages_keep_the_topology(scans, name, n, candidate):
    """``benchmarks/quad_candidates.py``'s cages (measured, not used by the package) are manifold
    with the scan's topology; edge rotations keep the vertices and the number of faces."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import quad_candidates as qc

    v, f = scans[name]
    make = {"split_quads": lambda: qc.split_cage(v, f, n, pair=True), "split_triangles": lambda: qc.split_cage(v, f, n, pair=False),
            "rotated": lambda: qc.rotated(v, f, n), "coarsened": lambda: qc.coarsened(v, f, n, 1.3)}[candidate]
    cv, cf = make()
    assert cage.manifold_problem(cf, len(cv)) is None and topology(cv, cf) == topology(v, f)
    assert quad_share(cf) >= 0.9 and abs(len(cv) - n) <= 0.2 * n, len(cv)
    if candidate == "rotated":
        pv, pf = quadcage.paired_cage(v, f, n)
        np.testing.assert_array_equal(cv, pv)
        assert cf.shape == pf.shape and not np.array_equal(cf, pf)


def test_augmenting_paths_pair_what_the_score_order_leaves():
    """A strip of four faces 0-1-2-3 whose best pair is the middle one: the score order takes
    (1, 2) and leaves 0 and 3 alone; the augmenting path 0 = 1 - 2 = 3 pairs all four."""
    face_a, face_b = np.array([0, 1, 2]), np.array([1, 2, 3])  # pair i joins faces i and i + 1
    pair = quadcage._match(face_a, face_b, np.array([1, 0, 2]), 4)
    assert list(pair) == [0, 0, 2, 2]


def test_quad_cage_of_a_point_cloud():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(3000, 3)) * [1.0, 0.6, 0.4]
    cv, cf = cage.initial_cage(from_points(p), 100, quads=True)
    assert cage.manifold_problem(cf, len(cv)) is None and topology(cv, cf) == (1, 0, 0)
    assert quad_share(cf) >= 0.8


# --------------------------------------------------------------------------- polygon repair


def _cube_quads():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    f = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    return v, f


def test_repair_of_quads_flips_fins_and_duplicates():
    v, f = _cube_quads()
    bad = f.copy()
    bad[0] = bad[0][::-1]  # one face the wrong way round
    fin_v = np.concatenate([v, [[0.5, 0.5, -1.0], [0.6, 0.5, -1.0]]])
    bad = np.concatenate([bad, [[0, 1, 9, 8]], [f[3]]])  # a third face on edge (0, 1), a duplicate face
    assert cage.manifold_problem(bad, len(fin_v)) is not None
    rv, rf = cage.repair(fin_v, bad)
    assert cage.manifold_problem(rf, len(rv)) is None
    assert rf.shape == (6, 4) and len(rv) == 8  # the fin (smallest face on the edge) and its vertices go
    assert topology(rv, rf) == (1, 0, 0)


def test_repair_of_polygons_splits_a_bowtie_and_drops_repeated_corners():
    # two cubes of quads touching at one vertex (A's corner 7 is B's corner 0), one of B's faces
    # written with a repeated corner
    v, f = _cube_quads()
    bv = np.concatenate([v, v[1:] + 1.0])  # B's vertex i > 0 is 7 + i; its vertex 0 is A's 7
    fb = np.where(f == 0, 7, f + 7)
    rows = np.concatenate([np.c_[f, np.full(6, -1)], np.c_[fb, np.full(6, -1)]])
    rows[6] = [fb[0, 0], fb[0, 0], fb[0, 1], fb[0, 2], fb[0, 3]]
    assert cage.manifold_problem(rows, len(bv)) is not None
    rv, rf = cage.repair(bv, rows)
    assert cage.manifold_problem(rf, len(rv)) is None
    assert rf.shape == (12, 4) and len(rv) == 16  # the shared vertex split in two
    assert cage.topology_counts(rf, len(rv))["components"] == 2


def test_merge_coincident_is_trimeshs_processing():
    """The vertices, their order and the faces of trimesh's ``process=True`` (what the cages
    started from), on a shuffled triangle soup with near-duplicates and unused vertices."""
    v, f = load_mesh(SPOT)
    rng = np.random.default_rng(0)
    soup = v[f.reshape(-1)] + rng.choice([0.0, 1e-10, -3e-9, 2e-8], size=(f.size, 3))
    order = rng.permutation(len(soup))
    soup_v = np.concatenate([soup[order], rng.normal(size=(5, 3))])
    soup_f = np.argsort(order)[np.arange(f.size)].reshape(-1, 3)
    for vertices, faces in ((v, f), (soup_v, soup_f)):
        m = trimesh.Trimesh(vertices, faces, process=True, validate=False)
        mv, mf = cage.merge_coincident(vertices, faces)
        assert len(mv) < len(vertices) or vertices is v
        np.testing.assert_array_equal(mv, np.asarray(m.vertices))
        np.testing.assert_array_equal(mf, np.asarray(m.faces))
