"""The canonical neighbourhood of a vertex and the scheme's own map on it, shared by the
evaluator's Stam tables (:mod:`subdiv_jax.evaluator.stam`) and the eigen-analysis
(:mod:`subdiv_jax.analysis`).

:func:`ring_disk` is a vertex of any valence with regular rings of triangles or quads around it
(a half disk for a boundary vertex); :func:`refine_disk` runs ``sj.plan`` on it, so the weights
read off are the library's own stencils, not a second copy of them; :func:`closed_block` cuts the
map down to a set of refined points and the points they depend on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh import Faces
from .plan import plan as make_plan
from .topology import Topology, build_topology


def ring_disk(n: int, rings: int, quads: bool, boundary: bool = False) -> Faces:
    """A vertex (0) with ``n`` edges and ``rings`` regular rings of triangles (valence 6) or quads
    (valence 4) around it; a half disk with ``n - 1`` sectors for a boundary centre.

    Sector ``s`` owns the lattice points ``(a, b)``, ``a >= 1`` (``(a, 0)`` on its first spoke,
    ``(0, b)`` being ``(b, 0)`` of the next sector), numbered ``1 + s * per + i`` in ``(a, b)``
    order (a half disk's last spoke after them); face 0 is ``(0, (1, 0), ...)`` of sector 0, with
    corner 0 at the centre.
    """
    sectors = n - 1 if boundary else n
    r = rings
    a, b = np.meshgrid(np.arange(r + 1), np.arange(r + 1), indexing="ij")
    inside = (a <= r) & (b <= r) if quads else (a + b <= r)
    own = inside & (a >= 1)  # points a sector owns; (0, b) belongs to the next sector as (b, 0)
    per = int(own.sum())
    local = np.full(a.shape, -1)
    local[own] = np.arange(per)
    # Point (a, b) of sector s: (0, 0) is the centre; (0, b) is (b, 0) of sector s + 1.
    def ids(s, pa, pb):
        s2 = np.where(pa == 0, s + 1, s)
        a2 = np.where(pa == 0, pb, pa)
        b2 = np.where(pa == 0, 0, pb)
        if not boundary:
            s2 = s2 % sectors
        out = np.where(s2 < sectors, 1 + s2 * per + local[a2, np.where(a2 == 0, 0, b2)], 0)
        # A half disk's last spoke: extra points after the sectors.
        out = np.where((s2 == sectors) & (a2 > 0), 1 + sectors * per + a2 - 1, out)
        return np.where((pa == 0) & (pb == 0), 0, out)

    faces = []
    for s in range(sectors):
        if quads:
            qa, qb = np.meshgrid(np.arange(r), np.arange(r), indexing="ij")
            qa, qb = qa.ravel(), qb.ravel()
            faces.append(np.stack([ids(s, qa, qb), ids(s, qa + 1, qb), ids(s, qa + 1, qb + 1), ids(s, qa, qb + 1)], 1))
        else:
            ta, tb = a[a + b <= r - 1], b[a + b <= r - 1]
            faces.append(np.stack([ids(s, ta, tb), ids(s, ta + 1, tb), ids(s, ta, tb + 1)], 1))
            ua, ub = a[a + b <= r - 2], b[a + b <= r - 2]
            faces.append(np.stack([ids(s, ua + 1, ub), ids(s, ua + 1, ub + 1), ids(s, ua, ub + 1)], 1))
    f = np.concatenate(faces).astype(np.int64)
    n_vertices = 1 + sectors * per + (r if boundary else 0)
    k = f.shape[1]
    return Faces(corners=f.reshape(-1), offsets=np.arange(0, k * len(f) + 1, k), n_vertices=n_vertices)


@dataclass(frozen=True)
class RefinedDisk:
    """``steps`` steps of a scheme's plan on a canonical mesh.

    Attributes:
        matrix: ``[V', V]`` CSR map from the mesh's vertices to the refined ones.
        parent: the mesh's topology; ``child``: the refined mesh's; ``child_faces``: its faces.
    """

    matrix: sp.csr_matrix
    parent: Topology
    child: Topology
    child_faces: Faces


def refine_disk(faces: Faces, scheme: str, steps: int, options: dict) -> RefinedDisk:
    """:class:`RefinedDisk` of ``sj.plan(faces, scheme, steps, **options)``."""
    p = make_plan(faces, scheme, steps, **options)
    child_faces = p.info.faces[-1]
    return RefinedDisk(matrix=p.matrix().tocsr(), parent=build_topology(faces), child=build_topology(child_faces),
                       child_faces=child_faces)


def closed_block(s: sp.csr_matrix, rows: np.ndarray, cols: np.ndarray) -> np.ndarray | None:
    """The block ``s[rows][:, cols]`` ``[len(rows), len(cols)]`` (dense), or ``None`` where those
    rows of ``s`` also weigh points outside ``cols``."""
    picked = s[rows]
    block = picked[:, cols].toarray()
    if not np.allclose(np.abs(picked).sum(axis=1).A1, np.abs(block).sum(axis=1), atol=1e-12, rtol=0):
        return None
    return block
