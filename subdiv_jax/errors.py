"""Errors raised for bad input. Every one is a ``ValueError`` and a :class:`SubdivError`."""

import os
import sys


class SubdivError(ValueError):
    """Base class of every error about bad input to subdiv_jax."""


class EmptyMeshError(SubdivError):
    """The mesh has no faces or no vertices."""


class FaceIndexError(SubdivError):
    """A face refers to a vertex index that does not exist (negative or too large)."""


class DegenerateFaceError(SubdivError):
    """A face uses the same vertex more than once."""


class FaceArityError(SubdivError):
    """A face has a number of corners that the scheme cannot take."""


class NonManifoldEdgeError(SubdivError):
    """An edge is shared by more than two faces."""


class OrientationError(SubdivError):
    """Two faces sharing an edge traverse it in the same direction (inconsistent winding)."""


class NonFiniteError(SubdivError):
    """Vertex coordinates contain NaN or infinity."""


class VertexCountError(SubdivError):
    """A cage has a different number of vertices than the plan was compiled for."""


class SharpnessError(SubdivError):
    """A crease or corner tag is malformed: not an edge of the mesh, bad index, negative sharpness."""


class OptionError(SubdivError):
    """An unknown scheme or an invalid option value."""


class ParameterError(SubdivError):
    """A ptex face index or a ``(u, v)`` outside the face's parameter domain (evaluation)."""


class MeshFileError(SubdivError):
    """A mesh file cannot be read or written."""


class PointSetError(SubdivError):
    """A point set of the wrong shape or dtype (the device distances of :mod:`subdiv_jax.distances`)."""


class NonManifoldVertexWarning(UserWarning):
    """Some vertices join several separate fans of faces; they are made infinitely sharp (corners)."""


class PerformanceWarning(UserWarning):
    """Correct, but host work is redone on every call (for example tangents of a plan built
    without its tangent masks): the message names what builds it once."""


class PrecisionWarning(UserWarning):
    """Digits would be lost: a cage wider than the plan's weights (build the plan with that dtype)."""


def outside_stacklevel() -> int:
    """The ``stacklevel`` for ``warnings.warn`` that names the first caller outside this package
    (equinox's method wrappers skipped too): the user's line that called in."""
    here = os.path.dirname(os.path.abspath(__file__))
    level, frame = 1, sys._getframe(1)
    while frame is not None and (frame.f_code.co_filename.startswith(here) or f"{os.sep}equinox{os.sep}" in frame.f_code.co_filename):
        frame, level = frame.f_back, level + 1
    return level
