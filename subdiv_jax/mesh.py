"""Input containers and validation: faces of any arity, vertex arrays, clear errors.

Faces come in as an ``[F, k]`` integer array, a padded ``[F, kmax]`` array with ``-1`` in the
unused slots, a list of index lists (polygons of mixed sizes), or any object with a ``faces``
attribute (a ``trimesh.Trimesh``). Internally they become a :class:`Faces`: flat corner indices
plus per-face offsets (CSR), the layout every topology routine works on.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import (
    DegenerateFaceError,
    EmptyMeshError,
    FaceArityError,
    FaceIndexError,
    NonFiniteError,
)


@dataclass(frozen=True)
class Faces:
    """Polygons as CSR: face ``f`` has corners ``corners[offsets[f]:offsets[f+1]]``.

    Attributes:
        corners: ``[H] int64`` vertex index of every face corner (one half-edge each).
        offsets: ``[F + 1] int64`` start of each face in ``corners``.
        n_vertices: number of vertices (at least ``max(corners) + 1``).
    """

    corners: np.ndarray
    offsets: np.ndarray
    n_vertices: int

    @property
    def n_faces(self) -> int:
        return len(self.offsets) - 1

    @property
    def sizes(self) -> np.ndarray:
        """``[F]`` number of corners of each face."""
        return np.diff(self.offsets)

    @property
    def face_of_corner(self) -> np.ndarray:
        """``[H]`` face index of every corner."""
        return np.repeat(np.arange(self.n_faces), self.sizes)

    def uniform_arity(self) -> int | None:
        """The common face size, or ``None`` for mixed polygons."""
        return self._arity

    @cached_property
    def _arity(self) -> int | None:
        sizes = self.sizes
        return int(sizes[0]) if sizes.size and np.all(sizes == sizes[0]) else None

    def as_array(self) -> np.ndarray:
        """``[F, k] int32`` for uniform faces, padded with ``-1`` for mixed polygons."""
        k = self.uniform_arity()
        if k is not None:  # the corners are already the rows
            return self.corners.reshape(-1, k).astype(np.int32)
        sizes = self.sizes
        k = int(sizes.max())
        out = np.full((self.n_faces, k), -1, dtype=np.int32)
        slot = np.arange(len(self.corners)) - np.repeat(self.offsets[:-1], sizes)
        out[self.face_of_corner, slot] = self.corners
        return out


def as_faces(faces, n_vertices: int | None = None) -> Faces:
    """Convert faces in any accepted form to :class:`Faces` and validate them.

    Raises:
        EmptyMeshError: no faces.
        FaceIndexError: an index outside ``[0, n_vertices)``, naming the face.
        DegenerateFaceError: a face with fewer than three corners or a repeated vertex.
    """
    if isinstance(faces, Faces):
        return faces if n_vertices is None else _checked(faces.corners, faces.offsets, n_vertices)
    if hasattr(faces, "faces") and not isinstance(faces, np.ndarray):
        faces = faces.faces
    n_vertices = _vertex_count(n_vertices)
    if isinstance(faces, (list, tuple)) and faces and not _is_rectangular(faces):
        if not all(isinstance(f, (list, tuple, np.ndarray)) for f in faces):
            f = next(i for i, f in enumerate(faces) if not isinstance(f, (list, tuple, np.ndarray)))
            raise FaceIndexError(f"face {f} is not a list of vertex indices: {faces[f]!r}")
        sizes = np.array([len(f) for f in faces], dtype=np.int64)
        flat = [i for f in faces for i in f]
        corners = _integer_indices(np.asarray(flat, dtype=object if not flat else None))
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        return _checked(corners, offsets, n_vertices)
    try:
        arr = np.asarray(faces)
    except (TypeError, ValueError) as e:
        raise FaceIndexError(f"faces must be integer vertex indices ({e})") from None
    if arr.size == 0:
        raise EmptyMeshError("the mesh has no faces")
    if arr.ndim != 2:
        raise FaceArityError(f"faces must be a 2-d [F, k] array or a list of index lists, got shape {arr.shape}")
    arr = _integer_indices(arr)
    valid = arr >= 0
    # Padding with -1 is only allowed as a suffix of each row.
    bad_pad = np.nonzero(np.any(valid[:, 1:] & ~valid[:, :-1], axis=1))[0]
    if bad_pad.size and np.any(arr[bad_pad] < -1):
        f = int(bad_pad[0])
        raise FaceIndexError(f"face {f} has a negative vertex index: {arr[f].tolist()}")
    if bad_pad.size:
        f = int(bad_pad[0])
        raise FaceIndexError(f"face {f} has padding (-1) before a real index: {arr[f].tolist()}")
    if np.any(arr < -1):
        f = int(np.nonzero(np.any(arr < -1, axis=1))[0][0])
        raise FaceIndexError(f"face {f} has a negative vertex index: {arr[f].tolist()}")
    sizes = valid.sum(axis=1)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    return _checked(arr[valid], offsets, n_vertices)


#: Largest vertex count: indices are int32 on the device.
MAX_VERTICES = np.iinfo(np.int32).max


def _vertex_count(n_vertices) -> int | None:
    """``n_vertices`` as an int, or ``None``.

    Raises:
        VertexCountError: not a non-negative integer within the int32 index range.
    """
    if n_vertices is None:
        return None
    from .errors import VertexCountError

    ok = isinstance(n_vertices, (int, np.integer)) and not isinstance(n_vertices, (bool, np.bool_))
    if not ok or not 0 < n_vertices <= MAX_VERTICES:
        raise VertexCountError(f"n_vertices must be an integer in 1..{MAX_VERTICES:,}, got {n_vertices!r}")
    return int(n_vertices)


def _integer_indices(arr: np.ndarray) -> np.ndarray:
    """``arr`` as int64 vertex indices, checked before any use (negatives are named later).

    Raises:
        FaceIndexError: values that are not integers (fractions, strings, None, NaN) or beyond
            the int32 index range.
    """
    if arr.dtype.kind in "iu":
        values = arr
    elif arr.dtype.kind in "fb" or arr.dtype == object:
        try:
            as_float = arr.astype(np.float64) if arr.dtype.kind != "b" else None
        except (TypeError, ValueError):
            as_float = None
        bad = as_float is None or not np.all(np.isfinite(as_float)) or np.any(as_float != np.round(as_float))
        if not bad and arr.dtype == object:
            bad = not all(isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) for x in arr.ravel())
        if bad:
            raise FaceIndexError(f"face indices must be integers, got {_first_non_integer(arr)!r}")
        values = as_float
    else:
        raise FaceIndexError(f"face indices must be integers, got an array of {arr.dtype}")
    if values.size and values.max() > MAX_VERTICES:  # (negative indices are named later)
        where = np.unravel_index(int(np.argmax(values)), values.shape)
        face = f" in face {int(where[0])}" if values.ndim == 2 else ""
        raise FaceIndexError(
            f"vertex index {int(values[where])}{face} is beyond the int32 index range (at most {MAX_VERTICES:,} vertices)"
        )
    if values.size and values.min() < -MAX_VERTICES:  # beyond int64 too: named before the cast
        where = np.unravel_index(int(np.argmin(values)), values.shape)
        face = f"face {int(where[0])}" if values.ndim == 2 else "a face"
        raise FaceIndexError(f"{face} has a negative vertex index: {float(values[where]):g}")
    return values.astype(np.int64)


def _first_non_integer(arr: np.ndarray):
    for x in arr.ravel():
        if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) or x != np.round(x) or not np.isfinite(x):
            return x.item() if isinstance(x, np.generic) else x
    return None


def _is_rectangular(faces) -> bool:
    first = len(faces[0]) if hasattr(faces[0], "__len__") else None
    return first is not None and all(hasattr(f, "__len__") and len(f) == first for f in faces)


def _checked(corners: np.ndarray, offsets: np.ndarray, n_vertices: int | None) -> Faces:
    corners = np.asarray(corners, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.int64)
    n_faces = len(offsets) - 1
    if n_faces == 0:
        raise EmptyMeshError("the mesh has no faces")
    sizes = np.diff(offsets)
    face_of = np.repeat(np.arange(n_faces), sizes)
    if np.any(sizes < 3):
        f = int(np.nonzero(sizes < 3)[0][0])
        raise DegenerateFaceError(f"face {f} has {int(sizes[f])} corners; a face needs at least 3")
    if np.any(corners < 0):
        f = int(face_of[np.nonzero(corners < 0)[0][0]])
        raise FaceIndexError(f"face {f} has a negative vertex index: {_face_list(corners, offsets, f)}")
    top = int(corners.max()) + 1
    if n_vertices is None:
        n_vertices = top
    elif top > n_vertices:
        i = int(np.nonzero(corners >= n_vertices)[0][0])
        raise FaceIndexError(
            f"face {int(face_of[i])} refers to vertex {int(corners[i])}, but there are only "
            f"{n_vertices} vertices: {_face_list(corners, offsets, int(face_of[i]))}"
        )
    # Repeated vertex within a face: sort the (face, vertex) pairs and look for equal neighbours.
    key = face_of * np.int64(n_vertices) + corners
    key_sorted = np.sort(key)
    dup = np.nonzero(key_sorted[1:] == key_sorted[:-1])[0]
    if dup.size:
        f = int(key_sorted[dup[0]] // n_vertices)
        v = int(key_sorted[dup[0]] % n_vertices)
        raise DegenerateFaceError(
            f"face {f} uses vertex {v} more than once: {_face_list(corners, offsets, f)}"
        )
    return Faces(corners=corners, offsets=offsets, n_vertices=int(n_vertices))


def _face_list(corners, offsets, f) -> list[int]:
    return corners[offsets[f] : offsets[f + 1]].tolist()


def require_arity(faces: Faces, allowed: tuple[int, ...] | None, scheme: str) -> None:
    """Raise :class:`FaceArityError` naming the first face whose size the scheme cannot take."""
    if allowed is None:
        return
    sizes = faces.sizes
    bad = np.nonzero(~np.isin(sizes, allowed))[0]
    if bad.size:
        f = int(bad[0])
        want = " or ".join(str(a) for a in allowed)
        raise FaceArityError(
            f"scheme {scheme!r} takes faces with {want} corners, but face {f} has {int(sizes[f])}: "
            f"{_face_list(faces.corners, faces.offsets, f)} ({bad.size} such faces)"
        )


def check_vertices(vertices, n_vertices: int | None = None, what: str = "vertices") -> np.ndarray:
    """Validate a host vertex array ``[V, C]``: finite values and, if given, the vertex count.

    Raises:
        EmptyMeshError: no vertices.
        NonFiniteError: NaN or infinity, naming the first bad vertex.
    """
    arr = np.asarray(vertices)
    if arr.ndim < 2 or arr.shape[-2] == 0:
        raise EmptyMeshError(f"{what} must have shape [..., V, C] with V > 0, got {arr.shape}")
    finite = np.isfinite(arr)
    if not finite.all():
        flat = np.moveaxis(~finite, -2, 0).reshape(arr.shape[-2], -1).any(axis=1)
        v = int(np.nonzero(flat)[0][0])
        raise NonFiniteError(
            f"{what} contain NaN or infinite coordinates ({int(flat.sum())} vertices), first at vertex {v}"
        )
    if n_vertices is not None and arr.shape[-2] != n_vertices:
        from .errors import VertexCountError

        raise VertexCountError(f"{what} have {arr.shape[-2]} vertices, expected {n_vertices}")
    return arr
