"""Reading and writing mesh files: ``load_mesh``, ``save_mesh`` and the bundled demo mesh.

OBJ is read and written here, without trimesh: the file's vertex order is kept exactly, polygons
stay polygons, and no vertex is duplicated. (trimesh splits vertices along texture seams and
between ``usemtl`` groups, which would cut the surface open and change its subdivision.) The other
formats (PLY, OFF, STL, GLB) go through ``trimesh.load(path, process=False, force="mesh")``, which
keeps PLY/OFF vertex order but **triangulates polygons**; STL has no shared vertices, so its
corners are merged by position after loading.

Every failure is a :class:`~subdiv_jax.errors.SubdivError` with a one-line message that names the
file: :class:`~subdiv_jax.errors.MeshFileError` for a file that cannot be read or written,
:class:`~subdiv_jax.errors.EmptyMeshError` for a file without faces and
:class:`~subdiv_jax.errors.NonFiniteError` for NaN or infinite coordinates.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import EmptyMeshError, MeshFileError, NonFiniteError
from .mesh import check_vertices
from .numtext import float_rows, integer_rows

#: Extensions :func:`load_mesh` reads.
LOAD_FORMATS = ("obj", "ply", "off", "stl", "glb")
#: Extensions :func:`save_mesh` writes.
SAVE_FORMATS = ("obj", "ply", "off", "stl", "glb")

_DEMO_MESH = "spot_triangulated.obj"


def demo_mesh_path() -> Path:
    """Path of the bundled demo mesh: Spot by Keenan Crane (public domain), 2,930 vertices and
    5,856 triangles, closed and genus 0."""
    return Path(__file__).resolve().parent / "data" / _DEMO_MESH


def demo_cage_path() -> Path:
    """Path of the bundled Catmull-Clark control cage of Spot by Keenan Crane (public domain):
    188 vertices, 180 polygons (quads, triangles, pentagons)."""
    return Path(__file__).resolve().parent / "data" / "spot_control_mesh.obj"


def mesh_format(path, formats=SAVE_FORMATS) -> str:
    """The lower-case extension of ``path`` without the dot, checked against ``formats``.

    Raises:
        MeshFileError: no extension, or one not in ``formats``.
    """
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in formats:
        what = f"extension '.{ext}'" if ext else "no extension"
        raise MeshFileError(
            f"{path}: unsupported mesh file type ({what}); use one of "
            + ", ".join("." + f for f in formats)
        )
    return ext


def load_mesh(path, *, triangulate: bool = False):
    """Read a mesh file into ``(vertices [V, 3] float64, faces)``.

    ``faces`` is an ``[F, k]`` int64 array when every face has ``k`` corners, or a ``[F, kmax]``
    array padded with ``-1`` for mixed polygons (the form :func:`subdiv_jax.plan` takes). Only OBJ
    keeps polygons; PLY, OFF, STL and GLB are triangulated by trimesh. With ``triangulate=True``
    OBJ polygons are split into triangle fans too (face ``[a, b, c, d]`` becomes ``[a, b, c]`` and
    ``[a, c, d]``), which is what a triangle scheme such as Loop needs.

    Vertices are in file order and none is added or removed: vertices no face refers to are kept.
    Face indices are not range-checked here; :func:`subdiv_jax.plan` reports bad ones by face.

    Raises:
        MeshFileError: the file is missing, not a file, of an unsupported type, or unreadable.
        EmptyMeshError: the file has no faces or no vertices.
        NonFiniteError: a vertex coordinate is NaN or infinite.
    """
    path = Path(path)
    ext = mesh_format(path, LOAD_FORMATS)
    if not path.exists():
        raise MeshFileError(f"{path}: no such file")
    if not path.is_file():
        raise MeshFileError(f"{path}: not a regular file")
    try:
        if ext == "obj":
            vertices, faces = _read_obj(path)
        else:
            vertices, faces = _read_trimesh(path, ext)
    except (MeshFileError, EmptyMeshError):
        raise
    except OSError as e:
        raise MeshFileError(f"{path}: cannot read: {e.strerror or e}") from None
    except ImportError:  # trimesh reaches for an optional decoder when a binary file is garbage
        raise MeshFileError(f"{path}: cannot read as .{ext}: not a valid {ext.upper()} file") from None
    except Exception as e:  # trimesh raises anything at all on a malformed file
        raise MeshFileError(f"{path}: cannot read as .{ext}: {_one_line(e)}") from None
    if len(faces) == 0:
        raise EmptyMeshError(f"{path}: the file has no faces (is it really a .{ext} mesh file?)")
    if len(vertices) == 0:
        raise EmptyMeshError(f"{path}: the file has faces but no vertices")
    try:
        check_vertices(vertices)
    except NonFiniteError as e:
        raise NonFiniteError(f"{path}: {e} (counting from 0)") from None
    if triangulate:
        faces = _fan_triangulate(faces)
    return vertices, faces


def save_mesh(path, vertices, faces) -> None:
    """Write a mesh file atomically; the type comes from the extension (see :data:`SAVE_FORMATS`).

    The data go to a temporary file in the same directory that replaces ``path`` only once it is
    complete, so a failed write never leaves a half-written file and never touches an existing
    ``path``. OBJ can hold polygons (``faces`` padded with ``-1`` as from :func:`load_mesh`);
    the other types take triangles only.

    Raises:
        MeshFileError: unsupported extension, missing directory, polygons for a triangle-only
            format, or any error while writing.
    """
    path = Path(path)
    ext = check_output_path(path)
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshFileError(f"{path}: vertices must have shape [V, 3] to be saved, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[0] == 0:
        raise MeshFileError(f"{path}: faces must be a non-empty [F, k] array, got shape {faces.shape}")
    if ext != "obj" and (faces.shape[1] != 3 or np.any(faces < 0)):
        raise MeshFileError(f"{path}: .{ext} files take triangles only; save polygons as .obj")
    try:
        with atomic_output(path) as fh:
            if ext == "obj":
                _write_obj(fh, vertices, faces)
            else:
                import trimesh

                mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
                mesh.export(file_obj=fh, file_type=ext)
    except OSError as e:
        raise MeshFileError(f"{path}: cannot write: {e.strerror or e}") from None
    except MeshFileError:
        raise
    except Exception as e:
        raise MeshFileError(f"{path}: cannot write .{ext}: {_one_line(e)}") from None


@contextlib.contextmanager
def atomic_output(path):
    """A binary file handle on a temporary file beside ``path``; when the block ends without an
    error it replaces ``path`` (keeping an existing file's mode), otherwise it is removed and
    ``path`` is left as it was: no half-written output, also on Ctrl-C."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _new_file_mode(path))  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def check_output_path(path) -> str:
    """Check, before any work, that ``path`` can be a mesh output: a supported extension and an
    existing directory. Returns the extension.

    Raises:
        MeshFileError: otherwise.
    """
    path = Path(path)
    ext = mesh_format(path, SAVE_FORMATS)
    parent = path.parent
    if not parent.is_dir():
        raise MeshFileError(f"{path}: cannot write: directory {str(parent)!r} does not exist")
    if path.is_dir():
        raise MeshFileError(f"{path}: cannot write: it is a directory")
    return ext


# ---------------------------------------------------------------------------------------- OBJ


def _read_obj(path: Path):
    """Vertices and polygon faces of an OBJ file, in file order (negative indices resolved)."""
    vertices: list[tuple[float, float, float]] = []
    faces: list[list[int]] = []
    # latin-1 never fails to decode; a binary file shows up as lines nothing here understands.
    with open(path, encoding="latin-1") as fh:
        pending = ""
        for lineno, raw in enumerate(fh, start=1):
            line = pending + raw.strip()
            if line.endswith("\\"):
                pending = line[:-1] + " "
                continue
            pending = ""
            if not line or line[0] == "#":
                continue
            if line.startswith("v "):
                parts = line.split()
                if len(parts) < 4:
                    raise MeshFileError(f"{path}:{lineno}: a vertex needs 3 coordinates: {line[:60]!r}")
                try:
                    vertices.append((float(parts[1]), float(parts[2]), float(parts[3])))
                except ValueError:
                    raise MeshFileError(f"{path}:{lineno}: cannot read vertex: {line[:60]!r}") from None
            elif line.startswith("f "):
                parts = line.split()[1:]
                n = len(vertices)
                face = []
                try:
                    for token in parts:
                        i = int(token.split("/", 1)[0])
                        if i == 0:
                            raise ValueError
                        face.append(i - 1 if i > 0 else n + i)
                except ValueError:
                    raise MeshFileError(f"{path}:{lineno}: cannot read face: {line[:60]!r}") from None
                faces.append(face)
            # vt, vn, o, g, s, usemtl, mtllib, l, p, ...: not needed for the surface
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    return v, _pad_faces(faces)


def _write_obj(fh, vertices: np.ndarray, faces: np.ndarray) -> None:
    # Enough digits to read back the same float32 / float64 values.
    fh.write(b"# written by subdiv_jax\n")
    if vertices.dtype == np.float64:
        fh.write(float_rows(b"v", vertices))  # the bytes of "v %.17g %.17g %.17g\n" % row, in numpy
    else:  # one %-format of the whole array: the bytes of np.savetxt, a few times faster
        fh.write((("v %.9g %.9g %.9g\n" * len(vertices)) % tuple(vertices.ravel().tolist())).encode())
    faces = faces.astype(np.int64)
    if np.all(faces >= 0):
        fh.write(integer_rows(b"f", faces + 1))  # the bytes of "f %d %d %d\n" % row, in numpy
    else:
        fh.write("".join("f " + " ".join(str(i + 1) for i in row if i >= 0) + "\n" for row in faces).encode())


# ------------------------------------------------------------------------------------ trimesh


def _read_trimesh(path: Path, ext: str):
    import trimesh

    mesh = trimesh.load(str(path), file_type=ext, process=False, force="mesh")
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshFileError(f"{path}: contains no mesh")
    if ext == "stl" and len(mesh.faces):
        mesh.merge_vertices()  # STL stores three separate corners per triangle
    vertices = np.array(mesh.vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.array(mesh.faces, dtype=np.int64).reshape(-1, 3)
    return vertices, faces


# -------------------------------------------------------------------------------------- faces


def _pad_faces(faces: list[list[int]]) -> np.ndarray:
    if not faces:
        return np.zeros((0, 3), dtype=np.int64)
    sizes = np.fromiter((len(f) for f in faces), dtype=np.int64, count=len(faces))
    k = int(sizes.max())
    if np.all(sizes == k):
        return np.asarray(faces, dtype=np.int64).reshape(len(faces), k)
    out = np.full((len(faces), k), -1, dtype=np.int64)
    for row, f in zip(out, faces):
        row[: len(f)] = f
    return out


def _fan_triangulate(faces: np.ndarray) -> np.ndarray:
    faces = np.asarray(faces, dtype=np.int64)
    if faces.shape[1] == 3 and np.all(faces >= 0):
        return faces
    tris = []
    for j in range(1, faces.shape[1] - 1):
        t = faces[:, [0, j, j + 1]]
        keep = t[:, 2] >= 0
        tris.append((np.nonzero(keep)[0], j, t[keep]))
    order = np.concatenate([np.stack([f, np.full_like(f, j)], axis=1) for f, j, _ in tris])
    stacked = np.concatenate([t for _, _, t in tris])
    idx = np.lexsort((order[:, 1], order[:, 0]))  # triangles of face 0 first, in fan order
    return stacked[idx]


def _new_file_mode(path: Path) -> int:
    """Mode for the output: the existing file's, else what ``open()`` would create (0o666 & ~umask)."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text or type(e).__name__
