"""Shared test zoo. The suite runs with ``jax_enable_x64`` on, so float64 references are exact;
float32 is tested by passing float32 cages (and in a subprocess with x64 off, the default)."""

from __future__ import annotations

import gc
import os
from pathlib import Path

import jax
import numpy as np
import pytest
import trimesh

jax.config.update("jax_enable_x64", True)
# The CLI switches on the persistent compilation cache; tests run without it (its own test
# switches it on in a subprocess).
os.environ.setdefault("SUBDIV_JAX_CACHE", "off")


@pytest.fixture(autouse=True, scope="module")
def _compiled_programs_freed_per_module():
    """Each test file's compiled programs are dropped after it: one process compiles a few
    thousand programs in the whole suite, and keeping them all grows it past 5 GB."""
    yield
    jax.clear_caches()
    gc.collect()


REPO = Path(__file__).resolve().parents[1]
# Real scans, all in the repository (sources, licences and sha256 in each folder's README).
SCANS = {
    "spot_control_mesh": REPO / "subdiv_jax" / "data" / "spot_control_mesh.obj",
    "spot_triangulated": REPO / "subdiv_jax" / "data" / "spot_triangulated.obj",
    "spot_quadrangulated": REPO / "tests" / "data" / "spot_quadrangulated.obj",
    "demosthenes_lowres": REPO / "fitting" / "data" / "demosthenes_lowres.obj",
}


# A cube of six quads, corners at +-1/2 (vertex i has coordinates from the bits of i).
CUBE_V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
CUBE_F = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]


def row(matrix, i: int) -> dict:
    """Row ``i`` of a scipy sparse matrix as ``{column: weight}`` (stored entries)."""
    r = matrix.getrow(i)
    return dict(zip(r.indices.tolist(), r.data.tolist()))


def sphere_cloud(n: int, n_far: int = 0, seed: int = 0):
    """``(points on the unit sphere [n, 3], outliers at radius 3-6 [n_far, 3])``."""
    rng = np.random.default_rng(seed)
    sphere = rng.standard_normal((n, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    far = rng.standard_normal((n_far, 3))
    far *= rng.uniform(3, 6, (n_far, 1)) / np.linalg.norm(far, axis=1, keepdims=True)
    return sphere, far


def padded_queries(fid, uv, sizes: tuple):
    """``(m, fid, uv)``: ``m`` queries padded (with the centre of ptex face 0) to the first of
    ``sizes`` that holds them, so that evaluation programs, compiled per query count, are
    shared between tests; cut the results back to ``[:m]``. Each query is evaluated on its own,
    so the padding changes no value."""
    fid, uv = np.asarray(fid), np.asarray(uv)
    m = len(fid)
    pad = next((n for n in sizes if n >= m), m) - m
    return m, np.concatenate([fid, np.zeros(pad, dtype=fid.dtype)]), np.concatenate([uv, np.full((pad, 2), 0.25, dtype=uv.dtype)])


def bumpy_quad_grid(n: int, seed: int = 0):
    """An open ``n x n`` grid of quads with noisy heights: ``(vertices, faces, vertex ids [n, n])``."""
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    z = 0.1 * np.random.default_rng(seed).standard_normal(xs.shape)
    v = np.stack([xs, ys, z], -1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    f = np.stack([i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]], -1).reshape(-1, 4)
    return v, f, i


def quad_grid(n: int = 5, m: int | None = None, height: str = "flat", seed: int = 0):
    """An open grid of ``n x m`` vertices (``m = n`` unless given) in the unit square, vertex
    ``(i, j)`` at index ``j n + i``, quads ``(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)``;
    heights ``"flat"``, ``"sine"`` (``0.1 sin 3x cos 2y``) or ``"sine_noise"`` (plus normal noise
    of 0.02, ``seed``). Returns ``(vertices [n m, 3], faces [(n - 1)(m - 1), 4])``."""
    m = m or n
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, m), indexing="xy")
    z = np.zeros_like(xs)
    if height in ("sine", "sine_noise"):
        z = 0.1 * np.sin(3 * xs) * np.cos(2 * ys)
    if height == "sine_noise":
        z = z + 0.02 * np.random.default_rng(seed).standard_normal(xs.shape)
    v = np.stack([xs, ys, z], -1).reshape(-1, 3)
    i = np.arange(n * m).reshape(m, n)
    f = np.stack([i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]], -1).reshape(-1, 4)
    return v, f


