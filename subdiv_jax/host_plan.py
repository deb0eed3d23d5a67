"""The host half of a plan: every level's faces and the composed sparse matrix, no device tables.

``host_plan(faces, scheme, levels)`` runs the same topology and rules as :func:`subdiv_jax.plan`
(the same faces, the same ``matrix()`` to the bit) but packs no stencil and puts nothing on the
device: for code that only reads the refined faces and the composed matrix on the host (the direct
solve of ``fitting``), whose memory would otherwise hold tables it never applies (about 76 MB for
a 5000-vertex Loop cage at 3 levels) and the high-water mark of packing them. The levels' own
matrices are composed once and dropped (26 MB there): ``matrix()`` is that one matrix, read-only.
It cannot be applied to a cage: build a :func:`~subdiv_jax.plan` for that.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from .errors import OptionError
from .host_levels import compose, host_maps
from .plan_info import PlanInfo
from .prepared import prepare
from .refinement import build_levels


@dataclass(frozen=True)
class HostPlan:
    """What :func:`host_plan` returns: the host data of a :class:`~subdiv_jax.plan.Plan` with the
    same names (``info``, ``n_in``, ``n_out``, ``levels``, ``faces``, ``faces_at``, ``report``,
    ``matrix``) and values; ``info.host_levels`` is ``None`` (composed into :attr:`composed`)."""

    info: PlanInfo
    composed: sp.csr_matrix  # [V', V], read-only arrays

    @property
    def levels(self) -> int:
        return self.info.levels

    @property
    def n_in(self) -> int:
        """Number of control vertices."""
        return self.info.n_vertices[0]

    @property
    def n_out(self) -> int:
        """Number of refined vertices."""
        return self.info.n_vertices[-1]

    @property
    def faces(self) -> np.ndarray:
        """Refined faces, ``[F', k] int32`` (``-1``-padded for mixed polygons)."""
        return self.faces_at(self.levels)

    def faces_at(self, level: int) -> np.ndarray:
        """Faces of an intermediate level ``0 <= level <= levels`` (as :attr:`faces`)."""
        if not 0 <= level <= self.levels:
            raise OptionError(f"level must be in 0..{self.levels}, got {level!r}")
        return self.info.faces[level].as_array()

    @property
    def report(self) -> dict:
        """What the plan did with the input (as ``Plan.report``)."""
        return self.info.report

    def matrix(self) -> sp.csr_matrix:
        """The composed map from control to refined vertices, ``[V', V]`` CSR (the values and
        storage order of ``Plan.matrix()`` with the plan's parameter values): the same matrix at
        every call, its arrays read-only (copy it to change it)."""
        return self.composed


def host_plan(faces, scheme="loop", levels: int = 1, *, n_vertices: int | None = None, boundary: str = "edge_only",
              creases=None, crease_sharpness=None, corners=None, corner_sharpness=None,
              crease_method: str = "uniform", dtype=None, **scheme_options) -> HostPlan:
    """The :class:`HostPlan` of ``sj.plan(faces, scheme, levels, ...)`` with these arguments (as
    :func:`subdiv_jax.plan`'s; its evaluation, limit, tangent, learnable-sharpness and bucket
    options have no host-only form).

    Raises:
        SubdivError: any problem with the input, as :func:`subdiv_jax.plan`.
    """
    if not isinstance(levels, (int, np.integer)) or isinstance(levels, bool) or levels < 0:
        raise OptionError(f"levels must be a non-negative integer, got {levels!r}")
    prep = prepare(
        faces, scheme, scheme_options, n_vertices=n_vertices, boundary=boundary, creases=creases,
        crease_sharpness=crease_sharpness, corners=corners, corner_sharpness=corner_sharpness,
        crease_method=crease_method, dtype=dtype, levels=int(levels),
    )
    parameters = prep.rules.parameters(prep.topo)
    options = dict(boundary=boundary, evaluation="levels", crease_method=crease_method, **prep.scheme_options)
    info = build_levels(prep, None, parameters, levels=int(levels), options=options, evaluation="levels",
                           limit=False, tangents=False, tags=None)
    # Plan.matrix()'s parameter values: the tables in the plan's dtype, read back as float64.
    values = {name: np.asarray(np.asarray(table, dtype=prep.dtype), dtype=np.float64) for name, table in parameters.items()}
    composed = compose(host_maps(info.host_levels, values), info.n_vertices[0])
    for array in (composed.data, composed.indices, composed.indptr):
        array.flags.writeable = False
    return HostPlan(info=replace(info, host_levels=None), composed=composed)
