"""The host refinement: a scheme run level by level into faces and sparse matrices.

:func:`build_levels` is the host half of every plan: :func:`subdiv_jax.plan` packs its levels into
device tables as they come, :func:`subdiv_jax.host_plan` only composes them. Nothing here imports
JAX.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp

from . import creases as crease_rules
from . import limit as limit_rules
from .host_levels import HostTerm, csr
from .mesh import Faces
from .plan_info import PlanInfo
from .prepared import Prepared


def build_levels(prep: Prepared, executor, parameters, *, levels: int, options: dict, evaluation: str, limit: bool,
                 tangents: bool, tags, on_level: Callable[[sp.csr_matrix, list[HostTerm]], None] | None = None) -> PlanInfo:
    """The scheme run level by level: the :class:`~subdiv_jax.plan_info.PlanInfo` (faces, host
    matrices, the last level's limit masks if ``limit`` or ``tangents``, computed on ``executor``
    threads). ``on_level(base, terms)`` is called with each level's matrices as soon as they
    exist (the device plan packs them there while the next level refines)."""
    rules, topo, sharp, base_faces = prep.rules, prep.topo, prep.sharp, prep.faces
    all_faces: list[Faces] = [base_faces]
    host_levels = []
    masks = limit or tangents
    limit_masks = limit_rules.limit_masks(rules, topo, sharp, 0) if masks and levels == 0 else None
    pending_masks = None
    for level in range(levels):
        step = rules.refine(topo, sharp, level)
        if masks and level + 1 == levels:
            # The last level's masks, read from this level (its topology is never built), on a
            # packer thread while this one assembles and packs the level's own stencils.
            pending_masks = executor.submit(limit_rules.child_limit_masks, rules, topo, sharp, step, level)
        base = step.level_matrix(topo.n_vertices)
        terms = []
        for term in step.terms:
            n = int(term.index.shape[0])
            terms.append(HostTerm(term.name, csr(term.rows, term.cols, term.weights, (n, topo.n_vertices)), term.index,
                                  basis=term.basis))
        if tags is not None:
            found, base = crease_rules.sharpness_terms(
                lambda nudged: rules.refine(topo, nudged, level), topo, sharp, tags,
                parameters["crease_sharpness"], base,
            )
            terms += [HostTerm("crease_sharpness", m, idx) for m, idx in found]
        host_levels.append((base, terms))
        if on_level is not None:
            on_level(base, terms)
        all_faces.append(step.faces)
        if level + 1 < levels:
            child = step.child_topology()
            sharp = step.child_sharpness(child, sharp.method)
            if tags is not None:
                tags = crease_rules.child_edge_tags(topo, tags, child)
            topo = child
    if pending_masks is not None:
        limit_masks = pending_masks.result()
    info = PlanInfo(
        scheme=prep.scheme,
        levels=levels,
        options=options,
        faces=tuple(all_faces),
        n_vertices=tuple(f.n_vertices for f in all_faces),
        limit_positions=limit,
        host_levels=host_levels,
        report=prep.report,
        evaluation=evaluation,
        dtype=prep.dtype,
        tags={k: None if v is None else np.asarray(v) for k, v in prep.tags.items()},
        limit=limit_masks,
    )
    return info
