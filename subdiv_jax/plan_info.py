"""The host-side description of a plan (:class:`PlanInfo`): static in the pytree, equal for plans
that compile to one program; its mesh-specific data (faces, matrices, report, limit masks) are
kept on the host or rebuilt on demand (:func:`last_level_limit`).
"""

from __future__ import annotations

import numpy as np

from . import limit as limit_rules
from .mesh import Faces
from .topology import build_topology


class PlanInfo:
    """Static, host-side description of a plan. Two infos compare equal when they compile to the
    same program (same scheme, options that shape the program, and sizes), so they may belong to
    different meshes: what is mesh-specific here (host faces, matrices, report, limit masks) is
    read only outside tracing (:meth:`Plan._host`); the faces a traced plan shows are its leaves."""

    def __init__(self, *, scheme, levels, options, faces, host_levels, report, evaluation, dtype,
                 n_vertices, limit_positions, tags=None, limit=None, limit_source=None, batch=None):
        self.scheme = scheme
        self.batch = batch  # B for a stack of plans (sj.stack_plans), else None
        self.tags = tags or {}  # the crease and corner tags as given (host arrays or None)
        self.dtype = dtype
        self.levels = levels
        self.options = options
        self.n_vertices = tuple(n_vertices)  # vertex count of every level 0..k
        self._faces = faces  # [Faces] for levels 0..k, or () -> that (a loaded plan)
        self._host_levels = host_levels  # [(base csr, [(parameter name, csr, index)])], or () -> that
        self.report = report
        self.evaluation = evaluation
        self.limit = limit  # LimitMasks of the last level (host), built eagerly or on demand
        self._limit_source = limit_source  # () -> LimitMasks, for plans built without limit=True
        self.key = (scheme, levels, evaluation, bool(limit_positions), np.dtype(dtype).name,
                    self.n_vertices[0], self.n_vertices[-1], batch)

    @property
    def faces(self) -> list[Faces]:
        """Host faces of every level (read back from the plan's leaves on first use after loading)."""
        if callable(self._faces):
            self._faces = self._faces()
        return self._faces

    @property
    def host_levels(self) -> list:
        """Host matrices of every level (read back from the tables on first use after loading)."""
        if callable(self._host_levels):
            self._host_levels = self._host_levels()
        return self._host_levels

    def limit_masks(self) -> "limit_rules.LimitMasks":
        """The last level's limit masks, compiled on the first request for a plan without them."""
        if self.limit is None:
            self.limit = self._limit_source()
        return self.limit

    def __eq__(self, other):
        return isinstance(other, PlanInfo) and self.key == other.key

    def __hash__(self):
        return hash(self.key)

    def __repr__(self):
        return f"PlanInfo(scheme={self.scheme!r}, levels={self.levels}, {self.n_vertices[0]} -> {self.n_vertices[-1]} vertices)"


def last_level_limit(rules, faces: Faces, sharp, levels: int):
    """The limit masks of a plan's last level, from its control mesh and level-0 sharpness (for a
    plan built without ``limit=True``: its host work once more, without packing)."""
    topo = build_topology(faces)
    for level in range(levels):
        step = rules.refine(topo, sharp, level)
        topo = step.child_topology()
        sharp = step.child_sharpness(topo, sharp.method)
    return limit_rules.limit_masks(rules, topo, sharp, levels)
