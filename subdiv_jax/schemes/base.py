"""What a scheme gives the plan for one level: the child faces and a sparse map, as host data.

A scheme is a subclass of :class:`Scheme` whose constructor takes the scheme's own options
(``beta=`` for Loop, ...) and validates them, with ``NAME``, ``ARITY`` and two methods:

* ``refine(topo, sharp, level) -> LevelRules``: the child faces, the map from the level's vertices
  to the child's (COO), the child's sharpness, and the terms of learnable parameters;
* ``parameters(topo) -> {name: table}``: initial tables of learnable parameters (empty if none).

Everything here is numpy; the plan packs it into device stencils.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..creases import Sharpness
from ..host_levels import csr
from ..mesh import Faces
from ..topology import Topology, build_topology


@dataclass(frozen=True)
class ParameterTerm:
    """``out[:n] += f(table)[index] * (M x)`` for a learnable ``table`` called ``name``.

    ``rows, cols, weights`` are the COO of ``M`` (``[n, n_parent]``); ``index`` is ``[n]``;
    ``f`` is the function named ``basis`` in :data:`subdiv_jax.host_levels.BASES` (default
    ``"x"``: the table itself). Weights that are affine in a parameter split into a constant part
    (in the level map) and such a term, so the map stays linear in the cage and differentiable in
    the parameter; weights that are not split into one term per basis function.
    """

    name: str
    rows: np.ndarray
    cols: np.ndarray
    weights: np.ndarray
    index: np.ndarray
    basis: str = "x"


@dataclass(frozen=True)
class LevelRules:
    """One refinement step as host data.

    Attributes:
        faces: the child faces.
        rows, cols, weights: COO of the level map ``[n_child, n_parent]`` (``None`` where the
            scheme gives ``matrix``).
        child_vertex_sharpness: ``[n_child]`` vertex sharpness of the child level.
        child_edge_sharpness: the child's edge sharpness, given the child topology.
        terms: learnable-parameter terms (empty unless the scheme has learnable parameters).
        child_edges: a function giving ``(he_edge, edges)`` (or ``(he_edge, edges, edge_he,
            edge_n_faces)``) of the child when the split knows them (saves the sort in
            :func:`~subdiv_jax.topology.build_topology`), else ``None``; called only when the
            child's topology is needed.
        matrix: the level map as a canonical CSR matrix, for a scheme that builds it directly
            (saves the COO sort); see :meth:`level_matrix` and :meth:`coo`.
    """

    faces: Faces
    rows: np.ndarray
    cols: np.ndarray
    weights: np.ndarray
    child_vertex_sharpness: np.ndarray
    child_edge_sharpness: Callable[[Topology], np.ndarray]
    terms: tuple[ParameterTerm, ...] = field(default=())
    child_edges: Callable[[], tuple[np.ndarray, ...]] | None = None
    matrix: sp.csr_matrix | None = None

    def level_matrix(self, n_parent: int) -> sp.csr_matrix:
        """The level map ``[n_child, n_parent]`` as a canonical CSR matrix (duplicates summed,
        zeros dropped)."""
        if self.matrix is not None:
            return self.matrix
        return csr(self.rows, self.cols, self.weights, (self.faces.n_vertices, n_parent))

    def coo(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, cols, weights)`` of the level map (read from ``matrix`` where given)."""
        if self.matrix is None:
            return self.rows, self.cols, self.weights
        m = self.matrix
        return np.repeat(np.arange(m.shape[0]), np.diff(m.indptr)), m.indices, m.data

    def child_topology(self) -> Topology:
        """The topology of the child faces (from the known child edges when there are some)."""
        return build_topology(self.faces, None if self.child_edges is None else self.child_edges())

    def child_sharpness(self, child: Topology, method: str = "uniform") -> Sharpness:
        """The child's sharpness; boundary edges are infinitely sharp at every level."""
        edge = np.where(child.boundary_edge, np.inf, self.child_edge_sharpness(child))
        return Sharpness(vertex=self.child_vertex_sharpness, edge=edge, method=method)


