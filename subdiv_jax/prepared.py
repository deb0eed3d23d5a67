"""The input of a plan or an evaluator, checked and normalised once (:func:`prepare`).

``sj.plan`` and ``sj.evaluator`` both start from a :class:`Prepared`: the scheme's rules, the
control faces, their topology and level-0 sharpness, so that a check of the mesh, the scheme and
its options, the crease tags or the boundary rule lives in one place. Each then checks its own
options (a plan's levels and evaluation, an evaluator's depth) and refines.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from . import creases as crease_rules
from .errors import NonManifoldVertexWarning, OptionError, outside_stacklevel
from .mesh import Faces, as_faces, require_arity
from .precision import weight_dtype
from .schemes import SCHEMES, named
from .schemes.base import Scheme
from .topology import Topology, build_topology

BOUNDARY_MODES = ("edge_only", "edge_and_corner")
#: Largest number of refined faces a plan may make (about 4 per face and level).
MAX_OUTPUT_FACES = 100_000_000


@dataclass(frozen=True)
class Prepared:
    """A mesh and a scheme, checked, with the level-0 work done.

    Attributes:
        scheme: the scheme's name; ``scheme_options`` its options (a scheme object's merged in).
        rules: the scheme object built from them.
        faces: the control faces; ``topo`` their topology; ``sharp`` the level-0 sharpness.
        report: ``{"nonmanifold_vertices": [...], "corners": [...]}`` (see ``crease_rules``).
        boundary, crease_method: the boundary rule and how semi-sharp creases pass down.
        tags: the crease and corner tags as given (``creases``, ``crease_sharpness``, ...).
        dtype: the weight dtype (float32, or float64 under ``jax_enable_x64``).
    """

    scheme: str
    scheme_options: dict
    rules: Scheme
    faces: Faces
    topo: Topology
    sharp: crease_rules.Sharpness
    report: dict
    boundary: str
    crease_method: str
    tags: dict
    dtype: np.dtype


def prepare(
    faces,
    scheme,
    scheme_options: dict,
    *,
    n_vertices: int | None = None,
    boundary: str = "edge_only",
    creases=None,
    crease_sharpness=None,
    corners=None,
    corner_sharpness=None,
    crease_method: str = "uniform",
    dtype=None,
    levels: int | None = None,
) -> Prepared:
    """Check the mesh, the scheme (a name or a scheme object) and the shared options, build the
    topology and the level-0 sharpness; warn about non-manifold vertices (made sharp corners).

    Args:
        faces, scheme, n_vertices, boundary, creases, crease_sharpness, corners,
            corner_sharpness, crease_method, dtype: as :func:`subdiv_jax.plan`.
        scheme_options: the keyword options of the scheme.
        levels: refinement levels to check the output size for (:func:`check_output_size`),
            before the topology is built; ``None``: no check.

    Raises:
        SubdivError: any problem with the input, with the offending face, edge or vertex named.
    """
    scheme, scheme_options = named(scheme, scheme_options)
    if not isinstance(scheme, str) or scheme not in SCHEMES:
        raise OptionError(f"unknown scheme {scheme!r}; choose from {sorted(SCHEMES)}")
    if boundary not in BOUNDARY_MODES:
        raise OptionError(f"boundary must be one of {BOUNDARY_MODES}, got {boundary!r}")
    if crease_method not in crease_rules.CREASE_METHODS:
        raise OptionError(f"crease_method must be one of {crease_rules.CREASE_METHODS}, got {crease_method!r}")
    try:
        rules = SCHEMES[scheme](**scheme_options)
    except TypeError as e:
        raise OptionError(f"scheme {scheme!r}: {e}") from None
    dtype = weight_dtype(dtype)
    base = as_faces(faces, n_vertices)
    require_arity(base, rules.ARITY, scheme)
    if levels is not None:
        check_output_size(base.n_faces, levels)
    topo = build_topology(base)
    tags = dict(creases=creases, crease_sharpness=crease_sharpness, corners=corners, corner_sharpness=corner_sharpness)
    sharp, report = crease_rules.initial_sharpness(topo, boundary=boundary, crease_method=crease_method, **tags)
    bad = report["nonmanifold_vertices"]
    if bad:
        warnings.warn(
            NonManifoldVertexWarning(
                f"{len(bad)} non-manifold vertices (several fans of faces meet there) are made "
                f"infinitely sharp corners, as OpenSubdiv does: {bad[:10]}{' ...' if len(bad) > 10 else ''}"
            ),
            stacklevel=outside_stacklevel(),  # the call of sj.plan or sj.evaluator
        )
    return Prepared(
        scheme=scheme, scheme_options=scheme_options, rules=rules, faces=base, topo=topo, sharp=sharp,
        report=report, boundary=boundary, crease_method=crease_method, tags=tags, dtype=dtype,
    )


def check_output_size(n_faces: int, levels: int) -> None:
    """Refuse, before any work, a refinement that would make more than :data:`MAX_OUTPUT_FACES`.

    Raises:
        OptionError: the estimate ``n_faces * 4**levels`` is over the limit.
    """
    if n_faces * 4 ** min(levels, 64) > MAX_OUTPUT_FACES:
        raise OptionError(
            f"{levels} levels would make more than {MAX_OUTPUT_FACES:,} faces from {n_faces:,} "
            "(each level multiplies them by about 4); use fewer levels"
        )
