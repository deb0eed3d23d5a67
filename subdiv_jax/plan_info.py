"""The host-side description of a plan (:class:`PlanInfo`): frozen data, static in the pytree,
equal for plans that compile to one program. What it does not hold (a loaded plan's host faces,
matrices and limit masks) is derived from the plan's leaves when asked for, never stored back;
:func:`masks_from_inputs` builds the limit masks of a plan built without them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import creases as crease_rules
from . import limit as limit_rules
from .mesh import Faces
from .schemes import SCHEMES
from .topology import build_topology

#: Options of a plan that are not the scheme's own.
PLAN_OPTIONS = ("boundary", "evaluation", "crease_method", "bucket")


@dataclass(frozen=True, eq=False)
class PlanInfo:
    """Static, host-side description of a plan, computed once when the plan is built (or loaded)
    and never changed. Two infos compare equal when they compile to the same program (same
    scheme, options that shape the program, and sizes: :attr:`key`), so they may belong to
    different meshes: what is mesh-specific here (host faces, matrices, report, limit masks) is
    read only outside tracing (:meth:`Plan._host`); the faces a traced plan shows are its leaves.

    Attributes:
        n_vertices: vertex count of every level ``0..k`` (padded sizes for a bucketed plan).
        faces: host :class:`Faces` of every level, ``None`` for a loaded plan (its leaves hold them).
        host_levels: the levels' host matrices (:data:`subdiv_jax.host_levels.HostLevels`),
            ``None`` for a loaded or stacked plan (read back from its tables).
        limit: the last level's :class:`~subdiv_jax.limit.LimitMasks` when built with the plan
            (``limit=True`` or ``tangents=True``), else ``None``.
        tags: the crease and corner tags as given (host arrays or ``None``).
        batch: ``B`` for a stack of plans (``sj.stack_plans``), else ``None``.
    """

    scheme: str
    levels: int
    options: dict
    evaluation: str
    dtype: np.dtype
    n_vertices: tuple[int, ...]
    limit_positions: bool
    report: dict | list
    faces: tuple[Faces, ...] | None = None
    host_levels: list | None = None
    limit: limit_rules.LimitMasks | None = None
    tags: dict = field(default_factory=dict)
    batch: int | None = None

    @property
    def key(self) -> tuple:
        """What equal infos share: scheme, levels, evaluation, limit, dtype, sizes in and out, batch."""
        return (self.scheme, self.levels, self.evaluation, bool(self.limit_positions), np.dtype(self.dtype).name,
                self.n_vertices[0], self.n_vertices[-1], self.batch)

    @property
    def scheme_options(self) -> dict:
        """The scheme's own options (those ``SCHEMES[scheme](**options)`` takes)."""
        return {k: v for k, v in self.options.items() if k not in PLAN_OPTIONS}

    def __eq__(self, other):
        return isinstance(other, PlanInfo) and self.key == other.key

    def __hash__(self):
        return hash(self.key)

    def __repr__(self):
        return f"PlanInfo(scheme={self.scheme!r}, levels={self.levels}, {self.n_vertices[0]} -> {self.n_vertices[-1]} vertices)"


def masks_from_inputs(info: PlanInfo, base: Faces) -> limit_rules.LimitMasks:
    """The limit masks of a plan's last level from its inputs (the control faces ``base``, the
    scheme, options and tags of ``info``): the plan's host work once more, without packing.
    Padded to the plan's last size (a bucketed plan)."""
    rules = SCHEMES[info.scheme](**info.scheme_options)
    topo = build_topology(base)
    sharp, _ = crease_rules.initial_sharpness(
        topo, boundary=info.options["boundary"], crease_method=info.options["crease_method"], **info.tags
    )
    if info.levels == 0:
        return limit_rules.padded_masks(limit_rules.limit_masks(rules, topo, sharp, 0), info.n_vertices[-1])
    for level in range(info.levels - 1):
        step = rules.refine(topo, sharp, level)
        topo = step.child_topology()
        sharp = step.child_sharpness(topo, sharp.method)
    step = rules.refine(topo, sharp, info.levels - 1)
    masks = limit_rules.child_limit_masks(rules, topo, sharp, step, info.levels - 1)
    return limit_rules.padded_masks(masks, info.n_vertices[-1])