class Scheme:
    """Base of the schemes: subclasses set ``NAME``, ``ARITY`` and the traits below that differ from
    the defaults, and implement ``refine``; a scheme with learnable parameters overrides
    :meth:`parameters`, one with limit masks :meth:`limit_masks`.

    The traits are the facts other modules ask of a scheme (they never test its name):

    * ``NAME``: the name ``sj.plan`` takes (``SCHEMES[NAME]`` is the class).
    * ``ARITY``: the face sizes it takes (``(3,)`` triangles, ``(4,)`` quads), ``None`` any polygons.
    * ``OPTIONS``: the names of its constructor's options (``beta``, ``learnable_beta`` ...).
    * ``REGULAR_VALENCE``: the valence of a regular interior vertex (6 for the triangle schemes,
      4 for the quad and polygon schemes; a regular boundary vertex has ``REGULAR_VALENCE // 2 + 1``).
    * ``DUAL``: no old vertex is kept (the scheme is analysed around an ``n``-gon,
      :mod:`subdiv_jax.analysis.dual`).
    * ``INTERPOLATING``: ``None``, or for an interpolating scheme (its vertices lie on the limit
      surface: the limit map is the identity) the text saying why it has no tangent masks.
    * ``LEARNABLE``: names of its learnable parameters (``plan.params[name]``, built with the option
      ``learnable_<name>=True``).
    * ``LEARNABLE_SHARPNESS``: its maps are affine in a fading crease's sharpness
      (``learnable_sharpness=True``).
    * ``PATCH``: the kind of limit patch of the evaluator, the patch table and the ptex faces
      (``"bicubic"``: quad ptex faces, ``"loop_box"``: triangle ptex faces), ``None`` where there
      is no evaluation at parameters.
    """

    NAME: str
    ARITY: tuple[int, ...] | None = None
    OPTIONS: tuple[str, ...] = ()
    REGULAR_VALENCE: int = 4
    DUAL: bool = False
    INTERPOLATING: str | None = None
    LEARNABLE: tuple[str, ...] = ()
    LEARNABLE_SHARPNESS: bool = False
    PATCH: str | None = None

    def __new__(cls, *args, **options):
        self = super().__new__(cls)
        self.options = dict(options)  # the options as given (``sj.plan`` records them)
        return self

    def __init__(self, *args, **options):
        if args or options:  # a scheme without options takes none (as ``object()`` would say)
            raise TypeError(f"{type(self).__name__}() takes no arguments")

    def parameters(self, topo: Topology) -> dict[str, np.ndarray]:
        """Initial tables of the learnable parameters (none by default)."""
        return {}

    def refine(self, topo: Topology, sharp: Sharpness, level: int) -> LevelRules:
        raise NotImplementedError

    def limit_masks(self, topo: Topology, sharp: Sharpness, level: int):
        """The limit masks (:class:`subdiv_jax.limit.LimitMasks`) of one level's vertices, or
        ``None`` where the scheme has none. By default the identity with no tangents for an
        interpolating scheme (the reason in the error), else ``None``."""
        if self.INTERPOLATING is None:
            return None
        import scipy.sparse as sp

        from ..limit import LimitMasks

        eye = sp.identity(topo.n_vertices, format="csr")
        return LimitMasks(position=eye, tangent_error=f"{self.NAME}: {self.INTERPOLATING}")

    def child_limit_masks(self, topo: Topology, sharp: Sharpness, step: LevelRules, level: int):
        """The limit masks of the child level of ``step = self.refine(topo, sharp, level)``, as
        :meth:`limit_masks` of that level. By default from the child's topology; a scheme that
        can read them from the parent overrides it."""
        child = step.child_topology()
        return self.limit_masks(child, step.child_sharpness(child, sharp.method), level + 1)

    def patch_error(self) -> str | None:
        """Why the evaluator's patches (``PATCH``) do not hold for these options, or ``None``."""
        return None

    @classmethod
    def has_limit_masks(cls) -> bool:
        """Whether :meth:`limit_masks` gives masks (the scheme overrides it, or is interpolating)."""
        return cls.INTERPOLATING is not None or cls.limit_masks is not Scheme.limit_masks


def smooth_edges(child: Topology) -> np.ndarray:
    """Edge sharpness for a child level without creases (boundary edges are made sharp anyway)."""
    return np.zeros(child.n_edges)