def prism(n: int, seed: int = 0):
    """A closed ``n``-gon prism, vertices jittered by 0.05 (``seed``): faces the bottom cap, the
    top cap, then ``n`` quads (outward)."""
    t = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(t), np.sin(t), np.zeros(n)], 1)
    v = np.concatenate([ring, ring + [0, 0, 1]]) + 0.05 * np.random.default_rng(seed).standard_normal((2 * n, 3))
    f = [list(range(n))[::-1], list(range(n, 2 * n))]
    f += [[i, (i + 1) % n, n + (i + 1) % n, n + i] for i in range(n)]
    return v, f


def mixed_polygons():
    """A closed mesh of triangles, quads and pentagons: :func:`prism` ``(5, seed=3)`` with one
    side quad split into two triangles."""
    v, f = prism(5, seed=3)
    a, b, c, d = f.pop(2)
    return v, f + [[a, b, c], [a, c, d]]


def signed_volume(v, faces) -> float:
    """The signed volume enclosed by polygons ``faces`` (``-1`` padding ignored) of ``v``."""
    vol = 0.0
    for poly in faces:
        p = v[[i for i in poly if i >= 0]]
        for i in range(1, len(p) - 1):
            vol += np.dot(p[0], np.cross(p[i], p[i + 1])) / 6
    return vol


def grid(n: int = 5, bumpy: bool = False, seed: int = 0):
    """An ``n x n`` vertex grid of triangles in the unit square (open, with boundary)."""
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="xy")
    z = np.zeros_like(xs)
    if bumpy:
        z = 0.1 * np.sin(3 * xs) * np.cos(2 * ys) + 0.02 * np.random.default_rng(seed).standard_normal(xs.shape)
    v = np.stack([xs, ys, z], axis=-1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f


def valence_3_and_8():
    """A closed mesh with a valence-3 and a valence-8 vertex: an octagonal bipyramid with one
    face split by a central point (so the apexes have valence 8 and the new point valence 3)."""
    k = 8
    t = 2 * np.pi * np.arange(k) / k
    ring = np.stack([np.cos(t), np.sin(t), 0.1 * np.cos(3 * t)], 1)
    v = np.concatenate([ring, [[0, 0, 1.2], [0, 0, -0.9]]])
    top, bot = k, k + 1
    faces = [[i, (i + 1) % k, top] for i in range(k)] + [[(i + 1) % k, i, bot] for i in range(k)]
    # Split the first top face with a point in its middle: a valence-3 vertex.
    a, b, c = faces.pop(0)
    centre = len(v)
    v = np.concatenate([v, [(v[a] + v[b] + v[c]) / 3 + [0, 0, 0.05]]])
    faces += [[a, b, centre], [b, c, centre], [c, a, centre]]
    return v, np.array(faces)


def bowtie():
    """Two triangle fans meeting at vertex 0 only: a non-manifold vertex."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [-1, 0, 0.2], [-1, -1, 0.2], [0, -1, 0.2]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 5], [0, 5, 6]])
    return v, f


def _cube():
    m = trimesh.creation.box()
    return np.asarray(m.vertices), np.asarray(m.faces)


def _tetrahedron():
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    return v, f


def _icosahedron():
    m = trimesh.creation.icosahedron()
    return np.asarray(m.vertices), np.asarray(m.faces)


ZOO = {
    "tetrahedron": _tetrahedron,
    "cube": _cube,
    "icosahedron": _icosahedron,
    "flat_grid": lambda: grid(5),
    "bumpy_grid": lambda: grid(6, bumpy=True),
    "valence_3_and_8": valence_3_and_8,
}
CLOSED = ["tetrahedron", "cube", "icosahedron", "valence_3_and_8"]
OPEN = ["flat_grid", "bumpy_grid"]


def perturbed(name: str, seed: int = 1):
    v, f = ZOO[name]()
    rng = np.random.default_rng(seed)
    return v + 0.05 * rng.standard_normal(v.shape), f


@pytest.fixture
def x64_off():
    """``jax_enable_x64`` off for one test (the suite runs with it on), so that a test can see
    whether code that switches it on restores the caller's setting."""
    jax.config.update("jax_enable_x64", False)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", True)


@pytest.fixture(params=sorted(ZOO))
def zoo_mesh(request):
    v, f = ZOO[request.param]()
    return request.param, v, f


def load_scan(name: str):
    """Vertices ``[V, 3]`` and faces (an array, or a list for mixed polygons) of a scan in
    :data:`SCANS`, positions as written (trimesh would split vertices by uv and normal)."""
    v, f = [], []
    for line in SCANS[name].read_text().splitlines():
        parts = line.split()
        if parts and parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts and parts[0] == "f":
            f.append([int(x.split("/")[0]) - 1 for x in parts[1:]])
    return np.array(v), (np.array(f) if len({len(x) for x in f}) == 1 else f)
